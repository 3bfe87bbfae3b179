"""The ``guided`` strategy: the heatmap as a detector and the predicted coordinates as a prior for matching to the map.

1. Keypoints: the query's SIFT keypoints, kept where the heatmap (bilinear at the keypoint) scores >= T, at most K
   by score (the heatmap as the outlier filter the paper says it is). By default SIFT runs only inside that region
   (:func:`heat_mask`; the localizer passes it to the extractor).
2. Candidates: the map's 3D points within ``radius`` of the keypoint's predicted scene coordinate (the network's
   output cell holding the keypoint), from a KD-tree built once per scene; no candidate, no match. The radius is
   the setting's or :func:`auto_radius` of the prior's measured error (:func:`prior_errors`).
3. The keypoint's descriptor against those candidates only: each candidate point's distance is its nearest
   observation's (one observation per point with :func:`mean_descriptors`); the ratio test runs between the two
   nearest *points* (a lone candidate passes), one match per 3D point (the most distinctive); then PnP-RANSAC with
   the configured backend. Where a keypoint's candidates are much of the map (a loose prior against a small map)
   the same matches come cheaper from every keypoint against every point, masked to the radius (:func:`_match_dense`);
   ``guided_candidates`` k > 0 keeps only each keypoint's k nearest candidates (:func:`_match_nearest`).

Ablations (strategies of their own, so that one ``compare`` run shows what each half buys): ``guided_noheat`` keeps
every SIFT keypoint (no heatmap filter, no K), ``guided_noprior`` matches the kept keypoints against the whole map
(the ``sift`` strategy's matcher).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from scipy.ndimage import map_coordinates
from scipy.spatial import cKDTree

from pixviz.core.prediction import Prediction
from pixviz.core.sift import MapMatcher, SiftMap, one_per_point
from pixviz.util.errors import PixvizError

PointDescriptors = Literal["mean", "all"]


def mean_descriptors(sift_map: SiftMap) -> SiftMap:
    """One descriptor per 3D point: the mean of its observations', scaled to their median length (a COLMAP SIFT
    descriptor's 512, XFeat's 1) so that distances to a query's descriptors keep their scale. The default: matching
    every observation instead costs several times the matching for a little accuracy (docs/guided.md)."""
    ids, first, inv = np.unique(sift_map.point_ids_M, return_index=True, return_inverse=True)
    mean = np.zeros((len(ids), sift_map.descriptors_MD.shape[1]))
    np.add.at(mean, inv, sift_map.descriptors_MD)
    length = float(np.median(np.linalg.norm(sift_map.descriptors_MD, axis=1))) if len(mean) else 1.0
    mean *= length / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-9)
    return SiftMap(mean.astype(np.float32), ids, sift_map.xyz_M3[first])


class CandidateIndex:
    """The map's 3D points in a KD-tree, each with the rows of its observations' descriptors (``all``) or with one
    descriptor, their mean (``mean``: :func:`mean_descriptors`)."""

    def __init__(self, sift_map: SiftMap, descriptors: PointDescriptors = "all") -> None:
        if descriptors == "mean":
            sift_map = mean_descriptors(sift_map)
        ids, first, point_M = np.unique(sift_map.point_ids_M, return_index=True, return_inverse=True)
        self.map = sift_map
        self.xyz_P3 = sift_map.xyz_M3[first]
        self.obs_order_M = np.argsort(point_M, kind="stable")  # observations grouped by point
        self.obs_start_P1 = np.searchsorted(point_M[self.obs_order_M], np.arange(len(ids) + 1))
        self.point_rows = self.obs_order_M[self.obs_start_P1[:-1]]  # per point, its first observation's row
        self.tree = cKDTree(self.xyz_P3)
        # for the dense matching (:func:`_match_dense`): the points centred, in float32 (squared distances then
        # off by ~1e-4 of the radius's square at the default scene's 50 m from its centre)
        self._centre_3 = self.xyz_P3.mean(0) if len(self.xyz_P3) else np.zeros(3)
        self._centred_P3 = (self.xyz_P3 - self._centre_3).astype(np.float32)
        self._sq_P = (self._centred_P3.astype(np.float64) ** 2).sum(1).astype(np.float32)
        self._typical: dict[float, float] = {}

    def candidates(self, xyz_N3: np.ndarray, radius: float) -> list[list[int]]:
        """Per query coordinate, the rows of the points within ``radius`` (scene units)."""
        if not len(xyz_N3):
            return []
        # unsorted: the matching orders candidates itself (sorting cost more than it saved)
        return list(self.tree.query_ball_point(np.asarray(xyz_N3, dtype=np.float64), r=float(radius),
                                               return_sorted=False))

    def candidate_pairs(self, xyz_N3: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`candidates` flattened: how many each query coordinate has (N,), and their rows, grouped by query
        (in no order within a query); from the two trees' pairs as arrays, with no Python object per candidate."""
        xyz = np.asarray(xyz_N3, dtype=np.float64).reshape(-1, 3)
        if not len(xyz) or not len(self.xyz_P3):
            return np.zeros(len(xyz), np.int64), np.zeros(0, np.int64)
        pairs = cKDTree(xyz).sparse_distance_matrix(self.tree, float(radius), output_type="ndarray")
        by_query = np.argsort(pairs["i"], kind="stable")
        return np.bincount(pairs["i"], minlength=len(xyz)).astype(np.int64), pairs["j"][by_query].astype(np.int64)

    @property
    def single_descriptor(self) -> bool:
        """Whether each point has one descriptor (``mean``): the fixed-size matching of :func:`_match_nearest`, the
        pairs' of :func:`_match_pairs`."""
        return len(self.map.point_ids_M) == len(self.xyz_P3)

    def typical_candidates(self, radius: float) -> float:
        """The median number of map points within ``radius`` of a map point (256 spread over the map; once per
        radius): about how many candidates a keypoint whose prediction lies on the map's surfaces gets."""
        radius = float(radius)
        if radius not in self._typical:
            sample = self.xyz_P3[:: max(1, len(self.xyz_P3) // 256)]
            counts = self.tree.query_ball_point(sample, r=radius, return_length=True) if len(sample) else [0]
            self._typical[radius] = float(np.median(counts))
        return self._typical[radius]

    def dense_pays(self, radius: float) -> bool:
        """Whether matching every kept keypoint against every map point (masked to the radius) is cheaper than the
        KD-tree's candidate lists: when a keypoint's candidates are at least ``DENSE_FRACTION`` of the map."""
        return self.single_descriptor and self.typical_candidates(radius) >= DENSE_FRACTION * len(self.xyz_P3)

    def near_mask(self, xyz_N3: np.ndarray, radius: float) -> np.ndarray:
        """(N, P) bool: the points within ``radius`` of each coordinate (what :meth:`candidates` lists)."""
        x_N3 = (np.asarray(xyz_N3, dtype=np.float64) - self._centre_3).astype(np.float32)
        d2_NP = (x_N3 * x_N3).sum(1)[:, None] + self._sq_P[None, :] - 2.0 * (x_N3 @ self._centred_P3.T)
        return d2_NP <= np.float32(radius) ** 2

    def nearest(self, xyz_N3: np.ndarray, radius: float, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Per query coordinate, the rows of its ``k`` nearest points within ``radius`` (N, k), and which are real
        (a query with fewer than ``k`` within the radius has the rest marked False)."""
        if not len(xyz_N3):
            return np.zeros((0, k), np.int64), np.zeros((0, k), bool)
        _, nn_Nk = self.tree.query(np.asarray(xyz_N3, dtype=np.float64), k=k, distance_upper_bound=float(radius))
        nn_Nk = nn_Nk.reshape(len(xyz_N3), k)
        valid_Nk = nn_Nk < len(self.xyz_P3)
        return np.where(valid_Nk, nn_Nk, 0), valid_Nk

    def observations(self, points: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """Observation rows of ``points`` and, for each, its position in ``points``."""
        pts = np.asarray(points, dtype=np.int64)
        counts = self.obs_start_P1[pts + 1] - self.obs_start_P1[pts]
        starts = np.repeat(self.obs_start_P1[pts], counts)
        offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        return self.obs_order_M[starts + offsets], np.repeat(np.arange(len(pts)), counts)


def heat_at(pred: Prediction, uv_N2: np.ndarray) -> np.ndarray:
    """The heatmap, bilinear, at pixel positions (COLMAP convention, as the cells' ``uv_hw2``)."""
    fy, fx = _cell_coords(pred, uv_N2)
    return map_coordinates(np.nan_to_num(pred.heatmap_hw.astype(np.float64)), [fy, fx], order=1, mode="nearest")


def heat_mask(pred: Prediction, threshold: float, shape_HW: tuple[int, int]) -> np.ndarray:
    """uint8 mask (255 where the heatmap, bilinear as :func:`heat_at`, scores >= ``threshold``) of an image of
    ``shape_HW``: where the ``kept`` extraction looks for keypoints. cv2.remap, because :func:`heat_at` over every
    pixel of a 640 x 480 image took 46 ms."""
    h, w = shape_HW
    n = max(h, w)
    centres = np.arange(n) + 0.5  # pixel centres, COLMAP convention: row k's y and column k's x
    fy, fx = _cell_coords(pred, np.stack([centres, centres], 1))
    map_x = np.ascontiguousarray(np.broadcast_to(fx[:w].astype(np.float32)[None, :], (h, w)))
    map_y = np.ascontiguousarray(np.broadcast_to(fy[:h].astype(np.float32)[:, None], (h, w)))
    heat = np.nan_to_num(pred.heatmap_hw.astype(np.float32))
    up = cv2.remap(heat, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.where(up >= threshold, 255, 0).astype(np.uint8)


def cell_of(pred: Prediction, uv_N2: np.ndarray) -> np.ndarray:
    """Flat index of the output cell holding each pixel position."""
    h, w = pred.heatmap_hw.shape
    fy, fx = _cell_coords(pred, uv_N2)
    return np.clip(np.rint(fy), 0, h - 1).astype(np.int64) * w + np.clip(np.rint(fx), 0, w - 1).astype(np.int64)


def _cell_coords(pred: Prediction, uv_N2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    uv = pred.uv_hw2
    h, w = pred.heatmap_hw.shape
    sx = (uv[0, -1, 0] - uv[0, 0, 0]) / max(w - 1, 1)
    sy = (uv[-1, 0, 1] - uv[0, 0, 1]) / max(h - 1, 1)
    return (uv_N2[:, 1] - uv[0, 0, 1]) / sy, (uv_N2[:, 0] - uv[0, 0, 0]) / sx


@dataclass
class GuidedMatches:
    """What the strategy matched, and what it kept and dropped on the way (for the viewer)."""

    uv_N2: np.ndarray
    xyz_N3: np.ndarray
    scores_N: np.ndarray
    feature_idx_N: np.ndarray  # the matched features' indices among the image's keypoints
    point_ids_N: np.ndarray  # the matched 3D points' ids
    kept_K: np.ndarray  # indices of the keypoints the heatmap kept
    heat_F: np.ndarray  # the heatmap at every keypoint (0 without a network)
    n_with_candidates: int  # kept keypoints with at least one candidate point (all of them without the prior)
    timings: dict[str, float]


# The automatic radius: this many times the prior's median error on the map's own observations (train images), so
# that it follows the scene's units and the network's error; the sweep that chose 4: docs/guided.md, "The automatic
# radius".
AUTO_FACTOR = 4.0


def prior_errors(pred: Prediction, uv_N2: np.ndarray, xyz_N3: np.ndarray) -> np.ndarray:
    """Distances between the predicted coordinate at each pixel (its output cell's) and its 3D point."""
    if not len(uv_N2):
        return np.zeros(0)
    return np.linalg.norm(pred.coords_at(cell_of(pred, uv_N2)).astype(np.float64) - xyz_N3, axis=1)


def auto_radius(median_error: float) -> float:
    """The candidates' radius for a prior whose median error on the map's observations is ``median_error``."""
    return AUTO_FACTOR * float(median_error)


PRIOR_IMAGES = 8  # train images the automatic radius is measured on (one forward each, once per localizer)


def median_prior_error(scene, prediction: Callable[[str], Prediction], images: int = PRIOR_IMAGES) -> float:
    """The network's median coordinate error at the map's observations in up to ``images`` train images spread over
    the list (scene units): what the automatic radius scales. ``prediction``: image name -> its network outputs."""
    names = scene.train_names
    errs = []
    for name in names[::max(1, len(names) // images)][:images]:
        uv, xyz, _ids = scene.observations(name)
        if len(uv):
            errs.append(prior_errors(prediction(name), uv, xyz))
    if not errs:
        raise PixvizError("the map's train images have no 3D points to measure the guided radius on; "
                          "set --guided-radius", path=scene.root)
    return float(np.median(np.concatenate(errs)))


def radius(setting: float, median_error: Callable[[], float]) -> float:
    """The candidates' radius in scene units: ``setting`` when > 0, else :func:`auto_radius` of ``median_error()``
    (measured only then)."""
    return float(setting) if setting > 0 else auto_radius(median_error())


def keep_reliable(heat_F: np.ndarray, threshold: float, max_kps: int) -> np.ndarray:
    """Indices of the keypoints scoring >= ``threshold``, at most ``max_kps``, best first."""
    idx = np.flatnonzero(heat_F >= threshold)
    return idx[np.argsort(-heat_F[idx], kind="stable")][: max(int(max_kps), 0)]


def match_guided(pred: Prediction | None, uv_F2: np.ndarray, desc_FD: np.ndarray, index: CandidateIndex,
                 matcher: MapMatcher, sel, *, radius: float, heatmap: bool = True, prior: bool = True
                 ) -> GuidedMatches:
    """Steps 1-3 of the module docstring on one query's features, SIFT's or XFeat's (``sel``: a SelectConfig's
    guided fields; ``radius``: the candidates' radius in scene units, :func:`auto_radius` when the setting is 0;
    ``pred`` None: neither heatmap nor prior, the features matched to the whole map)."""
    t0 = time.perf_counter()
    heat_F = heat_at(pred, uv_F2) if pred is not None and len(uv_F2) else np.zeros(len(uv_F2))
    kept = keep_reliable(heat_F, sel.guided_threshold, sel.guided_max_kps) if heatmap else np.arange(len(uv_F2))
    t1 = time.perf_counter()
    if not prior:
        m = matcher.match_features(uv_F2[kept], desc_FD[kept], feature_idx_N=kept)
        t2 = time.perf_counter()
        return GuidedMatches(m["uv_N2"], m["xyz_N3"], m["scores_N"], m["feature_idx_N"], m["point_ids_N"], kept,
                             heat_F, len(kept),
                             {"filter": (t1 - t0) * 1e3, "candidates": 0.0, "match": (t2 - t1) * 1e3})
    cells_K = cell_of(pred, uv_F2[kept])
    xyz_K3 = pred.coords_at(cells_K).astype(np.float64)
    k = int(sel.guided_candidates)
    if k <= 0 and index.dense_pays(radius):
        q, obs, score, n_with, near_ms = _match_dense(kept, xyz_K3, desc_FD, index, radius, sel.guided_ratio)
        t2 = t1 + near_ms / 1e3  # the radius test's share, reported as the candidates' stage
    elif k <= 0 and index.single_descriptor:
        n_K, points = index.candidate_pairs(xyz_K3, radius)
        n_with = int(np.count_nonzero(n_K))
        t2 = time.perf_counter()
        q, obs, score = _match_pairs(kept, n_K, points, desc_FD, index, sel.guided_ratio)
    elif k > 0 and index.single_descriptor:
        nn_Kk, valid_Kk = index.nearest(xyz_K3, radius, k)
        n_with = int(valid_Kk[:, 0].sum())
        t2 = time.perf_counter()
        q, obs, score = _match_nearest(kept, nn_Kk, valid_Kk, desc_FD, index, sel.guided_ratio)
    else:
        if k > 0:  # every observation's descriptor: the k nearest points through the general matching
            nn_Kk, valid_Kk = index.nearest(xyz_K3, radius, k)
            cands = [row[ok].tolist() for row, ok in zip(nn_Kk, valid_Kk)]
        else:
            cands = index.candidates(xyz_K3, radius)
        n_with = sum(1 for c in cands if c)
        t2 = time.perf_counter()
        q, obs, score = _match_candidates(kept, cands, desc_FD, index, sel.guided_ratio, locality_K=cells_K)
    q, obs, score = one_per_point(q, obs, score, index.map.point_ids_M)
    t3 = time.perf_counter()
    return GuidedMatches(uv_F2[q].reshape(-1, 2), index.map.xyz_M3[obs].reshape(-1, 3), score, q,
                         index.map.point_ids_M[obs].reshape(-1), kept, heat_F, n_with,
                         # candidates: the coordinate head on the kept keypoints' cells, then the KD-tree
                         {"filter": (t1 - t0) * 1e3, "candidates": (t2 - t1) * 1e3, "match": (t3 - t2) * 1e3})


# Dense matching costs per (kept keypoint, map point), the candidate lists per (keypoint, candidate) pair, about 30x
# more: dense pays once a keypoint's candidates are a few percent of the map (docs/guided.md, "The dense matching").
DENSE_FRACTION = 1 / 40
DENSE_ENTRIES = 1 << 24  # (keypoint, point) entries per chunk of the dense matching: ~150 MB of its matrices


def _match_dense(kept: np.ndarray, xyz_K3: np.ndarray, desc_FD: np.ndarray, index: CandidateIndex, radius: float,
                 ratio: float, *, chunk: int = 256) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float]:
    """:func:`_match_candidates` for one descriptor per point without candidate lists: per chunk of kept keypoints,
    the radius test against every point, then one product against the points any of them has as a candidate.
    Returns (feature index, point row, 1 - ratio, keypoints with a candidate, the radius test's ms)."""
    b_PD = index.map.descriptors_MD
    chunk = max(1, min(chunk, DENSE_ENTRIES // max(len(b_PD), 1)))  # a big map: fewer keypoints per chunk
    q, best, score, n_with, near_s = [], [], [], 0, 0.0
    for i in range(0, len(kept), chunk):
        t0 = time.perf_counter()
        near_CP = index.near_mask(xyz_K3[i:i + chunk], radius)
        cols = np.flatnonzero(near_CP.any(0))
        near_CP = near_CP[:, cols]
        near_s += time.perf_counter() - t0
        n_with += int(near_CP.any(1).sum())
        if not len(cols):
            continue
        a_CD = desc_FD[kept[i:i + chunk]].astype(np.float32)
        b_UD = b_PD[cols].astype(np.float32, copy=False)
        d2_CU = (a_CD * a_CD).sum(1)[:, None] + (b_UD * b_UD).sum(1)[None, :] - 2.0 * (a_CD @ b_UD.T)
        d2_CU[~near_CP] = np.inf
        rows = np.arange(len(a_CD))
        j1 = np.argmin(d2_CU, 1)
        m1 = d2_CU[rows, j1]  # a copy (fancy indexing)
        d2_CU[rows, j1] = np.inf
        ok, s = _ratio_test(np.sqrt(np.maximum(m1, 0.0)), np.sqrt(np.maximum(d2_CU.min(1), 0.0)), ratio)
        q.append(kept[i:i + chunk][ok])
        best.append(cols[j1[ok]])
        score.append(s)
    if not q:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64), 0, 0.0
    return (np.concatenate(q).astype(np.int64), np.concatenate(best).astype(np.int64),
            np.concatenate(score).astype(np.float64), n_with, near_s * 1e3)


PAIR_CHUNK = 1 << 15  # (keypoint, candidate) pairs per chunk of :func:`_match_pairs`: 16 MB a side at 128-d


def _match_pairs(kept: np.ndarray, n_K: np.ndarray, points_P: np.ndarray, desc_FD: np.ndarray,
                 index: CandidateIndex, ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_match_candidates` for one descriptor per point: each (keypoint, candidate) pair's distance from the
    two descriptors themselves (``n_K`` candidates per kept keypoint, their rows ``points_P`` grouped by keypoint, as
    :meth:`CandidateIndex.candidate_pairs` gives), then the nearest and second nearest per keypoint; no loop over
    keypoints (a few tens of candidates each: the products of :func:`_match_candidates` were mostly overhead)."""
    if not n_K.sum():
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64)
    rows_P = index.point_rows[points_P]
    b_MD, a_KD = index.map.descriptors_MD, desc_FD[kept]
    kp_P = np.repeat(np.arange(len(kept)), n_K)
    dist_P = np.empty(len(points_P), np.float32)
    for i in range(0, len(points_P), PAIR_CHUNK):
        diff = a_KD[kp_P[i:i + PAIR_CHUNK]].astype(np.float32) - b_MD[rows_P[i:i + PAIR_CHUNK]]
        dist_P[i:i + PAIR_CHUNK] = np.sqrt(np.einsum("pd,pd->p", diff, diff))
    has = n_K > 0
    start_H = (np.cumsum(n_K) - n_K)[has]
    d1_H = np.minimum.reduceat(dist_P, start_H)
    at_min = np.flatnonzero(dist_P == np.repeat(d1_H, n_K[has]))
    best_H = at_min[np.r_[True, np.diff(kp_P[at_min]) > 0]]  # the first pair at its keypoint's minimum
    dist_P[best_H] = np.inf
    d2_H = np.where(n_K[has] > 1, np.minimum.reduceat(dist_P, start_H), np.inf)
    ok, score = _ratio_test(d1_H.astype(np.float64), d2_H.astype(np.float64), ratio)
    return kept[has][ok].astype(np.int64), rows_P[best_H][ok], score


def _match_nearest(kept: np.ndarray, nn_Kk: np.ndarray, valid_Kk: np.ndarray, desc_FD: np.ndarray,
                   index: CandidateIndex, ratio: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_match_candidates` for one descriptor per point and a fixed number of candidates per keypoint: one
    gather of the candidates' descriptors (K, k, 128) and one batched product, no loop."""
    if not len(kept):
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64)
    a_KD = desc_FD[kept].astype(np.float32)
    b_MD = index.map.descriptors_MD
    b_KkD = b_MD[nn_Kk].astype(np.float32, copy=False)
    d2_Kk = (a_KD * a_KD).sum(1)[:, None] + (b_KkD * b_KkD).sum(2) - 2.0 * np.einsum("kd,kjd->kj", a_KD, b_KkD)
    d2_Kk = np.where(valid_Kk, np.maximum(d2_Kk, 0.0), np.inf)
    if d2_Kk.shape[1] > 1:
        two_K2 = np.argpartition(d2_Kk, 1, axis=1)[:, :2]  # the nearest first, then the second nearest
        pair_K2 = np.take_along_axis(d2_Kk, two_K2, 1)
    else:
        two_K2 = np.zeros((len(kept), 2), np.int64)
        pair_K2 = np.stack([d2_Kk[:, 0], np.full(len(kept), np.inf)], 1)
    ok, score = _ratio_test(np.sqrt(pair_K2[:, 0]), np.sqrt(pair_K2[:, 1]), ratio)
    best = nn_Kk[np.arange(len(kept)), two_K2[:, 0]]
    return kept[ok].astype(np.int64), best[ok].astype(np.int64), score


def _ratio_test(d1_N: np.ndarray, dn_N: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """From the descriptor distances to the nearest and second nearest candidate point: which pass the ratio test (a
    lone candidate, second = inf, passes; none, first = inf, does not) and their scores, 1 - ratio (1 when lone)."""
    ok = np.isfinite(d1_N) & (d1_N < ratio * dn_N)
    d1, dn = d1_N[ok], dn_N[ok]
    lone = ~np.isfinite(dn)
    return ok, np.where(lone, 1.0, 1.0 - d1 / np.where(lone | (dn <= 0), 1.0, dn)).astype(np.float64)


def _match_candidates(kept: np.ndarray, cands: list[list[int]], desc_FD: np.ndarray, index: CandidateIndex,
                      ratio: float, *, chunk: int = 32, locality_K: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per kept keypoint, the nearest candidate point (by its nearest observation) if it passes the ratio test
    against the second nearest point. Returns (feature index, observation row, 1 - ratio), in ``kept``'s order.

    Vectorized over ``chunk`` keypoints at a time, taken in ``locality_K`` order (their output cells) so that a
    chunk's keypoints share candidates: one matrix product per chunk against the observations it meets (3x faster
    than a loop over keypoints, and than bigger chunks in raster order)."""
    order = np.argsort(locality_K, kind="stable") if locality_K is not None else np.arange(len(kept))
    out = [_match_chunk(kept[order[i:i + chunk]], [cands[j] for j in order[i:i + chunk]], desc_FD, index, ratio)
           for i in range(0, len(kept), chunk)]
    if not out:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64)
    q, obs, score = (np.concatenate(parts) for parts in zip(*out))
    back = np.argsort(np.searchsorted(kept, q) if np.all(np.diff(kept) > 0) else _positions(kept, q), kind="stable")
    return q[back], obs[back], score[back]


def _positions(kept: np.ndarray, q: np.ndarray) -> np.ndarray:
    where = {int(f): i for i, f in enumerate(kept)}
    return np.array([where[int(f)] for f in q], np.int64)


def _match_chunk(kept, cands, desc_FD, index: CandidateIndex, ratio: float):
    n_cand = np.array([len(c) for c in cands], np.int64)
    if not n_cand.sum():
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float64)
    cand_kp = np.repeat(np.arange(len(kept)), n_cand)  # per candidate (keypoint, point) pair: its keypoint
    cand_point = np.concatenate([np.asarray(c, np.int64) for c in cands if c])
    rows, owner = index.observations(cand_point)  # observations grouped by candidate pair, in order
    # Distances by one matrix product between the chunk's descriptors and the observations they meet (gathering a
    # descriptor per pair instead moved ~100 MB per chunk at radius 1 and took longer than the loop it replaced).
    # The chunk's distinct candidate points and their observations: column k of the product is urows[k]; a
    # pair's j-th observation is its point's j-th.
    upoints, pair_point = np.unique(cand_point, return_inverse=True)
    urows, uowner = index.observations(upoints)
    ustart = np.searchsorted(uowner, np.arange(len(upoints)))
    starts = np.searchsorted(owner, np.arange(len(cand_point)))
    col = ustart[pair_point[owner]] + (np.arange(len(owner)) - starts[owner])
    a = desc_FD[kept].astype(np.float32)
    b = index.map.descriptors_MD[urows].astype(np.float32)
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    dist = np.sqrt(np.maximum(d2[cand_kp[owner], col], 0.0))
    per_cand = np.minimum.reduceat(dist, starts)  # a point's distance: its nearest observation's
    # the nearest observation of each candidate pair (the match's descriptor row): the first reaching the minimum
    at_min = np.flatnonzero(dist == per_cand[owner])
    _, first = np.unique(owner[at_min], return_index=True)
    best_obs = rows[at_min[first]]
    # per keypoint: the nearest and second nearest candidate point
    by_kp = np.lexsort((per_cand, cand_kp))
    kp_start = np.searchsorted(cand_kp[by_kp], np.arange(len(kept)))
    has = n_cand > 0
    best = by_kp[kp_start[has]]
    d1 = per_cand[best]
    d2 = np.where(n_cand[has] > 1, per_cand[by_kp[np.minimum(kp_start[has] + 1, len(by_kp) - 1)]], np.inf)
    ok, score = _ratio_test(d1, d2, ratio)
    return kept[has][ok].astype(np.int64), best_obs[best][ok], score
