"""PnP-RANSAC on 2D-3D correspondences: PoseLib (the default), OpenCV (the paper's) or pycolmap, distortion included.

All backends take pixel coordinates in the COLMAP convention and a ``pycolmap.Camera``; the pose is world-to-camera.
A failure is a result with a reason, never an exception; a pose is ``ok`` only with at least ``MIN_POINTS`` inliers
under the pose returned (after refinement).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
import poselib
import pycolmap

from pixviz.core.strategies import CELL_PX, KEYPOINT_PX
from pixviz.data.geometry import Pose, calibration_matrix, opencv_dist_coeffs

Backend = Literal["opencv", "pycolmap", "poselib"]
BACKENDS: tuple[str, ...] = ("opencv", "pycolmap", "poselib")
MIN_POINTS = 4
OWN_THRESHOLD = f"0: the strategy's own ({KEYPOINT_PX:g} for matched keypoints, {CELL_PX:g} for network cells)"


@dataclass(frozen=True)
class PnPConfig:
    """PnP-RANSAC settings (the paper's ablation uses 100 iterations and 3 px, OpenCV).

    PoseLib's LO-RANSAC with its robust refinement is the default: more accurate than OpenCV's RANSAC + LM on every
    strategy measured, and 10x faster on a selection's few hundred cells (docs/results.md, "PnP backend and
    threshold"). ``reproj_threshold`` 0 is the strategy's own (:attr:`pixviz.core.strategies.StrategyInfo.ransac_px`),
    which :func:`pixviz.core.strategies.pnp_for` fills in before :func:`solve`.
    """

    backend: Backend = field(default="poselib", metadata={"flag": "pnp"})
    reproj_threshold: float = field(default=0.0, metadata={"help": f"RANSAC inlier threshold, pixels; {OWN_THRESHOLD}"})
    iterations: int = 1000
    confidence: float = 0.9999
    refine: bool = True
    seed: int = 0


def pnp_problem(conf: PnPConfig) -> str | None:
    """Why ``conf`` cannot run, or None."""
    if conf.backend not in BACKENDS:
        return f"unknown PnP backend {conf.backend!r}"
    if not (np.isfinite(conf.reproj_threshold) and conf.reproj_threshold >= 0):
        return f"reprojection threshold {conf.reproj_threshold} must be >= 0 (0: the strategy's own)"
    if conf.iterations < 1:
        return f"RANSAC iterations {conf.iterations} < 1"
    if not (np.isfinite(conf.confidence) and 0 < conf.confidence < 1):
        return f"RANSAC confidence {conf.confidence} must lie in (0, 1)"
    return None


@dataclass
class PnPResult:
    pose: Pose | None
    inlier_mask: np.ndarray
    status: str
    ms: float

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def n_inliers(self) -> int:
        return int(self.inlier_mask.sum())


def _degenerate(uv_N2: np.ndarray, xyz_N3: np.ndarray) -> str | None:
    """A reason when the correspondences cannot determine a pose (all 3D points on a line or identical)."""
    for pts, what in ((xyz_N3, "3D points"), (uv_N2, "keypoints")):
        centred = pts - pts.mean(0)
        sv = np.linalg.svd(centred, compute_uv=False)
        if sv[0] < 1e-9:
            return f"degenerate {what} (all identical)"
        if len(sv) > 1 and sv[1] < 1e-6 * sv[0]:
            return f"degenerate {what} (collinear)"
    return None


def _opencv(uv, xyz, camera, conf):
    K, dist = calibration_matrix(camera), opencv_dist_coeffs(camera)
    cv2.setRNGSeed(conf.seed)
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        xyz, uv, K, dist, iterationsCount=conf.iterations, reprojectionError=conf.reproj_threshold,
        confidence=conf.confidence, flags=cv2.SOLVEPNP_P3P)
    if not ok or inliers is None or len(inliers) < MIN_POINTS:
        return None, None
    idx = inliers.ravel()
    if conf.refine:
        rvec, tvec = cv2.solvePnPRefineLM(xyz[idx], uv[idx], K, dist, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    pose = Pose(R, tvec.ravel())
    # Inliers of the refined pose, with the same threshold.
    proj, _ = cv2.projectPoints(xyz, rvec, tvec, K, dist)
    depth = pose.transform(xyz)[:, 2]
    mask = (np.linalg.norm(proj.reshape(-1, 2) - uv, axis=1) <= conf.reproj_threshold) & (depth > 0)
    return pose, mask


def _pycolmap(uv, xyz, camera, conf):
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = conf.reproj_threshold
    est.ransac.max_num_trials = conf.iterations
    est.ransac.min_num_trials = min(100, conf.iterations)
    est.ransac.confidence = conf.confidence
    est.ransac.random_seed = conf.seed
    ref = pycolmap.AbsolutePoseRefinementOptions()
    if not conf.refine:
        ref.max_num_iterations = 0
    out = pycolmap.estimate_and_refine_absolute_pose(uv, xyz, camera, est, ref)
    if out is None:
        return None, None
    return Pose.from_rigid3d(out["cam_from_world"]), np.asarray(out["inlier_mask"], bool)


def _poselib(uv, xyz, camera, conf):
    cam = {"model": camera.model.name, "width": camera.width, "height": camera.height,
           "params": list(np.asarray(camera.params))}
    ransac = {"max_reproj_error": conf.reproj_threshold, "max_iterations": conf.iterations,
              "min_iterations": min(50, conf.iterations), "success_prob": conf.confidence, "seed": conf.seed}
    bundle = {} if conf.refine else {"max_iterations": 0}
    pose, info = poselib.estimate_absolute_pose(uv, xyz, cam, ransac, bundle)
    mask = np.asarray(info.get("inliers", []), bool)
    if mask.sum() < MIN_POINTS:
        return None, None
    return Pose(pose.R, pose.t), mask


_SOLVERS = {"opencv": _opencv, "pycolmap": _pycolmap, "poselib": _poselib}


def solve(uv_N2: np.ndarray, xyz_N3: np.ndarray, camera: pycolmap.Camera, conf: PnPConfig) -> PnPResult:
    """Estimate the world-to-camera pose from 2D-3D correspondences."""
    t0 = time.perf_counter()
    uv = np.ascontiguousarray(uv_N2, dtype=np.float64).reshape(-1, 2)
    xyz = np.ascontiguousarray(xyz_N3, dtype=np.float64).reshape(-1, 3)
    n = len(uv)

    def fail(reason: str) -> PnPResult:
        return PnPResult(None, np.zeros(n, bool), f"failed: {reason}", (time.perf_counter() - t0) * 1e3)

    if n != len(xyz):
        raise ValueError("uv and xyz differ in length")
    if not conf.reproj_threshold > 0:
        raise ValueError("a threshold of 0 is the strategy's own: fill it in with pixviz.core.strategies.pnp_for")
    if not (np.isfinite(uv).all() and np.isfinite(xyz).all()):
        return fail("non-finite output")
    if n < MIN_POINTS:
        return fail("too few keypoints")
    reason = _degenerate(uv, xyz)
    if reason:
        return fail(reason)
    try:
        pose, mask = _SOLVERS[conf.backend](uv, xyz, camera, conf)
    except cv2.error as e:
        return fail(f"RANSAC error ({str(e).strip().splitlines()[-1][:80]})")
    if pose is None or not pose.is_finite():
        return fail("RANSAC found no pose")
    if int(mask.sum()) < MIN_POINTS:
        # The pose returned must keep MIN_POINTS inliers, whichever backend: pycolmap returns its P3P sample's 3
        # points on pure noise, and OpenCV's inliers are recounted after its LM refinement, which can lose all.
        return fail("too few inliers")
    return PnPResult(pose, mask, "ok", (time.perf_counter() - t0) * 1e3)
