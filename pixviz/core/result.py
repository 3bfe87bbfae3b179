"""A query's result: what it is (:class:`QueryResult`, its JSON row), how one is made from 2D-3D correspondences
(:func:`solved_result`, the one builder for every strategy), and why it went as it did (:func:`diagnose`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pycolmap

from pixviz.core import strategies
from pixviz.core.pnp import PnPConfig, solve
from pixviz.core.selection import SelectConfig
from pixviz.data.geometry import Pose, pose_error, unproject

# The results.jsonl field holding the matched strategies' counts (features, keypoints, kept, with candidates,
# matches, radius): named after the strategy, as it always was.
GUIDED_COUNTS = strategies.GUIDED
# The network strategies' cell alignment (pixviz.core.cell_align): the first pose's inliers, how many of them the
# train views placed, and whether the final pose rests on them.
CELL_ALIGN = "cell_align"
# The matched strategies' own stages in ``QueryResult.timings``, in order (their sum is ``select``): SIFT's extraction;
# XFeat's own forward and its keypoints; the heatmap filter, the candidates, the matching; XFeat's matches aligned.
MATCHING_STAGES = ("extract", "xfeat", "keypoints", "filter", "candidates", "match", "align")

# Classes the paper expects PixSelect to avoid.
UNRELIABLE_CLASSES = ("sky", "tree", "person", "car")
DARK_LEVEL = 30  # max(R, G, B) below this counts as background (templeRing's black)


@dataclass
class QueryGT:
    """What is known of a query beyond its image: GT pose, and for synthetic scenes depth and classes."""

    pose: Pose | None = None
    depth_HW: np.ndarray | None = None
    semantics_HW: np.ndarray | None = None
    class_names: dict[int, str] = field(default_factory=dict)
    rgb_HW3: np.ndarray | None = None


@dataclass
class QueryResult:
    name: str
    status: str
    pose: Pose | None
    gt_pose: Pose | None
    t_err: float
    r_err_deg: float
    cells_N: np.ndarray
    uv_N2: np.ndarray
    xyz_N3: np.ndarray
    scores_N: np.ndarray
    inlier_mask_N: np.ndarray
    timings: dict[str, float]
    select: SelectConfig
    pnp: PnPConfig
    diagnostics: dict[str, Any] = field(default_factory=dict)
    # guided: every SIFT keypoint of the query (``uv_F2``) and which the heatmap kept (``kept_F``), for the viewer
    # (not written to results.jsonl; the counts are in ``diagnostics[GUIDED_COUNTS]``).
    features: dict[str, np.ndarray] | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def n_keypoints(self) -> int:
        return len(self.cells_N)

    @property
    def n_inliers(self) -> int:
        return int(self.inlier_mask_N.sum())

    @property
    def inlier_ratio(self) -> float:
        return self.n_inliers / self.n_keypoints if self.n_keypoints else 0.0

    def to_json(self) -> dict[str, Any]:
        def pose_json(p: Pose | None):
            return None if p is None else {"qvec": p.qvec.tolist(), "tvec": p.t.tolist()}

        def num(x: float):
            return None if not np.isfinite(x) else float(x)

        return {
            "name": self.name,
            "status": self.status,
            "pose": pose_json(self.pose),
            "gt_pose": pose_json(self.gt_pose),
            "t_err": num(self.t_err),
            "r_err_deg": num(self.r_err_deg),
            "n_keypoints": self.n_keypoints,
            "n_inliers": self.n_inliers,
            "inlier_ratio": self.inlier_ratio,
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
            "select": dataclasses.asdict(self.select),
            "pnp": dataclasses.asdict(self.pnp),
            **self.diagnostics,
        }


def _pixel_index(uv_N2: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    # COLMAP convention: pixel (row i, col j) covers [j, j+1) x [i, i+1).
    cols = np.clip(np.floor(uv_N2[:, 0]).astype(int), 0, w - 1)
    rows = np.clip(np.floor(uv_N2[:, 1]).astype(int), 0, h - 1)
    return rows, cols


def diagnose(uv_N2: np.ndarray, xyz_N3: np.ndarray, inliers_N: np.ndarray, camera: pycolmap.Camera,
             gt: QueryGT) -> dict[str, Any]:
    """Why a query went as it did: 3D error of the keypoints against GT depth, share of keypoints per class."""
    out: dict[str, Any] = {}
    if not len(uv_N2):
        return out
    if gt.depth_HW is not None and gt.pose is not None:
        h, w = gt.depth_HW.shape
        rows, cols = _pixel_index(uv_N2, h, w)
        d = gt.depth_HW[rows, cols].astype(np.float64)
        valid = np.isfinite(d) & (d > 0)
        err = np.full(len(uv_N2), np.nan)
        if valid.any():
            gt_xyz = unproject(camera, gt.pose, uv_N2[valid], d[valid])
            err[valid] = np.linalg.norm(gt_xyz - xyz_N3[valid], axis=1)
            out["median_3d_err"] = float(np.median(err[valid]))
            if inliers_N.any() and valid[inliers_N].any():
                out["median_3d_err_inliers"] = float(np.nanmedian(err[inliers_N]))
        out["share_no_depth"] = float(1 - valid.mean())
    if gt.semantics_HW is not None and gt.class_names:
        h, w = gt.semantics_HW.shape
        rows, cols = _pixel_index(uv_N2, h, w)
        labels = gt.semantics_HW[rows, cols]
        image_labels = gt.semantics_HW.ravel()
        out["class_share"] = {n: float((labels == c).mean()) for c, n in gt.class_names.items()}
        out["class_share_image"] = {n: float((image_labels == c).mean()) for c, n in gt.class_names.items()}
        bad = [c for c, n in gt.class_names.items() if n in UNRELIABLE_CLASSES]
        out["share_unreliable"] = float(np.isin(labels, bad).mean())
        out["share_unreliable_image"] = float(np.isin(image_labels, bad).mean())
    if gt.rgb_HW3 is not None:
        h, w = gt.rgb_HW3.shape[:2]
        rows, cols = _pixel_index(uv_N2, h, w)
        rgb = gt.rgb_HW3
        # the channels' maximum pairwise: numpy's reduction over a last axis of 3 is many times slower
        dark = np.maximum(np.maximum(rgb[..., 0], rgb[..., 1]), rgb[..., 2]) < DARK_LEVEL
        out["share_dark"] = float(dark[rows, cols].mean())
        out["share_dark_image"] = float(dark.mean())
    return out


def failed_result(name: str, sel: SelectConfig, pnp: PnPConfig, reason: str, *,
                  gt_pose: Pose | None = None) -> QueryResult:
    """A result with no keypoints and no pose that carries ``reason`` (``status == "failed: REASON"``)."""
    pnp = strategies.pnp_for(sel.strategy, pnp)
    empty = np.zeros(0)
    return QueryResult(name, f"failed: {reason}", None, gt_pose, float("inf"), float("inf"), empty.astype(int),
                       np.zeros((0, 2)), np.zeros((0, 3)), empty, empty.astype(bool),
                       {"network": 0.0, "select": 0.0, "pnp": 0.0, "total": 0.0}, sel, pnp)


def solved_result(name: str, sel: SelectConfig, pnp: PnPConfig, *, camera: pycolmap.Camera, gt: QueryGT,
                  cells_N: np.ndarray, uv_N2: np.ndarray, xyz_N3: np.ndarray, scores_N: np.ndarray,
                  timings: dict[str, float], failure: str | None = None,
                  use_N: np.ndarray | None = None) -> QueryResult:
    """PnP on the correspondences (unless ``failure`` says why not), the errors against ``gt`` and the diagnosis.

    ``timings`` holds ``network`` and ``select`` (and any stage in between); ``pnp`` and ``total`` are added. The
    result holds the PnP settings used (a threshold of 0 filled in: :func:`pixviz.core.strategies.pnp_for`).
    ``use_N``: PnP on these rows only (the others outliers; all rows are the result's).
    """
    pnp = strategies.pnp_for(sel.strategy, pnp)
    if failure is None:
        use = np.ones(len(uv_N2), bool) if use_N is None else np.asarray(use_N, bool)
        r = solve(uv_N2[use], xyz_N3[use], camera, pnp)
        mask = np.zeros(len(uv_N2), bool)
        mask[use] = r.inlier_mask
        status, pose, t_pnp = r.status, r.pose, r.ms
    else:
        status, pose, mask, t_pnp = f"failed: {failure}", None, np.zeros(len(uv_N2), bool), 0.0
    t_err, r_err = (pose_error(pose, gt.pose) if pose is not None and gt.pose is not None
                    else (float("inf"), float("inf")) if gt.pose is not None else (float("nan"), float("nan")))
    return QueryResult(
        name=name, status=status, pose=pose, gt_pose=gt.pose, t_err=t_err, r_err_deg=r_err,
        cells_N=np.asarray(cells_N, dtype=np.int64), uv_N2=uv_N2, xyz_N3=xyz_N3, scores_N=scores_N,
        inlier_mask_N=mask, timings={**timings, "pnp": t_pnp, "total": timings["network"] + timings["select"] + t_pnp},
        select=sel, pnp=pnp, diagnostics=diagnose(uv_N2, xyz_N3, mask, camera, gt),
    )
