"""The static part of a recording: the SfM cloud, the train cameras, world axes and which way is up."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pixviz.data.geometry import frustum_segments
from pixviz.rerun_log.common import GREY, TRAIN_CAMERAS

DEFAULT_MAX_POINTS = 50_000
DEFAULT_MAX_TRAIN_CAMERAS = 300


@dataclass
class SceneLog:
    """What was logged, and the sizes the per-query loggers reuse.

    Attributes:
        up: The scene's up direction in world coordinates (unit vector).
        align_R: Rotation logged on ``/world`` taking ``up`` to +z.
        extent: :meth:`Scene.extent`.
        frustum: Image-plane distance of query frustums (scene units).
        n_points: SfM points logged (after the cap).
        n_train_cameras: Train frustums logged.
    """

    up: np.ndarray
    align_R: np.ndarray
    extent: float
    frustum: float
    n_points: int
    n_train_cameras: int


def scene_up(scene) -> np.ndarray:
    """Which way is up: +z for synthetic scenes (they have GT depth); else the mean camera up vector.

    A camera's up is ``-y`` of its OpenCV frame, ``R.T @ (0, -1, 0)`` in world coordinates. Photos are mostly
    taken upright, so their mean points up; when the cameras disagree (the mean is short), +z.
    """
    if getattr(scene, "has_depth", False):
        return np.array([0.0, 0.0, 1.0])
    names = scene.train_names or scene.names
    ups = np.array([scene.pose(n).R.T @ np.array([0.0, -1.0, 0.0]) for n in names]).reshape(-1, 3)
    mean = ups.mean(0) if len(ups) else np.zeros(3)
    n = np.linalg.norm(mean)
    if not np.isfinite(n) or n < 0.3:
        return np.array([0.0, 0.0, 1.0])
    return mean / n


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """The smallest rotation taking unit vector ``up`` to +z."""
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(u, z)
    s, c = np.linalg.norm(v), float(u @ z)
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * ((1 - c) / s**2)


def subsample_points(xyz_N3: np.ndarray, cap: int, *, seed: int = 0) -> np.ndarray:
    """Indices of at most ``cap`` points: the central 98% per axis (stray points would wreck the view's
    bounds), then a random subset."""
    n = len(xyz_N3)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    idx = np.arange(n)
    if n > 50:
        lo, hi = np.percentile(xyz_N3, 1, axis=0), np.percentile(xyz_N3, 99, axis=0)
        idx = idx[((xyz_N3 >= lo) & (xyz_N3 <= hi)).all(1)]
    if len(idx) > cap:
        idx = np.sort(np.random.default_rng(seed).choice(idx, size=cap, replace=False))
    return idx


def log_scene(rec, scene, *, max_points: int = DEFAULT_MAX_POINTS,
              max_train_cameras: int = DEFAULT_MAX_TRAIN_CAMERAS, seed: int = 0) -> SceneLog:
    """Log the static scene: view coordinates, the upright transform and axes, the SfM cloud, train cameras."""
    import rerun as rr  # lazy: rerun costs 762 ms at import (measured)

    up = scene_up(scene)
    align = rotation_to_z(up)
    extent = float(scene.extent()) or 1.0
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("world", rr.Transform3D(mat3x3=align), rr.TransformAxes3D(0.1 * extent), static=True)

    n_points = 0
    if scene.num_points3D:
        pts = scene.points
        idx = subsample_points(pts["xyz"], max_points, seed=seed)
        n_points = len(idx)
        rec.log("world/points", rr.Points3D(pts["xyz"][idx], colors=pts["rgb"][idx], radii=rr.Radius.ui_points(1.5)),
                rr.AnyValues(track_length=pts["track_length"][idx], reproj_error=pts["error"][idx]), static=True)

    names = scene.train_names
    if len(names) > max_train_cameras:
        names = [names[i] for i in np.linspace(0, len(names) - 1, max_train_cameras).round().astype(int)]
    if names:
        # One entity for all train frustums (8 segments each), not one Pinhole entity per camera: every entity
        # is a chunk of its own, and the web viewer ingests a few chunks per frame and drew the static ones
        # first. The demo's 300 train cameras made 600 chunks: a software-rendered browser showed the static
        # scene alone for minutes (100-155 s measured here) before the first query arrived.
        small = 0.015 * extent
        segs = np.concatenate([frustum_segments(scene.camera(n), scene.pose(n), small) for n in names])
        rec.log(TRAIN_CAMERAS, rr.LineStrips3D(segs, colors=[GREY], radii=rr.Radius.ui_points(0.75),
                                               labels=[n for n in names for _ in range(8)], show_labels=False),
                static=True)
    return SceneLog(up=up, align_R=align, extent=extent, frustum=0.05 * extent, n_points=n_points,
                    n_train_cameras=len(names))
