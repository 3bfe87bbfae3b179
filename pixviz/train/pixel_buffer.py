"""The pixel buffer of buffer mapping: the frozen network's features at many pixels of all train views.

One row a pixel, from every train image seen ``passes`` times (the first as it is, the others augmented by
:func:`pixviz.train.dataset.make_sample`: scale, rotation, colour), each time at its SfM observations and at
``cells`` random output cells:

- ``feat_ND``: the head's input, float16: the coordinate branch's last hidden layer on a ``patch`` x ``patch``
  grid of cells around the pixel (:func:`pixviz.core.network.patch_at`), computed once per view;
- ``ray_N2``: where the pixel looks in its image's *original* camera: undistorted normalized coordinates
  ``(x / z, y / z)``. The augmented position is mapped back through the warp, so the original pose applies (the
  augmentation's in-plane rotation turns the camera about its optical axis, which keeps distances in the
  normalized plane: the reprojection error is the same in either frame);
- ``view_N``: the train image (index into ``R_V33``, ``t_V3``, ``focal_V``: world-to-camera pose, mean focal
  length in original pixels);
- ``xyz_N3``: the SfM point observed at the pixel, NaN for the random cells (reprojection loss only).

Rows are in the order they were made; the head's batches draw random rows from all views at once.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np
import torch

from pixviz.core.network import PixSelectNet, patch_at
from pixviz.data.geometry import calibration_matrix
from pixviz.data.scene import Scene
from pixviz.train.dataset import AugmentConfig, TrainingSet, make_sample
from pixviz.util import progress

_logger = logging.getLogger(__name__)


@dataclass
class PixelBuffer:
    """Pixels of all train views with their frozen features and targets (see the module doc)."""

    feat_ND: torch.Tensor
    ray_N2: torch.Tensor
    view_N: torch.Tensor
    xyz_N3: torch.Tensor
    R_V33: torch.Tensor
    t_V3: torch.Tensor
    focal_V: torch.Tensor
    depth_ref: float  # median depth of the SfM observations: where invalid predictions are pulled to

    def __len__(self) -> int:
        return len(self.feat_ND)

    @property
    def has_xyz_N(self) -> torch.Tensor:
        return torch.isfinite(self.xyz_N3).all(dim=1)

    @property
    def nbytes(self) -> int:
        return sum(t.element_size() * t.numel() for t in (self.feat_ND, self.ray_N2, self.view_N, self.xyz_N3))

    def to(self, device: torch.device | str) -> PixelBuffer:
        """The buffer with every tensor on ``device`` (the head is fitted where the buffer is)."""
        tensors = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return dataclasses.replace(self, **{k: v.to(device) for k, v in tensors.items() if isinstance(v, torch.Tensor)})

    def rows(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        """A batch: the rows ``idx`` with their view's pose and focal length."""
        v = self.view_N[idx]
        return {"feat_ND": self.feat_ND[idx].float(), "ray_N2": self.ray_N2[idx], "xyz_N3": self.xyz_N3[idx],
                "R_N33": self.R_V33[v], "t_N3": self.t_V3[v], "focal_N": self.focal_V[v]}


def _random_cells(rng: np.random.Generator, A_33: np.ndarray, size_wh: tuple[int, int], stride: int,
                  n: int) -> np.ndarray:
    """Up to ``n`` random cell centres (input pixels) of a warped view whose source lies inside the image."""
    W, H = size_wh
    h, w = -(-H // stride), -(-W // stride)
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    uv = (np.stack([jj.ravel(), ii.ravel()], 1) + 0.5) * stride
    src = _unwarp(uv, A_33)
    inside = (src[:, 0] >= 0) & (src[:, 0] < W) & (src[:, 1] >= 0) & (src[:, 1] < H)
    uv = uv[inside]
    if len(uv) > n:
        uv = uv[rng.choice(len(uv), n, replace=False)]
    return uv


def _unwarp(uv_N2: np.ndarray, A_33: np.ndarray) -> np.ndarray:
    Ainv = np.linalg.inv(A_33)
    return uv_N2 @ Ainv[:2, :2].T + Ainv[:2, 2]


def build_buffer(model: PixSelectNet, data: TrainingSet, scene: Scene, *, passes: int, cells: int,
                 aug: AugmentConfig, seed: int = 0, device: torch.device | str = "cpu") -> PixelBuffer:
    """The buffer of ``model``'s frozen features over ``data`` (loaded at ``model.conf``'s input size)."""
    if passes < 1 or cells < 0:
        raise ValueError("passes must be >= 1 and cells >= 0")
    rng = np.random.default_rng(seed)
    stride, patch = model.conf.output_stride, model.conf.head_patch
    n_max = passes * sum(len(im.uv_N2) + cells for im in data.images)
    feat: torch.Tensor | None = None  # (n_max, D), allocated at the first view (D from its features)
    ray = torch.empty((n_max, 2), dtype=torch.float32)
    view = torch.empty(n_max, dtype=torch.int32)
    xyz = torch.empty((n_max, 3), dtype=torch.float32)
    cams = [scene.camera(im.name) for im in data.images]
    R, t, focal = [], [], []
    for im, cam in zip(data.images, cams):
        R.append(im.pose_44[:3, :3])
        t.append(im.pose_44[:3, 3])
        K = calibration_matrix(cam)
        focal.append(math.sqrt(K[0, 0] * K[1, 1]))
    n = 0
    was_training = model.training
    model.eval()
    bar = progress.bar(total=passes * len(data.images), desc="mapping [1/2 buffer]", unit="view")
    try:
        with torch.inference_mode():
            for p in range(passes):
                for v, (im, cam) in enumerate(zip(data.images, cams)):
                    s = make_sample(im, rng, aug if p > 0 else None)
                    H, W = s.rgb_hw3.shape[:2]
                    uv_cells = _random_cells(rng, s.A_33, (W, H), stride, cells)
                    uv = np.concatenate([s.uv_N2, uv_cells])
                    image = torch.from_numpy(s.rgb_hw3).permute(2, 0, 1)[None].to(device)
                    hidden, _ = model.coord_features(image, backbone_heads=False)
                    uv_t = torch.from_numpy(uv.astype(np.float32))[None].to(device)
                    f = patch_at(hidden, uv_t, stride, patch, model.conf.head_dilation)[0]
                    # The pixel in the original image, then its undistorted ray in the original camera.
                    src_in = _unwarp(uv, s.A_33)
                    sx, sy = W / cam.width, H / cam.height
                    src = src_in / [sx, sy]
                    r = np.asarray(cam.cam_from_img(np.ascontiguousarray(src, dtype=np.float64)))
                    k = len(uv)
                    if feat is None:
                        feat = torch.empty((n_max, f.shape[1]), dtype=torch.float16)
                    feat[n:n + k] = f.to(torch.float16).cpu()
                    ray[n:n + k] = torch.from_numpy(r.astype(np.float32))
                    view[n:n + k] = v
                    xyz[n:n + len(s.uv_N2)] = torch.from_numpy(s.xyz_N3.astype(np.float32))
                    xyz[n + len(s.uv_N2):n + k] = float("nan")
                    n += k
                    bar.update(1)
    finally:
        bar.close()
        model.train(was_training)
    buf = PixelBuffer(feat[:n], ray[:n], view[:n], xyz[:n],
                      torch.from_numpy(np.stack(R).astype(np.float32)),
                      torch.from_numpy(np.stack(t).astype(np.float32)),
                      torch.tensor(focal, dtype=torch.float32), data.median_depth())
    _logger.info("buffer: %d pixels (%d with an SfM point) from %d views, %.2f GB", len(buf),
                 int(buf.has_xyz_N.sum()), passes * len(data.images), buf.nbytes / 1e9)
    return buf
