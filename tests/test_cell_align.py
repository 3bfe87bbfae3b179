"""The cells found in the train views (pixviz.core.cell_align): the textured plane of test_patch_align, seen by a
query and posed train views, and the oracle wall scene through the localizer."""

from __future__ import annotations

import numpy as np
import pytest

from pixviz.core import cell_align
from pixviz.core.pnp import PnPConfig
from pixviz.core.result import CELL_ALIGN
from pixviz.core.selection import SelectConfig
from pixviz.core.strategies import label
from pixviz.data.geometry import project, triangulate_dlt

from .test_patch_align import CAMERA, Views, look, render

QUERY = look((0.3, -0.2, 4.0))
TRAIN = {1: look((-1.2, 0.4, 3.6), roll_deg=10.0), 2: look((1.8, 0.3, 3.4), roll_deg=-15.0),
         3: look((0.0, 2.5, 3.0))}
X_TRUE = np.array([[x, y, 0.0] for x in np.linspace(-0.5, 0.5, 6) for y in np.linspace(-0.5, 0.5, 6)])


@pytest.fixture(scope="module")
def plane():
    """The query's grey levels, the train views (as TrainImages gives them), the cells' pixels in the query and
    their predicted points: the true ones moved across the query's rays by 0.1 (about 4.5 px) and along them by 0.1."""
    train = Views({i: (p, render(p)) for i, p in TRAIN.items()})
    uv, _ = project(CAMERA, QUERY, X_TRUE)
    rng = np.random.default_rng(0)
    ray = X_TRUE - QUERY.center
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    side = rng.normal(size=X_TRUE.shape)
    side -= (side * ray).sum(1, keepdims=True) * ray
    predicted = X_TRUE + 0.1 * side / np.linalg.norm(side, axis=1, keepdims=True) + 0.1 * ray
    return render(QUERY), train, uv, predicted


def test_cells_moved_across_their_rays_are_placed_back_by_the_train_views(plane):
    gray, train, uv, predicted = plane
    xyz, ok = cell_align.align_cells(train, gray, CAMERA, QUERY, uv, predicted)
    before = np.linalg.norm(predicted - X_TRUE, axis=1)
    after = np.linalg.norm(xyz - X_TRUE, axis=1)
    assert ok.mean() > 0.9
    assert np.median(before) == pytest.approx(0.1 * np.sqrt(2))
    assert np.median(after[ok]) < 0.01  # triangulated from two views: the depth is theirs too
    assert np.array_equal(xyz[~ok], predicted[~ok])


def test_a_cell_seen_in_one_view_goes_onto_its_ray_at_the_predicted_depth(plane):
    gray, _train, uv, predicted = plane
    one = Views({2: (TRAIN[2], render(TRAIN[2]))})
    xyz, ok = cell_align.align_cells(one, gray, CAMERA, QUERY, uv, predicted)
    assert ok.mean() > 0.9
    seen, depth = project(CAMERA, TRAIN[2], xyz[ok])
    true_uv, _ = project(CAMERA, TRAIN[2], X_TRUE[ok])
    assert np.median(np.linalg.norm(seen - true_uv, axis=1)) < 0.2
    assert np.allclose(depth, TRAIN[2].transform(predicted[ok])[:, 2])


def test_a_flat_query_aligns_nothing(plane):
    gray, train, uv, predicted = plane
    xyz, ok = cell_align.align_cells(train, np.full_like(gray, 90.0), CAMERA, QUERY, uv, predicted)
    assert not ok.any() and np.array_equal(xyz, predicted)


def test_the_nearest_views_are_by_centre_and_viewing_direction():
    train = Views({i: (p, None) for i, p in TRAIN.items()})
    assert cell_align.nearest_views(train, QUERY, 2) == [1, 2]
    assert cell_align.nearest_views(train, TRAIN[3], 1) == [3]


def test_dlt_triangulates_exactly_and_puts_points_at_infinity_to_nan():
    poses = [look((0.0, 0.0, 4.0)), look((2.0, 1.0, 3.0)), look((-1.0, 2.0, 3.0))]
    P_K34 = np.array([np.hstack([p.R, p.t[:, None]]) for p in poses])
    ray_NK2 = np.stack([CAMERA.cam_from_img(project(CAMERA, p, X_TRUE)[0]) for p in poses], 1)
    for k in (2, 3):
        X = triangulate_dlt(np.repeat(P_K34[None, :k], len(X_TRUE), 0), ray_NK2[:, :k])
        assert np.abs(X - X_TRUE).max() < 1e-9
    shifted = P_K34[0].copy()
    shifted[:, 3] += (1.0, 0.0, 0.0)  # the same rotation a unit aside: the same image point on parallel rays
    parallel = np.repeat(np.stack([P_K34[0], shifted])[None], 2, 0)
    assert np.isnan(triangulate_dlt(parallel, np.full((2, 2, 2), 0.1))).all()


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    from pixviz.viewer.oracle import make_wall_scene

    return make_wall_scene(tmp_path_factory.mktemp("wall"))


def test_the_localizer_aligns_the_cells_and_keeps_the_first_pose_where_alignment_cannot_be_trusted(wall):
    from pixviz.viewer.oracle import OracleLocalizer

    loc = OracleLocalizer(wall, noise=0.1)  # about 4 px of scatter at the wall's depth
    easy, hard = wall.test_names[:-1], wall.test_names[-1]  # the last query: 85% outliers, a random heatmap
    plain = [loc.localize(n, SelectConfig(cell_align=False), PnPConfig()) for n in easy]
    aligned = [loc.localize(n, SelectConfig(cell_align_passes=2), PnPConfig()) for n in easy]
    assert all(CELL_ALIGN not in r.diagnostics for r in plain)
    assert all(r.diagnostics[CELL_ALIGN]["used"] and "align" in r.timings for r in aligned)
    assert all(r.diagnostics[CELL_ALIGN]["passes"] == 2 for r in aligned)
    assert all(r.timings["total"] == pytest.approx(r.timings["network"] + r.timings["select"] + r.timings["pnp"])
               for r in aligned)
    assert all(r.pnp.reproj_threshold == 4.0 for r in aligned)  # the keypoints' threshold: sub-pixel points
    assert np.median([r.t_err for r in aligned]) < 0.5 * np.median([r.t_err for r in plain])
    # the hard query: too few of its first inliers align, and it keeps its first pose
    first = loc.localize(hard, SelectConfig(cell_align=False), PnPConfig())
    kept = loc.localize(hard, SelectConfig(), PnPConfig())
    assert not kept.diagnostics[CELL_ALIGN]["used"] and kept.diagnostics[CELL_ALIGN]["aligned"] < 12
    assert kept.t_err == first.t_err and 0 < kept.timings["align"] < kept.timings["select"]  # its time paid
    assert kept.timings["total"] == pytest.approx(kept.timings["network"] + kept.timings["select"] + kept.timings["pnp"])
    assert label(SelectConfig(cell_align=False)).startswith("pixselect unaligned ")
    assert label(SelectConfig()).startswith("pixselect T=")


def test_aligned_points_that_agree_on_a_pose_the_networks_coordinates_refute_are_not_used(wall, monkeypatch):
    """Cells aligned consistently wrong (here: every point moved a unit sideways) give PnP a pose that fits them all;
    it explains few of the network's coordinates, so the first pose stands."""
    from pixviz.core import localizer
    from pixviz.viewer.oracle import OracleLocalizer

    loc = OracleLocalizer(wall, noise=0.01)
    name = wall.test_names[0]
    first = loc.localize(name, SelectConfig(cell_align=False), PnPConfig())
    monkeypatch.setattr(localizer, "align_cells",
                        lambda _t, _g, _c, _p, _uv, xyz: (xyz + (1.0, 0.0, 0.0), np.ones(len(xyz), bool)))
    r = loc.localize(name, SelectConfig(), PnPConfig())
    assert r.diagnostics[CELL_ALIGN] == {"first_inliers": first.n_inliers, "aligned": first.n_inliers, "used": False,
                                         "passes": 0}
    assert r.t_err == first.t_err < 0.1
