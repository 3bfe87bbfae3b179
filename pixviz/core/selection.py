"""Keypoint selection on the predicted heatmap (at the network's output resolution).

Strategies (``--select``):
- ``pixselect``: non-maximum suppression (radius R cells), scores >= T, at most K: the method.
- ``high``: the paper's set 1: the top K NMS maxima with score above 0.7.
- ``low``: the paper's set 2: K cells that NMS suppressed, with scores around 0.4.
- ``dense``: a uniform grid of 4800 cells regardless of the heatmap (what DSAC* and ACE use).
- ``random``: K random cells (a control).
- ``xfeat_rel``: pixselect's NMS and cap on XFeat's own reliability map instead of PixSelect's heatmap (no threshold:
  its scale is XFeat's), for networks on the xfeat backbone: what a learned, scene-specific heatmap adds.
- ``sift``: no network: SIFT matched to the map's descriptors (:mod:`pixviz.core.sift`); the localizer handles it.
- ``guided`` (and its ablations ``guided_noheat``, ``guided_noprior``): SIFT's or XFeat's keypoints kept by the
  heatmap, matched to the map's points near their predicted coordinates (:mod:`pixviz.core.guided`); ``xfeat``:
  XFeat's keypoints matched to the scene's XFeat map, no network; the localizer handles them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np
from scipy.ndimage import uniform_filter

from pixviz.core.guided import AUTO_FACTOR
from pixviz.core.strategies import (
    DENSE,
    HIGH,
    LOW,
    PIXSELECT,
    RANDOM,
    STRATEGIES,
    TABLE,
    XFEAT_REL,
    Strategy,
    features_of,
)


@dataclass(frozen=True)
class SelectConfig:
    """Selection settings."""

    strategy: Strategy = field(default=PIXSELECT, metadata={"flag": "select"})
    threshold: float = 0.5
    # In output cells. 1 (a 3x3 window) suits the stride-8 `cpu` network, whose 240 x 320 input gives only 30 x 40
    # cells: radius 2 there left <= ~50 maxima and 9-19 keypoints per image (README, "Localization").
    nms: int = 1
    max_kps: int = 400
    high_threshold: float = 0.7
    low_score: float = 0.4
    low_band: float = 0.1
    dense_count: int = 4800
    seed: int = 0
    # guided: keypoints with heatmap >= guided_threshold, at most guided_max_kps, each matched to the map's points
    # within guided_radius (scene units; 0: automatic, AUTO_FACTOR x the prior's median error on the map's train
    # observations) of its predicted coordinate, ratio test guided_ratio, against one mean descriptor per point
    # (guided_descriptors "mean") or every observation's ("all"). The radius sweep, and the threshold and ratio
    # sweep on the XFeat checkpoint: docs/guided.md.
    guided_threshold: float = 0.2
    guided_max_kps: int = 1000
    guided_radius: float = field(default=0.0, metadata={"help": f"scene units; 0: automatic ({AUTO_FACTOR:g}x the prior's median "
                                                                "error on the map's train images)"})
    guided_ratio: float = 0.85
    guided_candidates: int = field(default=0, metadata={
        "help": "guided: at most this many candidate points per keypoint, the nearest to its predicted coordinate "
                "(0: every point within the radius)"})
    guided_features: Literal["sift", "xfeat"] = field(default="sift", metadata={
        "help": "the guided strategies' keypoints and descriptors: SIFT's, matched to the SIFT map, or XFeat's, "
                "matched to the scene's XFeat map"})
    xfeat_height: int = field(default=0, metadata={
        "help": "XFeat's image height for queries and the XFeat map (0: the network's input height on the xfeat "
                "backbone, whose forward then gives the features; else 480)"})
    guided_descriptors: Literal["mean", "all"] = field(default="mean", metadata={
        "help": "a map point's descriptor for guided matching: its observations' mean, or each observation's"})
    cell_align: bool = field(default=True, metadata={
        "help": "the network's strategies: the cells that fit a first pose found in the train views nearest it "
                "(warped-patch correlation), their points triangulated there, then PnP again"})
    cell_align_passes: int = field(default=1, metadata={
        "help": "cell_align: passes, each from the pose before on the cells it explains (2: a lower error's tail "
                "at about twice the alignment's time)"})
    xfeat_align: bool = field(default=True, metadata={
        "help": "XFeat's matches moved to where their map point's nearest observation correlates best (its patch "
                "warped by a first pose), then PnP again"})
    # Query SIFT extraction: COLMAP's (pycolmap, as the map was made) or OpenCV's (the same descriptors once
    # root-normalized, about 4x faster: docs/guided.md): sift_extractor for the `sift` strategy (the classical anchor
    # keeps COLMAP's), guided_extractor for the guided ones.
    sift_extractor: Literal["colmap", "opencv"] = field(default="colmap", metadata={
        "help": "the sift strategy's query SIFT: COLMAP's (as the map) or OpenCV's (the same descriptors, faster)"})
    guided_extractor: Literal["colmap", "opencv"] = field(default="opencv", metadata={
        "help": "the guided strategies' query SIFT"})
    # kept: the network runs first and OpenCV computes descriptors only where the heatmap scores >= the guided
    # threshold (what the filter keeps anyway); all: every keypoint (the viewer then draws the dropped ones).
    guided_extract: Literal["kept", "all"] = field(default="kept", metadata={
        "help": "guided: extract only where the heatmap keeps (kept) or everywhere (all)"})
    # Both extractors: the longer image side is scaled down to at most sift_max_size (COLMAP's
    # max_image_size); sift_first_octave -1 (COLMAP's default, what mapping uses) doubles the image first.
    sift_max_size: int = 1600
    sift_first_octave: int = -1

    @property
    def extracts_kept_only(self) -> bool:
        """Whether the query's SIFT runs only where the heatmap keeps (a guided strategy with the heatmap filter and
        ``guided_extract`` "kept")."""
        info = TABLE.get(self.strategy)
        return (info is not None and info.family == "matched" and info.heat_filter and self.guided_extract == "kept"
                and features_of(self) == "sift")


def _finite(x: float) -> bool:
    return bool(np.isfinite(x))


# (what, holds for a valid config): checked in order; the first that fails is the reason
_SELECT_RULES: tuple[tuple[str, Any], ...] = (
    ("threshold is not a number", lambda s: _finite(s.threshold)),
    ("NMS radius {nms} < 0", lambda s: s.nms >= 0),
    ("max keypoints {max_kps} < 1", lambda s: s.max_kps >= 1),
    ("high threshold {high_threshold} is not a number", lambda s: _finite(s.high_threshold)),
    ("low score {low_score} is not a number", lambda s: _finite(s.low_score)),
    ("low band {low_band} must be a number >= 0", lambda s: _finite(s.low_band) and s.low_band >= 0),
    ("dense count {dense_count} < 1", lambda s: s.dense_count >= 1),
    ("cell alignment passes {cell_align_passes} < 1", lambda s: s.cell_align_passes >= 1),
    ("guided threshold {guided_threshold} is not a number", lambda s: _finite(s.guided_threshold)),
    ("guided max keypoints {guided_max_kps} < 1", lambda s: s.guided_max_kps >= 1),
    ("guided radius {guided_radius} must be a number >= 0 (0: automatic)",
     lambda s: _finite(s.guided_radius) and s.guided_radius >= 0),
    ("guided ratio {guided_ratio} must lie in (0, 1]", lambda s: _finite(s.guided_ratio) and 0 < s.guided_ratio <= 1),
    ("guided candidates {guided_candidates} < 0", lambda s: s.guided_candidates >= 0),
    ("XFeat height {xfeat_height} must be 0 (automatic) or at least 32",
     lambda s: s.xfeat_height == 0 or s.xfeat_height >= 32),
    ("SIFT max size {sift_max_size} < 16", lambda s: s.sift_max_size >= 16),
    ("SIFT first octave {sift_first_octave} < -1", lambda s: s.sift_first_octave >= -1),
)


def select_problem(conf: SelectConfig) -> str | None:
    """Why ``conf`` cannot run, or None (the viewer shows it as a failed result, the commands exit 2)."""
    if conf.strategy not in STRATEGIES:
        return f"unknown strategy {conf.strategy!r}"
    for what, holds in _SELECT_RULES:
        if not holds(conf):
            return what.format(**dataclasses.asdict(conf))
    return None


def window_max(values_HW: np.ndarray, size: int) -> np.ndarray:
    """Each element's maximum over the ``size`` x ``size`` window centred on it, outside the array counting as -inf
    (float32). By OpenCV's dilation, several times faster than scipy's ``maximum_filter`` or torch's ``max_pool2d``
    on a 640 x 480 map (docs/mapping.md, "Speed without a change of result"); replicating the border adds only
    values the window holds already."""
    return cv2.dilate(np.ascontiguousarray(values_HW, dtype=np.float32), np.ones((size, size), np.uint8),
                      borderType=cv2.BORDER_REPLICATE)


def nms_maxima(heatmap_hw: np.ndarray, radius: int) -> np.ndarray:
    """Boolean mask of local maxima: cells equal to the maximum of their (2R+1)^2 window, and above 0."""
    heat = np.nan_to_num(np.asarray(heatmap_hw, dtype=np.float32), nan=-1.0)
    if radius <= 0:
        return heat > 0
    size = 2 * radius + 1
    window = window_max(heat, size)
    mask = (heat == window) & (heat > 0)
    # Plateaus (equal neighbours) would all survive: keep the first cell of each in raster order. Only maxima with
    # another maximum in their window (always of their value) can be dropped, so the loop visits those alone.
    tied = mask & (uniform_filter(mask.astype(np.float32), size=size, mode="constant") * size**2 > 1.5)
    if tied.any():
        ys, xs = np.nonzero(tied)
        occupied = np.zeros_like(mask)
        for y, x in zip(ys, xs):
            y0, y1, x0, x1 = max(0, y - radius), y + radius + 1, max(0, x - radius), x + radius + 1
            if occupied[y0:y1, x0:x1].any():
                mask[y, x] = False
            else:
                occupied[y, x] = True
    return mask


def _top(flat_idx: np.ndarray, scores: np.ndarray, k: int) -> np.ndarray:
    order = np.argsort(-scores[flat_idx], kind="stable")
    return flat_idx[order[:k]]


def dense_grid(h: int, w: int, count: int) -> np.ndarray:
    """Flat indices of a uniform grid of about ``count`` cells (all cells when there are fewer)."""
    if h * w <= count:
        return np.arange(h * w)
    rows = max(1, int(round(np.sqrt(count * h / w))))
    cols = max(1, int(round(count / rows)))
    ys = np.floor((np.arange(rows) + 0.5) * h / rows).astype(int)
    xs = np.floor((np.arange(cols) + 0.5) * w / cols).astype(int)
    return (ys[:, None] * w + xs[None, :]).ravel()


def select(heatmap_hw: np.ndarray, conf: SelectConfig) -> np.ndarray:
    """Select cells of the heatmap.

    Returns:
        Flat indices into the (h, w) grid, best first for the score-based strategies.
    """
    heat = np.asarray(heatmap_hw, dtype=np.float32)
    h, w = heat.shape
    scores = np.nan_to_num(heat.ravel(), nan=-1.0)
    rng = np.random.default_rng(conf.seed)
    if conf.strategy in (PIXSELECT, HIGH, LOW):
        maxima = nms_maxima(heat, conf.nms).ravel()
    if conf.strategy == PIXSELECT:
        return _top(np.flatnonzero(maxima & (scores >= conf.threshold)), scores, conf.max_kps)
    if conf.strategy == XFEAT_REL:  # the map given is the backbone's reliability (the localizer passes it)
        return _top(np.flatnonzero(nms_maxima(heat, conf.nms).ravel()), scores, conf.max_kps)
    if conf.strategy == HIGH:
        return _top(np.flatnonzero(maxima & (scores > conf.high_threshold)), scores, conf.max_kps)
    if conf.strategy == LOW:
        band = np.flatnonzero(~maxima & (np.abs(scores - conf.low_score) <= conf.low_band))
        if len(band) > conf.max_kps:
            band = np.sort(rng.choice(band, conf.max_kps, replace=False))
        return band
    if conf.strategy == DENSE:
        return dense_grid(h, w, conf.dense_count)
    if conf.strategy == RANDOM:
        return np.sort(rng.choice(h * w, min(conf.max_kps, h * w), replace=False))
    raise ValueError(f"unknown selection strategy {conf.strategy!r}")
