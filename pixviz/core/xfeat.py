"""XFeat's sparse keypoints and descriptors, from the pretrained backbone's maps (:mod:`pixviz.core.backbone`).

The same rules as XFeat's ``detectAndCompute`` (Potje et al., CVPR 2024): the 65 keypoint logits per 8x8 cell
softmaxed and pixel-shuffled into a full-resolution heatmap, 5x5 non-maximum suppression above 0.05, scored by the
heatmap times the reliability map, the best ``top_k`` kept, 64-d descriptors sampled bicubically from the feature
map and L2-normalized. Positions go back to the original image's pixels in COLMAP's convention (centres at +0.5).

The maps come from a network on the xfeat backbone (one forward gives the heads' inputs and the features: see
:attr:`pixviz.core.prediction.Prediction.backbone_maps`) or from :class:`XFeatExtractor`, XFeat run on its own at
a set image height. Map and query must be described at the same height (the descriptors are not scale invariant).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from pixviz.core.backbone import XFEAT_STRIDE, XFeatBackbone, XFeatMaps
from pixviz.core.inference import prepare_image
from pixviz.core.network import get_config
from pixviz.core.selection import window_max

TOP_K = 4096
DETECTION_THRESHOLD = 0.05
NMS_KERNEL = 5
DEFAULT_HEIGHT = get_config("xfeat").input_height  # the xfeat network's: its forward gives the features


@dataclass
class Features:
    """Sparse features of one image: ``uv_F2`` (original pixels, COLMAP convention), ``desc_FD`` (float32, unit
    rows; a :class:`LazyDescriptors` from ``detect(..., describe=False)``), ``score_F``, and the milliseconds the
    detection took (and the description, unless lazy)."""

    uv_F2: np.ndarray
    desc_FD: np.ndarray | LazyDescriptors
    score_F: np.ndarray
    ms: float = 0.0

    def __len__(self) -> int:
        return len(self.uv_F2)


class XFeatExtractor:
    """XFeat on its own: the frozen backbone on an image resized to ``height`` (aspect kept, width a multiple of 8)."""

    def __init__(self, *, height: int = DEFAULT_HEIGHT, backbone: XFeatBackbone | None = None) -> None:
        self.height = int(height)
        self.backbone = backbone if backbone is not None else XFeatBackbone()
        self._conf = get_config("xfeat").replace(input_height=self.height)

    def maps(self, rgb_HW3: np.ndarray) -> XFeatMaps:
        prep = prepare_image(rgb_HW3, self._conf)
        with torch.inference_mode():
            out = self.backbone(prep.tensor().unsqueeze(0))
        return XFeatMaps.from_backbone(out, prep.scale_xy, prep.size)


def keypoint_heatmap(maps: XFeatMaps) -> torch.Tensor:
    """``(H_in, W_in)``: XFeat's keypoint probability per input pixel (the 64 cell positions, "none" dropped)."""
    heat_11HW = F.pixel_shuffle(F.softmax(maps.keypoints_165hw.float(), 1)[:, :64], XFEAT_STRIDE)
    W, H = maps.size_in
    return heat_11HW[0, 0, :H, :W]


def _grid(uv_in_N2: torch.Tensor, size_in: tuple[int, int]) -> torch.Tensor:
    """XFeat's sampling grid (its ``InterpolateSparse2d``: pixel index / (size - 1), align_corners False)."""
    W, H = size_in
    return (2.0 * uv_in_N2 / torch.tensor([W - 1, H - 1], dtype=uv_in_N2.dtype) - 1.0).view(1, 1, -1, 2)


def descriptors_at(maps: XFeatMaps, uv_N2: np.ndarray) -> np.ndarray:
    """Unit 64-d descriptors (N, 64) float32 at original-pixel positions (COLMAP convention), sampled as XFeat does."""
    if not len(uv_N2):
        return np.zeros((0, maps.feats_1Dhw.shape[1]), np.float32)
    idx_N2 = torch.from_numpy(np.asarray(uv_N2, np.float64) * maps.scale_xy - 0.5).float()  # XFeat's pixel index
    with torch.inference_mode():
        d_1D1N = F.grid_sample(maps.feats_1Dhw.float(), _grid(idx_N2, maps.size_in), mode="bicubic",
                               align_corners=False)
        return F.normalize(d_1D1N[0, :, 0].T, dim=1).numpy().astype(np.float32)


class LazyDescriptors:
    """An image's XFeat descriptors, sampled only for the rows asked for: ``d[rows]`` is ``descriptors_at`` of those
    keypoints, the rows of the whole array (each is sampled on its own). ``guided`` describes the keypoints its
    heatmap keeps, a fraction of them (describing all took most of the detection's time: docs/mapping.md)."""

    def __init__(self, maps: XFeatMaps, uv_F2: np.ndarray) -> None:
        self._maps, self._uv_F2 = maps, uv_F2

    def __len__(self) -> int:
        return len(self._uv_F2)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self._uv_F2), self._maps.feats_1Dhw.shape[1]

    def __getitem__(self, rows) -> np.ndarray:
        return descriptors_at(self._maps, self._uv_F2[rows])


def detect(maps: XFeatMaps, *, top_k: int = TOP_K, threshold: float = DETECTION_THRESHOLD,
           subpixel: bool = True, describe: bool = True) -> Features:
    """XFeat's sparse features (the module doc), best first; ``subpixel``: each peak moved to the vertex of a
    parabola through it and its two neighbours along each axis (XFeat's own are whole pixels); ``describe=False``:
    the descriptors as :class:`LazyDescriptors` (their time then the caller's)."""
    t0 = time.perf_counter()
    with torch.inference_mode():
        heat_HW = keypoint_heatmap(maps)
        peak_HW = torch.from_numpy(window_max(heat_HW.cpu().numpy(), NMS_KERNEL)).to(heat_HW.device)
        ys, xs = torch.nonzero((heat_HW == peak_HW) & (heat_HW > threshold), as_tuple=True)
        idx_N2 = torch.stack([xs, ys], 1).float()
        rel_N = F.grid_sample(maps.reliability_11hw.float(), _grid(idx_N2, maps.size_in), mode="bilinear",
                              align_corners=False)[0, 0, 0]
        score_N = heat_HW[ys, xs] * rel_N
        order = torch.argsort(-score_N, stable=True)[: max(int(top_k), 0)]
        idx_N2, score_N = idx_N2[order], score_N[order]
        if subpixel:
            idx_N2 = idx_N2 + _peak_offsets(heat_HW, ys[order], xs[order])
    uv_N2 = (idx_N2.numpy().astype(np.float64) + 0.5) / np.asarray(maps.scale_xy)
    desc = descriptors_at(maps, uv_N2) if describe else LazyDescriptors(maps, uv_N2)
    return Features(uv_N2, desc, score_N.numpy().astype(np.float64), (time.perf_counter() - t0) * 1e3)


def _peak_offsets(heat_HW: torch.Tensor, ys: torch.Tensor, xs: torch.Tensor) -> torch.Tensor:
    """(N, 2) sub-pixel (dx, dy) of heatmap peaks, each in [-0.5, 0.5] (0 at the border)."""
    H, W = heat_HW.shape
    out = torch.zeros(len(ys), 2)
    for axis, (n, coord) in enumerate(((W, xs), (H, ys))):
        inside = (coord > 0) & (coord < n - 1)
        y, x = ys[inside], xs[inside]
        dy, dx = (0, 1) if axis == 0 else (1, 0)
        lo, mid, hi = heat_HW[y - dy, x - dx], heat_HW[y, x], heat_HW[y + dy, x + dx]
        curv = lo - 2 * mid + hi
        off = torch.where(curv < 0, 0.5 * (lo - hi) / curv.clamp(max=-1e-12), torch.zeros_like(curv))
        out[inside, axis] = off.clamp(-0.5, 0.5)
    return out


def mutual_nearest(desc_AD: np.ndarray, desc_BD: np.ndarray, *, min_cossim: float = 0.82) -> np.ndarray:
    """(N, 2) index pairs of mutual nearest neighbours by cosine similarity above ``min_cossim`` (XFeat's matcher)."""
    if not len(desc_AD) or not len(desc_BD):
        return np.zeros((0, 2), np.int64)
    sim = torch.from_numpy(np.ascontiguousarray(desc_AD, np.float32)) @ torch.from_numpy(
        np.ascontiguousarray(desc_BD, np.float32)).T
    best_ab, j = sim.max(1)
    i = torch.arange(len(desc_AD))
    ok = (sim.argmax(0)[j] == i) & (best_ab > min_cossim)
    return torch.stack([i[ok], j[ok]], 1).numpy().astype(np.int64)
