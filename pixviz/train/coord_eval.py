"""Scene-coordinate error of a trained network against ground truth.

Two sources of ground truth, per image:

- ``depth``: the scene has a GT depth map for the image (synthetic scenes, ``depth/NAME.npy``); the GT of a pixel
  is its back-projection (:func:`pixviz.data.geometry.unproject`). Works for test images, which have no SfM
  observations. ``where="sfm"`` (default) evaluates at the SfM pixels of the image: the projections of the
  map's 3D points that the image sees (projected depth within 3% of the GT depth there), with the prediction
  read bilinearly as in training -- the pixels the network is taught on; ``where="all"`` evaluates every output
  cell whose centre has a valid depth (sky has none), including regions SfM never covers (ground, trees).
- ``sfm``: the image's SfM observations; the predicted coordinates are read bilinearly at the observed pixels
  (as in training) and compared with the triangulated points. Only train images have observations.

``source="auto"`` uses depth where there is a depth map and SfM observations otherwise.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from pixviz.core.inference import predict, prepare_image
from pixviz.core.losses import sample_at
from pixviz.core.network import PixSelectNet
from pixviz.data.geometry import project, unproject
from pixviz.data.scene import Scene
from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)

Source = Literal["auto", "depth", "sfm"]


@dataclass
class CoordErrors:
    """Per-point errors (scene units) and where they came from."""

    errors: np.ndarray
    per_image_median: dict[str, float] = field(default_factory=dict)
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def median(self) -> float:
        return float(np.median(self.errors)) if len(self.errors) else float("nan")

    def fraction_below(self, threshold: float) -> float:
        return float((self.errors < threshold).mean()) if len(self.errors) else float("nan")


def _read_coords(model: PixSelectNet, rgb: np.ndarray, uv_N2: np.ndarray, device) -> np.ndarray:
    """The predicted coordinates at original-image pixels (bilinear, as in training), float64."""
    prep = prepare_image(rgb, model.conf)
    dev = next(model.parameters()).device if device is None else torch.device(device)
    with torch.inference_mode():
        _, coords = model(prep.tensor().unsqueeze(0).to(dev), with_heatmap=False)
        uv_in = torch.from_numpy((uv_N2 * np.asarray(prep.scale_xy)).astype(np.float32))[None].to(dev)
        return sample_at(coords, uv_in, model.conf.output_stride)[0].double().cpu().numpy()


def visible_points(scene: Scene, name: str, depth: np.ndarray, tolerance: float = 0.03) -> np.ndarray:
    """Pixels (N, 2) of the map's 3D points that image ``name`` sees, by its GT depth."""
    if scene.num_points3D == 0:
        return np.zeros((0, 2))
    H, W = depth.shape
    uv, z = project(scene.camera(name), scene.pose(name), scene.points["xyz"])
    ok = (z > 0) & np.isfinite(uv).all(1)
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    uv, z = uv[ok], z[ok]
    d = depth[uv[:, 1].astype(int), uv[:, 0].astype(int)].astype(np.float64)
    vis = np.isfinite(d) & (d > 0) & (np.abs(z - d) < tolerance * d)
    return uv[vis]


def _depth_errors(model: PixSelectNet, scene: Scene, name: str, device, where: str) -> np.ndarray:
    depth = scene.depth(name)
    rgb = scene.load_rgb(name)
    H, W = depth.shape
    if where == "sfm":
        uv = visible_points(scene, name, depth)
        if not len(uv):
            return np.zeros(0)
        # GT: the back-projection of the exact pixel position with the depth of the pixel containing it.
        d = depth[uv[:, 1].astype(int), uv[:, 0].astype(int)].astype(np.float64)
        gt = unproject(scene.camera(name), scene.pose(name), uv, d)
        return np.linalg.norm(_read_coords(model, rgb, uv, device) - gt, axis=1)
    pred = predict(model, rgb, device=device)
    gt = cell_ground_truth(scene, name, pred.uv_hw2.reshape(-1, 2), depth)
    ok = np.isfinite(gt).all(axis=1)
    return np.linalg.norm(pred.coords_hw3.reshape(-1, 3)[ok].astype(np.float64) - gt[ok], axis=1)


def cell_ground_truth(scene: Scene, name: str, uv_N2: np.ndarray, depth: np.ndarray | None = None) -> np.ndarray:
    """GT scene coordinates ``(N, 3)`` at original-image pixels ``uv_N2`` (e.g. output cell centres), from the GT
    depth of the pixel holding each; NaN where there is no depth (sky)."""
    depth = scene.depth(name) if depth is None else depth
    H, W = depth.shape
    col = np.clip(np.floor(uv_N2[:, 0]).astype(int), 0, W - 1)
    row = np.clip(np.floor(uv_N2[:, 1]).astype(int), 0, H - 1)
    d = depth[row, col].astype(np.float64)
    ok = np.isfinite(d) & (d > 0)
    gt = np.full((len(uv_N2), 3), np.nan)
    if ok.any():
        # The depth is that of the pixel containing the position: back-project that pixel's centre.
        uv_px = np.stack([col + 0.5, row + 0.5], axis=1)[ok]
        gt[ok] = unproject(scene.camera(name), scene.pose(name), uv_px, d[ok])
    return gt


def _sfm_errors(model: PixSelectNet, scene: Scene, name: str, device) -> np.ndarray:
    uv, xyz, _ = scene.observations(name)
    if len(uv) == 0:
        return np.zeros(0)
    return np.linalg.norm(_read_coords(model, scene.load_rgb(name), uv, device) - xyz, axis=1)


def coord_errors(model: PixSelectNet, scene: Scene, names: list[str] | None = None, *,
                 source: Source = "auto", where: Literal["sfm", "all"] = "sfm", device=None) -> CoordErrors:
    """Per-point scene-coordinate errors over ``names`` (default: the test split)."""
    names = scene.test_names if names is None else names
    was_training = model.training
    model.eval()
    all_err, per_image, sources = [], {}, {}
    try:
        for name in names:
            use_depth = source == "depth" or (source == "auto" and scene.has_depth
                                               and (scene.depth_dir / name).with_suffix(".npy").is_file())
            err = (_depth_errors(model, scene, name, device, where) if use_depth
                   else _sfm_errors(model, scene, name, device))
            sources[name] = "depth" if use_depth else "sfm"
            if len(err):
                all_err.append(err)
                per_image[name] = float(np.median(err))
    finally:
        model.train(was_training)
    if not all_err:
        raise PixvizError("no ground truth for a scene-coordinate error: the images have neither depth maps nor "
                          "SfM observations (test images have no observations: pass train images)",
                          path=scene.root)
    return CoordErrors(np.concatenate(all_err), per_image, sources)


def scene_coord_error(model: PixSelectNet, scene: Scene, names: list[str] | None = None, *,
                      source: Source = "auto", where: Literal["sfm", "all"] = "sfm", device=None) -> float:
    """Median scene-coordinate error (scene units) over ``names`` (see the module doc for the ground truth)."""
    return coord_errors(model, scene, names, source=source, where=where, device=device).median


def default_eval_names(scene: Scene) -> tuple[list[str], str]:
    """Test images when they have depth maps, else train images: ``(names, description)``."""
    if scene.test_names and scene.has_depth:
        with_depth = [n for n in scene.test_names if (scene.depth_dir / n).with_suffix(".npy").is_file()]
        if with_depth:
            return with_depth, "test images, GT depth"
    return scene.train_names, "train images, SfM points (no GT depth for test images)"
