"""Sub-pixel alignment of keypoints by patch correlation, the patch warped between the two views by the poses.

XFeat's keypoints are about half a pixel off where SIFT's are a fifth (docs/guided.md), and a match's pose error
follows that residual. Given a point's 3D position and an observation of it in a posed source view, the source
patch around the observation is warped into the destination view by the homography of the plane through the point
that faces the source camera, then slid over the destination image around the keypoint: the normalized cross-
correlation's peak, refined by Gauss-Newton on the patch's position, is where the source observation lies in the
destination view. The map's observations are aligned to one observation of their point this way before it is
triangulated again (:mod:`pixviz.core.feature_map`); a query's matches to their point's nearest observation, the
query's pose taken from a first PnP (:class:`pixviz.core.localizer.Localizer`). Any camera model: pixels go through
pycolmap's ``cam_from_img`` / ``img_from_cam``; positions in the COLMAP convention (pixel centres at +0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pycolmap

from pixviz.data.geometry import Pose
from pixviz.util import progress


@dataclass(frozen=True)
class AlignConfig:
    """A patch of ``2 half + 1`` pixels, searched ``search`` pixels either way; kept at a correlation >= ``min_ncc``."""

    half: int = 7
    search: int = 3
    min_ncc: float = 0.7


# A query's matches are aligned with 11 x 11 patches: as accurate as the map's 15 x 15 on the default scene, more
# on templeRing and the full-HD queries, in 0.6x the time (docs/guided.md, "The query's patch size").
QUERY_ALIGN = AlignConfig(half=5)


def _grid(half: int) -> np.ndarray:
    r = np.arange(-half, half + 1, dtype=np.float64)
    return np.stack(np.meshgrid(r, r), -1).reshape(-1, 2)  # row-major: x fastest


_REMAP_ROWS = 32766  # OpenCV's remap takes maps of fewer than SHRT_MAX = 2**15 - 1 rows (31 x 1057 is SHRT_MAX)


def _sample(gray_HW: np.ndarray, px_NP2: np.ndarray, side: int) -> np.ndarray:
    """``(N, side, side)`` of ``gray_HW`` bilinearly at COLMAP-convention positions ``px_NP2`` (``P = side**2``)."""
    n = len(px_NP2)
    if not n:
        return np.zeros((0, side, side), np.float32)
    m = (px_NP2.reshape(n * side, side, 2) - 0.5).astype(np.float32)
    rows = (_REMAP_ROWS // side) * side
    out = np.concatenate([cv2.remap(gray_HW, m[a:a + rows, :, 0], m[a:a + rows, :, 1], cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REPLICATE) for a in range(0, len(m), rows)])
    return out.reshape(n, side, side).astype(np.float32, copy=False)


def warp_patches(views, src_ids_N: np.ndarray, src_uv_N2: np.ndarray, X_N3: np.ndarray, dst_cam: pycolmap.Camera,
                 dst_pose: Pose, half: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The patches around ``src_uv_N2`` in the source views ``src_ids_N`` (``views``: :class:`TrainImages`, or
    anything with its ``gray``, ``camera`` and ``poses``) as the destination camera sees them, through the plane
    through each ``X`` facing its source camera. Returns ``(patches (N, 2h+1, 2h+1) float32, centres (N, 2): where
    each src_uv lands in the destination, valid (N,))``."""
    n, side = len(src_uv_N2), 2 * half + 1
    if not n:
        return np.zeros((0, side, side), np.float32), np.zeros((0, 2)), np.zeros(0, bool)
    src_ids_N = np.asarray(src_ids_N)
    ids = np.unique(src_ids_N)
    R_s = np.empty((n, 3, 3))
    t_s = np.empty((n, 3))
    ray = np.ones((n, 3))
    for i in ids:
        k = src_ids_N == i
        pose = views.poses[int(i)]
        R_s[k], t_s[k] = pose.R, pose.t
        ray[k, :2] = views.camera(i).cam_from_img(np.asarray(src_uv_N2, np.float64)[k])
    x_src = np.einsum("nij,nj->ni", R_s, X_N3) + t_s
    d = np.maximum(np.linalg.norm(x_src, axis=1), 1e-12)[:, None, None]
    R = np.einsum("ij,nkj->nik", dst_pose.R, R_s)  # dst.R @ src.R^T
    t = dst_pose.t[None] - np.einsum("nij,nj->ni", R, t_s)
    H_N33 = R + t[:, :, None] * x_src[:, None, :] / d ** 2  # src rays -> dst rays on the plane (normal x_src / d)
    x_dst = np.einsum("nij,nj->ni", H_N33, ray)
    valid = (x_dst[:, 2] > 1e-9) & (np.abs(np.linalg.det(H_N33)) > 1e-12)
    x_dst[~valid] = (0.0, 0.0, 1.0)
    H_N33[~valid] = np.eye(3)
    centre = dst_cam.img_from_cam(x_dst)
    valid &= np.isfinite(centre).all(1)
    centre[~valid] = 0.0
    pts = (centre[:, None, :] + _grid(half)[None]).reshape(-1, 2)
    ray_dst = np.hstack([dst_cam.cam_from_img(pts), np.ones((len(pts), 1))]).reshape(n, -1, 3)
    back = ray_dst @ np.linalg.inv(H_N33).transpose(0, 2, 1)  # dst rays -> src rays
    back *= np.sign(back[..., 2:3])
    valid &= (back[..., 2] > 1e-9).all(1)
    back[~valid] = (0.0, 0.0, 1.0)
    patches = np.zeros((n, side, side), np.float32)
    for i in ids:
        k = np.flatnonzero(src_ids_N == i)
        src_px = views.camera(i).img_from_cam(back[k].reshape(-1, 3)).reshape(len(k), -1, 2)
        ok = np.isfinite(src_px).all((1, 2))
        valid[k[~ok]] = False
        src_px[~ok] = 0.0
        patches[k] = _sample(views.gray(i), src_px, side)
    return patches, centre, valid


def ncc_peaks(gray_HW: np.ndarray, uv_N2: np.ndarray, patches_NPP: np.ndarray, search: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """Where each patch correlates best within ``search`` pixels of ``uv``: ``(offset (N, 2) sub-pixel, peak (N,))``;
    a peak on the search's border, or on a flat patch, gives a correlation of -1."""
    n, side = len(uv_N2), patches_NPP.shape[-1]
    if not n:
        return np.zeros((0, 2)), np.zeros(0)
    half = side // 2
    win = _sample(gray_HW, np.asarray(uv_N2, np.float64)[:, None, :] + _grid(half + search)[None], side + 2 * search)
    c = np.full((n, 2 * search + 1, 2 * search + 1), -1.0, np.float32)
    for i in range(n):  # OpenCV's correlation, row by row: several times numpy's batched products here
        c[i] = cv2.matchTemplate(win[i], patches_NPP[i], cv2.TM_CCOEFF_NORMED)
    c = np.nan_to_num(c, nan=-1.0)
    k = 2 * search + 1
    flat = c.reshape(n, -1).argmax(1)
    y, x = np.divmod(flat, k)
    peak = c.reshape(n, -1)[np.arange(n), flat]
    inside = (x > 0) & (x < k - 1) & (y > 0) & (y < k - 1)
    peak = np.where(inside, peak, -1.0)
    yc, xc = np.clip(y, 1, k - 2), np.clip(x, 1, k - 2)
    i = np.arange(n)
    return np.stack([xc - search + _vertex(c[i, yc, xc - 1], c[i, yc, xc], c[i, yc, xc + 1]),
                     yc - search + _vertex(c[i, yc - 1, xc], c[i, yc, xc], c[i, yc + 1, xc])], 1), peak


def _vertex(lo: np.ndarray, mid: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The parabola's vertex through three samples at -1, 0, 1 (0 where it is not a maximum)."""
    curv = lo - 2 * mid + hi
    return np.where(curv < 0, 0.5 * (lo - hi) / np.minimum(curv, -1e-12), 0.0).clip(-0.5, 0.5)


def align(dst_gray: np.ndarray, uv_N2: np.ndarray, patches_NPP: np.ndarray, valid_N: np.ndarray,
          conf: AlignConfig) -> tuple[np.ndarray, np.ndarray]:
    """``uv_N2`` moved to where the warped patches' centres lie in ``dst_gray``, searched around ``uv_N2``
    (``(uv, aligned (N,))``; the rows not aligned keep their position)."""
    offset, peak = ncc_peaks(dst_gray, uv_N2, patches_NPP, conf.search)
    ok = valid_N & (peak >= conf.min_ncc) & (patches_NPP.std((1, 2)) >= FLAT_STD)
    out = np.array(uv_N2, np.float64, copy=True)
    out[ok] += offset[ok]
    out[ok] = refine(dst_gray, out[ok], patches_NPP[ok])
    return out, ok


def refine(gray_HW: np.ndarray, uv_N2: np.ndarray, patches_NPP: np.ndarray, *, iterations: int = 3) -> np.ndarray:
    """Gauss-Newton on the patch's position (with a gain and an offset of grey levels, as the correlation allows):
    the parabola through the correlation's peak is biased where the peak is not symmetric. A row that moves more
    than a pixel from ``uv`` keeps ``uv``."""
    n, side = len(uv_N2), patches_NPP.shape[-1]
    if not n:
        return uv_N2
    grid = _grid(side // 2 + 1)
    T = patches_NPP.reshape(n, -1).astype(np.float64)
    uv = np.array(uv_N2, np.float64, copy=True)
    for _ in range(iterations):
        W = _sample(gray_HW, uv[:, None, :] + grid[None], side + 2).astype(np.float64)
        img = W[:, 1:-1, 1:-1].reshape(n, -1)
        gx = 0.5 * (W[:, 1:-1, 2:] - W[:, 1:-1, :-2]).reshape(n, -1)
        gy = 0.5 * (W[:, 2:, 1:-1] - W[:, :-2, 1:-1]).reshape(n, -1)
        A = np.stack([gx, gy, -T, -np.ones_like(T)], -1)  # img + gx dx + gy dy - a T - b = 0
        At = A.transpose(0, 2, 1)
        step = np.linalg.solve(At @ A + 1e-6 * np.eye(4), -(At @ img[..., None]))[..., 0]
        uv += np.clip(step[:, :2], -0.5, 0.5)
    far = np.linalg.norm(uv - uv_N2, axis=1) > 1.0
    uv[far] = uv_N2[far]
    return uv


FLAT_STD = 2.0  # grey levels: a patch flatter than this has no position to find


def to_gray(rgb_HW3: np.ndarray) -> np.ndarray:
    """The image as float32 grey levels (what the patches are cut from)."""
    return _gray_u8(rgb_HW3).astype(np.float32)


def _gray_u8(rgb_HW3: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(rgb_HW3), cv2.COLOR_RGB2GRAY)


class TrainImages:
    """The scene's train images by image id: name, camera, pose, and grey levels (uint8, read once: the patches are
    sampled from them, so float32 would cost four times the memory for a rounding error)."""

    def __init__(self, scene) -> None:
        self.scene = scene
        self.names = {scene.image(n).image_id: n for n in scene.train_names}
        self.poses = {i: scene.pose(n) for i, n in self.names.items()}
        self._u8: dict[int, np.ndarray] = {}

    def camera(self, image_id) -> pycolmap.Camera:
        return self.scene.camera(self.names[int(image_id)])

    def gray(self, image_id) -> np.ndarray:
        i = int(image_id)
        if i not in self._u8:
            self._u8[i] = _gray_u8(self.scene.load_rgb(self.names[i]))
        return self._u8[i]

    def load_all(self, desc: str = "train views") -> None:
        """Read every view now: before timed queries (a relocalizer serving queries holds its map's images), so that
        none pays for the first reads of the views it searches."""
        for i in progress.bar(self.names, desc=desc, unit="img"):
            self.gray(i)


class MapObservations:
    """A map's observations (a :class:`pixviz.core.sift.SiftMap` with ``image_ids_M`` and ``uv_M2``), to align a
    query's matches to: each match to its point's observation whose camera is nearest the query's first pose."""

    def __init__(self, scene, fmap, conf: AlignConfig = QUERY_ALIGN, *, train: TrainImages | None = None) -> None:
        self.conf = conf
        self.train = train or TrainImages(scene)  # (a localizer shares its own: the images are read once)
        self.usable = fmap.image_ids_M is not None and fmap.uv_M2 is not None
        if not self.usable:
            return
        self._order = np.argsort(fmap.point_ids_M, kind="stable")
        self._pids = fmap.point_ids_M[self._order]
        self.image_ids_M, self.uv_M2 = fmap.image_ids_M, fmap.uv_M2
        self._centre_M3 = np.array([self.train.poses[int(i)].center for i in fmap.image_ids_M])

    def nearest(self, point_ids_N: np.ndarray, centre_3: np.ndarray) -> np.ndarray:
        """Each point's observation row whose camera centre is nearest ``centre_3`` (-1: the point has none)."""
        lo = np.searchsorted(self._pids, point_ids_N, "left")
        count = np.searchsorted(self._pids, point_ids_N, "right") - lo
        out = np.full(len(point_ids_N), -1, np.int64)
        if not count.sum():
            return out
        seg = np.repeat(np.arange(len(count)), count)
        rows = self._order[np.repeat(lo - np.cumsum(count) + count, count) + np.arange(count.sum())]
        dist = np.linalg.norm(self._centre_M3[rows] - centre_3, axis=1)
        best = np.lexsort((dist, seg))  # by point, nearest first
        first = best[np.r_[0, np.flatnonzero(np.diff(seg[best])) + 1]]
        out[seg[first]] = rows[first]
        return out

    def align(self, gray_HW: np.ndarray, camera: pycolmap.Camera, pose: Pose, uv_N2: np.ndarray, xyz_N3: np.ndarray,
              point_ids_N: np.ndarray) -> np.ndarray:
        """The query's match positions aligned to their points' nearest observations (the others as they were)."""
        out = np.array(uv_N2, np.float64, copy=True)
        if not self.usable or not len(out):
            return out
        ref = self.nearest(np.asarray(point_ids_N), pose.center)
        k = np.flatnonzero(ref >= 0)
        patches, _, valid = warp_patches(self.train, self.image_ids_M[ref[k]], self.uv_M2[ref[k]], xyz_N3[k], camera,
                                         pose, self.conf.half)
        out[k], _ = align(gray_HW, out[k], patches, valid, self.conf)
        return out
