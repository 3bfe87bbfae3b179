"""PnP-RANSAC backends on the real 2D-3D correspondences of bundler_kermit, with 30% outliers added."""

import numpy as np
import pytest

from pixviz.core.pnp import BACKENDS, PnPConfig, solve
from pixviz.data.geometry import pose_error, project

from .bundler import read_bundle
from .helpers import KERMIT


@pytest.fixture(scope="module")
def views():
    return read_bundle(KERMIT / "bundle.out")


def test_bundler_convention_reprojects(views):
    # The reader's camera convention is right: Bundler's own observations reproject to well under a pixel.
    errs = np.concatenate([np.linalg.norm(project(v.camera, v.pose, v.xyz_N3)[0] - v.uv_N2, axis=1)
                           for v in views.values()])
    assert len(views) == 9 and np.median(errs) < 0.5


def with_outliers(view, share, rng):
    n = len(view.uv_N2)
    n_out = int(round(share * n / (1 - share)))
    lo, hi = view.xyz_N3.min(0), view.xyz_N3.max(0)
    uv = np.concatenate([view.uv_N2, rng.uniform([0, 0], [640, 480], (n_out, 2))])
    xyz = np.concatenate([view.xyz_N3, rng.uniform(lo, hi, (n_out, 3))])
    perm = rng.permutation(len(uv))
    is_inlier = np.r_[np.ones(n, bool), np.zeros(n_out, bool)][perm]
    return uv[perm], xyz[perm], is_inlier


@pytest.mark.parametrize("backend", BACKENDS)
def test_pnp_recovers_bundler_pose_with_30pct_outliers(views, backend):
    rng = np.random.default_rng(0)
    extent = np.linalg.norm(np.ptp(np.concatenate([v.xyz_N3 for v in views.values()]), axis=0))
    for i, view in views.items():
        if len(view.uv_N2) < 60:
            continue
        uv, xyz, is_inlier = with_outliers(view, 0.3, rng)
        res = solve(uv, xyz, view.camera, PnPConfig(backend=backend, reproj_threshold=4.0))
        assert res.ok, (i, res.status)
        t_err, r_err = pose_error(res.pose, view.pose)
        assert r_err < 0.5 and t_err < 0.01 * extent, (i, t_err, r_err)
        # inlier mask finds the true inliers and rejects the outliers
        assert (res.inlier_mask & is_inlier).sum() > 0.9 * is_inlier.sum()
        assert (res.inlier_mask & ~is_inlier).sum() < 0.05 * (~is_inlier).sum() + 2


@pytest.mark.parametrize("backend", BACKENDS)
def test_pnp_failures_are_results(views, backend):
    view = next(iter(views.values()))
    conf = PnPConfig(backend=backend, reproj_threshold=4.0)
    assert solve(view.uv_N2[:3], view.xyz_N3[:3], view.camera, conf).status == "failed: too few keypoints"
    bad = view.xyz_N3.copy()
    bad[0, 0] = np.nan
    assert solve(view.uv_N2, bad, view.camera, conf).status == "failed: non-finite output"
    same = np.repeat(view.xyz_N3[:1], 10, axis=0)
    assert "degenerate 3D points (all identical)" in solve(view.uv_N2[:10], same, view.camera, conf).status
    line = view.xyz_N3[0] + np.outer(np.arange(10), [1.0, 2.0, 3.0])
    assert "collinear" in solve(view.uv_N2[:10], line, view.camera, conf).status
    # Every correspondence an outlier (12 random ones, 1 px): a minimal sample's pose explains its own 3 points
    # and, by chance, nothing more (measured over 30 seeds: never a 4th), so every backend must fail. pycolmap
    # returned its 3 sample points as an `ok` pose before pnp.solve required MIN_POINTS inliers.
    for seed in range(5):
        rng = np.random.default_rng(seed)
        uv = rng.uniform([0, 0], [640, 480], (12, 2))
        xyz = rng.uniform(-1, 1, (12, 3)) + [0, 0, 5]
        res = solve(uv, xyz, view.camera, PnPConfig(backend=backend, reproj_threshold=1.0, iterations=200))
        assert res.status in ("failed: RANSAC found no pose", "failed: too few inliers"), (seed, res.status)
        assert res.pose is None and res.n_inliers == 0


def test_pnp_pose_without_min_points_inliers_is_a_failure(views, monkeypatch):
    """Whatever a backend returns, `ok` needs MIN_POINTS inliers under the returned pose (OpenCV recounts them after
    its LM refinement, which can leave fewer than RANSAC found: an `ok` with 0 inliers and a pose 33 m off on the
    default scene before the rule)."""
    from pixviz.core import pnp
    from pixviz.data.geometry import Pose

    view = next(iter(views.values()))
    for kept in (0, pnp.MIN_POINTS - 1, pnp.MIN_POINTS):
        def backend(uv, xyz, camera, conf, kept=kept):
            return Pose.identity(), np.arange(len(uv)) < kept

        monkeypatch.setitem(pnp._SOLVERS, "opencv", backend)
        res = solve(view.uv_N2, view.xyz_N3, view.camera, PnPConfig(backend="opencv", reproj_threshold=4.0))
        assert res.status == ("ok" if kept >= pnp.MIN_POINTS else "failed: too few inliers"), kept
        assert res.n_inliers == (kept if res.ok else 0)
