"""A small scene with oracle network outputs, for trying and testing the viewer without a trained network.

:func:`make_wall_scene` writes a scene folder: a wavy textured wall seen by a row of pinhole cameras (train and
test split), its SfM points, rendered images, GT depth and semantics (``sky``, ``facade``, ``car``).
:class:`OracleLocalizer` is a :class:`~pixviz.core.localizer.Localizer` whose "network" returns the exact scene
coordinates at each output cell, corrupted by noise and a share of outliers, and a heatmap that is high where the
coordinates are good: so every strategy, threshold and PnP setting behaves as it would on a real network, and
the last test query is made hard on purpose (mostly outliers, an uninformative heatmap).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pycolmap

from pixviz.core.localizer import Localizer
from pixviz.core.prediction import Prediction
from pixviz.data.geometry import Pose, unproject
from pixviz.data.images import write_image
from pixviz.data.scene import Scene, build_reconstruction, load_scene, write_scene_model

WIDTH, HEIGHT, FOCAL = 320, 240, 250.0
STRIDE = 8
WALL_Z = 6.0
SKY_Y = -2.2  # world -y is up: above this height (y < SKY_Y) is sky
CLASSES = [{"id": 0, "name": "sky", "color": [135, 190, 235]}, {"id": 1, "name": "facade", "color": [200, 120, 90]},
           {"id": 2, "name": "car", "color": [40, 40, 200]}]


def wall_depth_z(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    return WALL_Z + 0.35 * np.sin(1.3 * X) * np.cos(0.9 * Y)


def _camera() -> pycolmap.Camera:
    return pycolmap.Camera(model="PINHOLE", width=WIDTH, height=HEIGHT,
                           params=[FOCAL, FOCAL, WIDTH / 2, HEIGHT / 2])


def _poses(n: int, seed: int) -> list[Pose]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        x = -2.4 + 4.8 * k / max(n - 1, 1)
        eye = np.array([x, rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3)])
        target = np.array([0.6 * x + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), WALL_Z])
        out.append(Pose.look_at(eye, target, up=(0.0, -1.0, 0.0)))
    return out


def _cast(camera: pycolmap.Camera, pose: Pose, uv_N2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Depth and world points of pixels on the wall (fixed-point iteration on the wavy surface)."""
    xy = np.asarray(camera.cam_from_img(np.ascontiguousarray(uv_N2, dtype=np.float64)))
    rays = np.concatenate([xy, np.ones((len(xy), 1))], 1) @ pose.R  # world directions (z-depth 1)
    c = pose.center
    z_target = np.full(len(xy), WALL_Z)
    for _ in range(8):
        s = (z_target - c[2]) / rays[:, 2]  # distance along the ray (world z of the point = z_target)
        P = c + s[:, None] * rays
        z_target = wall_depth_z(P[:, 0], P[:, 1])
    depth = pose.transform(P)[:, 2]
    return depth, P


def _texture(P: np.ndarray) -> np.ndarray:
    X, Y = P[:, 0], P[:, 1]
    checker = ((np.floor(X * 2) + np.floor(Y * 2)) % 2).astype(np.float64)
    r = 150 + 60 * checker + 40 * np.sin(5 * X)
    g = 100 + 50 * np.cos(4 * Y) + 30 * checker
    b = 80 + 60 * np.sin(3 * X + 2 * Y)
    return np.clip(np.stack([r, g, b], 1), 0, 255).astype(np.uint8)


def _labels(P: np.ndarray) -> np.ndarray:
    lab = np.ones(len(P), np.uint8)
    lab[(P[:, 0] > 0.8) & (P[:, 0] < 2.0) & (P[:, 1] > 1.0) & (P[:, 1] < 2.2)] = 2
    lab[P[:, 1] < SKY_Y] = 0
    return lab


def make_wall_scene(root: str | Path, *, n_train: int = 14, n_test: int = 7, n_points: int = 4000,
                    seed: int = 0) -> Scene:
    """Write the wall scene into ``root`` (COLMAP text model, images, depth, semantics) and load it."""
    root = Path(root)
    (root / "images").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(exist_ok=True)
    (root / "semantics").mkdir(exist_ok=True)
    cam = _camera()
    poses = _poses(n_train + n_test, seed)
    names = [f"cam{k:03d}.png" for k in range(len(poses))]
    test_idx = set(range(1, len(poses), max(1, len(poses) // n_test))[:n_test])
    jj, ii = np.meshgrid(np.arange(WIDTH) + 0.5, np.arange(HEIGHT) + 0.5)
    uv = np.stack([jj.ravel(), ii.ravel()], 1)
    for name, pose in zip(names, poses):
        depth, P = _cast(cam, pose, uv)
        lab = _labels(P)
        rgb = _texture(P)
        rgb[lab == 0] = (135, 190, 235)
        rgb[lab == 2] = (40, 40, 200)
        depth = depth.astype(np.float32)
        depth[lab == 0] = np.inf
        write_image(root / "images" / name, rgb.reshape(HEIGHT, WIDTH, 3))
        np.save(root / "depth" / Path(name).with_suffix(".npy"), depth.reshape(HEIGHT, WIDTH))
        write_image(root / "semantics" / name, lab.reshape(HEIGHT, WIDTH))
    (root / "semantics" / "legend.json").write_text(json.dumps({"classes": CLASSES}, indent=1) + "\n")
    rec = build_reconstruction({1: cam}, [(k + 1, n, 1, p) for k, (n, p) in enumerate(zip(names, poses))])
    rng = np.random.default_rng(seed)
    X, Y = rng.uniform(-4.5, 4.5, n_points), rng.uniform(SKY_Y, 3.0, n_points)
    P = np.stack([X, Y, wall_depth_z(X, Y)], 1)
    for p, c in zip(P, _texture(P)):
        rec.add_point3D(p, pycolmap.Track(), c)
    write_scene_model(root, rec)
    test = [names[k] for k in sorted(test_idx)]
    (root / "test.txt").write_text("\n".join(test) + "\n")
    (root / "train.txt").write_text("\n".join(n for n in names if n not in test) + "\n")
    return load_scene(root)


class OracleLocalizer(Localizer):
    """A localizer whose network outputs are exact scene coordinates plus noise and outliers.

    Args:
        scene: A scene with GT depth (e.g. :func:`make_wall_scene`).
        noise: Std of the coordinate noise (scene units).
        outliers: Share of cells whose coordinates are wrong (the heatmap is low on most of them).
        hard: Query names that get mostly outliers and an uninformative heatmap (default: the last test query).
    """

    def __init__(self, scene: Scene, *, noise: float = 0.01, outliers: float = 0.3, hard: list[str] | None = None,
                 seed: int = 0) -> None:
        super().__init__(scene, model=None)
        self.noise, self.outliers, self.seed = noise, outliers, seed
        self.hard = set(scene.test_names[-1:] if hard is None else hard)

    has_network = True  # its predictions are made up from GT depth, not a model

    def prediction(self, name: str) -> Prediction:
        return self._cache.get_or_compute(name, lambda: self._oracle_prediction(name))

    def _oracle_prediction(self, name: str) -> Prediction:
        cam, pose = self.scene.camera(name), self.scene.pose(name)
        rng = np.random.default_rng([self.seed, self.scene.names.index(name)])
        h, w = cam.height // STRIDE, cam.width // STRIDE
        jj, ii = np.meshgrid(np.arange(w), np.arange(h))
        uv = np.stack([(jj + 0.5) * STRIDE, (ii + 0.5) * STRIDE], -1).astype(np.float64)
        depth, P = _cast(cam, pose, uv.reshape(-1, 2))
        xyz = unproject(cam, pose, uv.reshape(-1, 2), depth) + rng.normal(0, self.noise, (h * w, 3))
        sky = _labels(P) == 0
        hard = name in self.hard
        bad = (rng.random(h * w) < (0.85 if hard else self.outliers)) | sky
        xyz[bad] += rng.normal(0, 1.5, (int(bad.sum()), 3))
        heat = np.where(bad, rng.uniform(0.0, 0.55, h * w), rng.uniform(0.45, 1.0, h * w))
        if hard:
            heat = rng.uniform(0.0, 1.0, h * w)
        return Prediction(heat.reshape(h, w).astype(np.float32), xyz.reshape(h, w, 3).astype(np.float32), uv,
                          network_ms=0.0)
