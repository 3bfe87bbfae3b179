"""The selected cells found in the map's train views by warped-patch correlation, their points triangulated there.

A cell's predicted coordinate is off mostly across its viewing ray, by most of a cell and coherently over its
neighbours (docs/mapping.md, A4 and A6), and that coherence is what costs the pose. Given a first pose from the
cells, each cell's query patch is warped into the train views nearest that pose (through the plane through its
predicted point, facing the query camera), searched for around where the predicted point projects there, and the
peak refined (:mod:`pixviz.core.patch_align`). The point is then triangulated from the two views that correlate
best (their poses are the map's), or, where only one does or the two rays meet at too narrow an angle, put on that
view's ray at the predicted depth. The network picks the pixels and says roughly where they are; the map's images
say exactly where.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from pixviz.core.patch_align import FLAT_STD, TrainImages, ncc_peaks, refine, warp_patches
from pixviz.data.geometry import Pose, triangulate_dlt, unproject


@dataclass(frozen=True)
class CellAlignConfig:
    """``views`` train views nearest the first pose searched, ``search`` pixels either way of the predicted point's
    projection, with a patch of ``2 half + 1`` pixels, kept at a correlation >= ``min_ncc``; two views' rays
    triangulate a point when they meet at >= ``min_angle_deg``."""

    views: int = 4
    search: int = 8
    half: int = 7
    min_ncc: float = 0.8
    min_angle_deg: float = 1.0


class _Query:
    """The query as the one source view :func:`warp_patches` cuts patches from."""

    def __init__(self, gray_HW: np.ndarray, camera: pycolmap.Camera, pose: Pose) -> None:
        self._gray, self._camera, self.poses = gray_HW, camera, {0: pose}

    def camera(self, _id) -> pycolmap.Camera:
        return self._camera

    def gray(self, _id) -> np.ndarray:
        return self._gray


def nearest_views(train: TrainImages, pose: Pose, k: int) -> list[int]:
    """The ``k`` train views nearest ``pose``: camera centres' distance plus a tenth of a scene unit per degree
    between the viewing directions (so that a view looking elsewhere from nearby comes later)."""
    ids = np.fromiter(train.poses, np.int64)
    centres = np.array([train.poses[int(i)].center for i in ids])
    forward = np.array([train.poses[int(i)].R[2] for i in ids])
    angle = np.degrees(np.arccos(np.clip(forward @ pose.R[2], -1.0, 1.0)))
    order = np.argsort(np.linalg.norm(centres - pose.center, axis=1) + 0.1 * angle, kind="stable")
    return [int(i) for i in ids[order[:k]]]


def _peaks_in_view(query: _Query, train: TrainImages, view: int, gray_HW: np.ndarray, uv_N2: np.ndarray,
                   xyz_N3: np.ndarray, conf: CellAlignConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each cell's warped patch correlates best in ``view`` (its grey levels ``gray_HW``), at the correlation's
    sub-pixel peak: ``(position (N, 2), correlation (N,), patches (N, P, P))``; the correlation is -1 where the cell
    falls outside the view or its patch is flat."""
    cam, margin = train.camera(view), conf.half + conf.search
    patches, centre, valid = warp_patches(query, np.zeros(len(uv_N2), np.int64), uv_N2, xyz_N3, cam,
                                          train.poses[view], conf.half)
    inside = (valid & (centre >= margin).all(1) & (centre[:, 0] < cam.width - margin)
              & (centre[:, 1] < cam.height - margin) & (patches.std((1, 2)) >= FLAT_STD))
    pos, ncc = np.zeros((len(uv_N2), 2)), np.full(len(uv_N2), -1.0)
    k = np.flatnonzero(inside)
    if len(k):
        offset, ncc[k] = ncc_peaks(gray_HW, centre[k], patches[k], conf.search)
        pos[k] = centre[k] + offset
    return pos, ncc, patches


def _triangulate(train: TrainImages, views_N2: np.ndarray, uv_N22: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row's point from its two views: ``(points (N, 3), angle between the rays in degrees (N,))``; NaN where
    the point lies behind a view."""
    P_N234 = np.empty((len(views_N2), 2, 3, 4))
    ray_N22 = np.empty((len(views_N2), 2, 2))
    for v in np.unique(views_N2):
        pose, at = train.poses[int(v)], views_N2 == v
        P_N234[at] = pose.matrix[:3]
        ray_N22[at] = train.camera(v).cam_from_img(uv_N22[at])
    X_N3 = triangulate_dlt(P_N234, ray_N22)
    x_N23 = np.einsum("nkij,nj->nki", P_N234, np.hstack([X_N3, np.ones((len(X_N3), 1))]))
    X_N3[~(x_N23[..., 2] > 0).all(1)] = np.nan  # (NaN compares False: the point at infinity too)
    d_N23 = np.einsum("nkji,nkj->nki", P_N234[..., :3], np.concatenate([ray_N22, np.ones_like(ray_N22[..., :1])], -1))
    d_N23 /= np.linalg.norm(d_N23, axis=-1, keepdims=True)  # the rays' world directions: R^T (x, y, 1)
    return X_N3, np.degrees(np.arccos(np.clip((d_N23[:, 0] * d_N23[:, 1]).sum(1), -1.0, 1.0)))


def align_cells(train: TrainImages, gray_HW: np.ndarray, camera: pycolmap.Camera, pose: Pose, uv_N2: np.ndarray,
                xyz_N3: np.ndarray, conf: CellAlignConfig = CellAlignConfig()) -> tuple[np.ndarray, np.ndarray]:
    """The cells' points from the train views (``(xyz (N, 3), aligned (N,))``; the rows not aligned keep their
    predicted point). ``pose``: the query's first pose; ``gray_HW``: its grey levels (float32)."""
    uv_N2, xyz_N3 = np.asarray(uv_N2, np.float64), np.asarray(xyz_N3, np.float64)
    out, n = xyz_N3.copy(), len(uv_N2)
    views = nearest_views(train, pose, conf.views)
    if not n or not views:
        return out, np.zeros(n, bool)
    query = _Query(gray_HW, camera, pose)
    grays = [train.gray(v).astype(np.float32) for v in views]  # (uint8 samples would round the sub-pixel fit)
    found = [_peaks_in_view(query, train, v, g, uv_N2, xyz_N3, conf) for v, g in zip(views, grays)]
    pos_VN2, ncc_VN = np.stack([f[0] for f in found]), np.stack([f[1] for f in found])
    best_N2 = np.argsort(-ncc_VN, axis=0, kind="stable")[:2].T  # each cell's two best views (indices into views)
    rows = np.arange(n)
    seen = (ncc_VN[best_N2[:, 0], rows] >= conf.min_ncc)
    two = seen & (ncc_VN[best_N2[:, 1], rows] >= conf.min_ncc) if len(views) > 1 else np.zeros(n, bool)
    for j, used in ((0, seen), (1, two))[:best_N2.shape[1]]:  # Gauss-Newton on the peaks used only (a third)
        for vi in np.unique(best_N2[used, j]):
            k = np.flatnonzero(used & (best_N2[:, j] == vi))
            pos_VN2[vi, k] = refine(grays[vi], pos_VN2[vi, k], found[vi][2][k])
    ids = np.asarray(views)[best_N2]
    if two.any():
        k = np.flatnonzero(two)
        X, angle = _triangulate(train, ids[k], np.stack([pos_VN2[best_N2[k, 0], k], pos_VN2[best_N2[k, 1], k]], 1))
        ok = np.isfinite(X).all(1) & (angle >= conf.min_angle_deg)
        out[k[ok]] = X[ok]
        two[k[~ok]] = False
    one = seen & ~two  # seen in one view (or two too close together): that view's ray at the predicted depth
    for v in np.unique(ids[one, 0]):
        k = np.flatnonzero(one & (ids[:, 0] == v))
        vpose = train.poses[int(v)]
        depth = vpose.transform(xyz_N3[k])[:, 2]
        out[k] = unproject(train.camera(v), vpose, pos_VN2[best_N2[k, 0], k], depth)
    return out, seen
