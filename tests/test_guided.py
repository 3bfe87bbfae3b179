"""The ``guided`` strategy: candidate search, the heatmap filter, the coordinate prior, and a real query."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pixviz.core.guided import (
    AUTO_FACTOR,
    PRIOR_IMAGES,
    CandidateIndex,
    cell_of,
    heat_at,
    heat_mask,
    keep_reliable,
    match_guided,
    mean_descriptors,
    prior_errors,
)
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig
from pixviz.core.prediction import Prediction
from pixviz.core.selection import SelectConfig
from pixviz.core.sift import SiftMap, SiftMatcher
from pixviz.data.scene import load_scene

from .helpers import depth_oracle


def _map(xyz_P3: np.ndarray, desc_PD: np.ndarray, obs_per_point: int = 2, seed: int = 0) -> SiftMap:
    """Each point observed ``obs_per_point`` times, with its descriptor plus a little noise."""
    rng = np.random.default_rng(seed)
    ids = np.repeat(np.arange(1, len(xyz_P3) + 1), obs_per_point)
    desc = np.repeat(desc_PD, obs_per_point, axis=0) + rng.normal(0, 1.0, (len(ids), desc_PD.shape[1]))
    return SiftMap(desc.astype(np.float32), ids, np.repeat(xyz_P3, obs_per_point, axis=0))


def test_candidates_are_the_points_within_the_radius_and_none_far_away():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-10, 10, (500, 3))
    index = CandidateIndex(_map(xyz, rng.uniform(0, 100, (500, 128)), obs_per_point=3))
    queries = np.array([[0.0, 0.0, 0.0], [5.0, -5.0, 2.0], [100.0, 100.0, 100.0]])
    for q, found in zip(queries, index.candidates(queries, 2.5)):
        want = np.flatnonzero(np.linalg.norm(index.xyz_P3 - q, axis=1) <= 2.5)
        assert sorted(found) == sorted(want)
    assert index.candidates(queries[2:], 2.5) == [[]]  # nothing near: no candidate, no match
    assert index.candidates(np.zeros((0, 3)), 2.5) == []
    n_N, rows = index.candidate_pairs(queries, 2.5)  # flattened, from the trees' pairs: the same points
    assert n_N.tolist() == [len(c) for c in index.candidates(queries, 2.5)] and n_N[-1] == 0
    assert sorted(rows[:n_N[0]]) == sorted(index.candidates(queries[:1], 2.5)[0])
    assert [a.shape for a in index.candidate_pairs(np.zeros((0, 3)), 2.5)] == [(0,), (0,)]
    rows, owner = index.observations([4, 7])
    assert len(rows) == 6 and list(np.bincount(owner)) == [3, 3]
    assert np.allclose(index.map.xyz_M3[rows[owner == 0]], index.xyz_P3[4])


def _match_one_by_one(kept, cands, desc_FD, index, ratio):
    """The ratio test among candidate points, written plainly: what the vectorized matcher must give."""
    q, obs, score = [], [], []
    for f, points in zip(kept, cands):
        if not points:
            continue
        rows, owner = index.observations(points)
        dist = np.linalg.norm(index.map.descriptors_MD[rows] - desc_FD[f], axis=1)
        per_point = np.full(len(points), np.inf)
        np.minimum.at(per_point, owner, dist)
        order = np.argsort(per_point, kind="stable")
        best, second = per_point[order[0]], per_point[order[1]] if len(points) > 1 else np.inf
        if best < ratio * second:
            q.append(f)
            obs.append(int(rows[owner == order[0]][np.argmin(dist[owner == order[0]])]))
            score.append(1 - best / second if np.isfinite(second) else 1.0)
    return np.array(q), np.array(obs), np.array(score)


def test_the_vectorized_ratio_test_equals_the_plain_one():
    from pixviz.core.guided import _match_candidates

    rng = np.random.default_rng(0)
    n_points = 400
    xyz = rng.uniform(-5, 5, (n_points, 3))
    sift_map = _map(xyz, rng.uniform(0, 100, (n_points, 128)), obs_per_point=3)
    sift_map.descriptors_MD += rng.normal(0, 20, sift_map.descriptors_MD.shape).astype(np.float32)
    index = CandidateIndex(sift_map)
    desc = (sift_map.descriptors_MD[rng.integers(0, len(sift_map.point_ids_M), 300)]
            + rng.normal(0, 15, (300, 128))).astype(np.float32)
    kept = np.arange(300)
    cands = index.candidates(rng.uniform(-5, 5, (300, 3)), 1.5)
    assert sum(not c for c in cands) > 0 and sum(len(c) == 1 for c in cands) > 0  # empty and lone candidates too
    want = _match_one_by_one(kept, cands, desc, index, 0.9)
    got = _match_candidates(kept, cands, desc, index, 0.9, chunk=37)  # chunk boundaries inside the keypoints
    assert len(want[0]) > 10
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and np.allclose(got[2], want[2])


def test_the_pairs_matching_of_one_descriptor_per_point_equals_the_plain_ratio_test(monkeypatch):
    """One descriptor per point (the default, ``mean``): every (keypoint, candidate) pair's distance at once gives
    the plain ratio test's matches, in chunks of pairs as in one piece, whatever order the map's points come in."""
    import pixviz.core.guided as guided_module

    rng = np.random.default_rng(4)
    n_points = 400
    xyz = rng.uniform(-5, 5, (n_points, 3))
    shuffled = _map(xyz, rng.uniform(0, 100, (n_points, 128)), obs_per_point=1)
    order = rng.permutation(n_points)  # point ids out of order: a point's row is not its rank
    shuffled = SiftMap(shuffled.descriptors_MD[order], shuffled.point_ids_M[order], shuffled.xyz_M3[order])
    for index in (CandidateIndex(shuffled), CandidateIndex(_map(xyz, rng.uniform(0, 100, (n_points, 128))), "mean")):
        assert index.single_descriptor
        source = rng.integers(0, n_points, 300)
        kept = np.arange(0, 600, 2)  # feature indices, not positions
        desc_FD = np.zeros((600, 128), np.float32)
        desc_FD[kept] = index.map.descriptors_MD[index.point_rows[source]] + rng.normal(0, 25, (300, 128))
        queries = index.xyz_P3[source] + rng.normal(0, 0.4, (300, 3))
        queries[-10:] = 50.0  # nothing near
        cands = index.candidates(queries, 1.5)
        assert sum(len(c) == 1 for c in cands) > 5 and sum(len(c) > 3 for c in cands) > 50
        n_K, points = index.candidate_pairs(queries, 1.5)
        assert n_K.tolist() == [len(c) for c in cands]
        assert np.array_equal(np.concatenate([np.sort(points[a - n:a]) for n, a in zip(n_K, np.cumsum(n_K))]),
                              np.concatenate([np.sort(c) for c in cands]))
        want = _match_one_by_one(kept, cands, desc_FD, index, 0.8)
        got = guided_module._match_pairs(kept, n_K, points, desc_FD, index, 0.8)
        assert len(want[0]) > 50 and set(want[0]).isdisjoint(kept[-10:])
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and np.allclose(got[2], want[2])
        monkeypatch.setattr(guided_module, "PAIR_CHUNK", 7)  # chunk boundaries inside a keypoint's candidates
        small = guided_module._match_pairs(kept, n_K, points, desc_FD, index, 0.8)
        monkeypatch.undo()
        assert all(np.array_equal(a, b) for a, b in zip(small, got))


def test_the_k_nearest_candidates_match_as_the_plain_ratio_test_on_them():
    """``guided_candidates`` k: each keypoint's candidates are its k points nearest the predicted coordinate within
    the radius; the fixed-size matcher gives what the plain ratio test gives on exactly those."""
    from pixviz.core.guided import _match_nearest

    rng = np.random.default_rng(2)
    n_points = 400
    xyz = rng.uniform(-5, 5, (n_points, 3))
    sift_map = _map(xyz, rng.uniform(0, 100, (n_points, 128)), obs_per_point=3)
    index = CandidateIndex(sift_map, "mean")
    source = rng.integers(0, n_points, 300)  # each keypoint sees a point, predicted 0.3 m off on each axis
    desc = (index.map.descriptors_MD[source] + rng.normal(0, 25, (300, 128))).astype(np.float32)
    kept = np.arange(0, 600, 2)  # feature indices, not positions
    desc_FD = np.zeros((600, 128), np.float32)
    desc_FD[kept] = desc
    queries = xyz[source] + rng.normal(0, 0.3, (300, 3))
    queries[-10:] = 50.0  # the last 10 far from every point
    for k in (1, 2, 8):
        nn, valid = index.nearest(queries, 1.5, k)
        dist = np.linalg.norm(queries[:, None] - index.xyz_P3[None], axis=2)
        cands = [[int(p) for p in np.argsort(row)[:k] if row[p] <= 1.5] for row in dist]  # by hand
        assert [sorted(c) for c in cands] == [sorted(r[v].tolist()) for r, v in zip(nn, valid)]
        assert not valid[-10:].any() and valid[:, 0].sum() > 200
        want = _match_one_by_one(kept, cands, desc_FD, index, 0.8)
        got = _match_nearest(kept, nn, valid, desc_FD, index, 0.8)
        assert len(want[0]) > 20 and set(want[0]).isdisjoint(kept[-10:])
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and np.allclose(got[2], want[2])
    # through match_guided: k at least the points within the radius changes nothing
    pred = _grid_prediction(15, 20, 8, np.ones((15, 20)), queries.reshape(15, 20, 3))  # a keypoint per cell
    uv = pred.uv_hw2.reshape(-1, 2)
    matcher = SiftMatcher(index.map)
    plain = match_guided(pred, uv, desc, index, matcher, SelectConfig(strategy="guided"), radius=1.0)
    capped = match_guided(pred, uv, desc, index, matcher, SelectConfig(strategy="guided", guided_candidates=400),
                          radius=1.0)
    assert len(plain.feature_idx_N) > 20 and plain.n_with_candidates == capped.n_with_candidates
    assert np.array_equal(np.sort(plain.feature_idx_N), np.sort(capped.feature_idx_N))
    # every observation's descriptor: the cap goes through the general matching, the same rule
    every = CandidateIndex(sift_map, "all")
    plain = match_guided(pred, uv, desc, every, matcher, SelectConfig(strategy="guided"), radius=1.0)
    capped = match_guided(pred, uv, desc, every, matcher, SelectConfig(strategy="guided", guided_candidates=400),
                          radius=1.0)
    one = match_guided(pred, uv, desc, every, matcher, SelectConfig(strategy="guided", guided_candidates=1),
                       radius=1.0)
    assert len(plain.feature_idx_N) > 20 and np.array_equal(plain.feature_idx_N, capped.feature_idx_N)
    assert len(np.unique(one.xyz_N3, axis=0)) == len(one.xyz_N3)  # one match per point
    nn1, valid1 = every.nearest(queries, 1.0, 1)
    assert np.allclose(one.scores_N, 1.0)  # a lone candidate passes: one match per distinct nearest point
    assert len(one.feature_idx_N) == len(np.unique(nn1[valid1])) > len(np.unique(plain.xyz_N3, axis=0)) / 2


def test_the_dense_matching_equals_the_candidate_lists_and_runs_where_candidates_are_many():
    """One descriptor per point and candidates making up much of the map: every kept keypoint against every point,
    masked to the radius, gives the matches of the KD-tree's lists."""
    from pixviz.core.guided import DENSE_FRACTION, _match_candidates, _match_dense

    rng = np.random.default_rng(3)
    n_points = 500
    xyz = rng.uniform(-5, 5, (n_points, 3)) + [40.0, -30.0, 20.0]  # away from the origin: the centring matters
    sift_map = _map(xyz, rng.uniform(0, 100, (n_points, 128)), obs_per_point=3)
    index = CandidateIndex(sift_map, "mean")
    source = rng.integers(0, n_points, 600)
    desc = (index.map.descriptors_MD[source] + rng.normal(0, 25, (600, 128))).astype(np.float32)
    queries = xyz[source] + rng.normal(0, 0.8, (600, 3))
    queries[-20:] = 500.0  # nothing near
    kept = np.arange(600)
    for radius in (0.7, 2.0, 4.0):
        want = _match_candidates(kept, index.candidates(queries, radius), desc, index, 0.8)
        got = _match_dense(kept, queries, desc, index, radius, 0.8, chunk=77)
        assert len(want[0]) > 30 and got[3] == sum(1 for c in index.candidates(queries, radius) if c)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and np.allclose(got[2], want[2])
    import pixviz.core.guided as guided_module

    entries = guided_module.DENSE_ENTRIES
    rows, near_mask = [], index.near_mask
    try:  # a map too big for 77 keypoints per chunk: chunks of 3 (1500 // 500), the same matches
        guided_module.DENSE_ENTRIES = 1500
        index.near_mask = lambda xyz, r: rows.append(len(xyz)) or near_mask(xyz, r)
        small = _match_dense(kept, queries, desc, index, 2.0, 0.8, chunk=77)
    finally:
        guided_module.DENSE_ENTRIES = entries
        index.near_mask = near_mask
    assert max(rows) == 3 and sum(rows) == len(kept)
    whole = _match_dense(kept, queries, desc, index, 2.0, 0.8)
    assert np.array_equal(small[0], whole[0]) and np.array_equal(small[1], whole[1]) and small[3] == whole[3]
    assert np.allclose(small[2], whole[2], atol=1e-5)  # float32 products of other shapes round differently
    # the rule: dense where a point's neighbours within the radius are at least DENSE_FRACTION of the map
    assert not index.dense_pays(0.7) and index.dense_pays(4.0)
    assert index.typical_candidates(4.0) >= DENSE_FRACTION * n_points > index.typical_candidates(0.7)
    assert not CandidateIndex(sift_map, "all").dense_pays(4.0)  # every observation: the lists' matching


def _grid_prediction(h: int, w: int, stride: int, heat_hw: np.ndarray, coords_hw3: np.ndarray) -> Prediction:
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    uv = np.stack([(jj + 0.5) * stride, (ii + 0.5) * stride], -1).astype(np.float64)
    return Prediction(heat_hw.astype(np.float32), coords_hw3.astype(np.float32), uv)


def test_heat_is_bilinear_at_keypoints_and_cells_hold_them():
    h, w, stride = 4, 6, 8
    heat = np.zeros((h, w))
    heat[:, 3:] = 1.0  # a step between cell columns 2 and 3 (pixel centres 20 and 28)
    pred = _grid_prediction(h, w, stride, heat, np.zeros((h, w, 3)))
    uv = np.array([[20.0, 12.0], [24.0, 12.0], [28.0, 12.0], [2.0, 2.0]])
    assert np.allclose(heat_at(pred, uv), [0.0, 0.5, 1.0, 0.0])
    assert list(cell_of(pred, uv)) == [1 * w + 2, 1 * w + 2, 1 * w + 3, 0]  # 24 is halfway: rounds to even
    assert list(keep_reliable(np.array([0.2, 0.9, 0.6, 0.95]), 0.5, 2)) == [3, 1]


def test_the_extraction_mask_is_where_the_bilinear_heatmap_keeps():
    h, w, stride = 4, 6, 8
    heat = np.random.default_rng(0).uniform(0, 1, (h, w))
    pred = _grid_prediction(h, w, stride, heat, np.zeros((h, w, 3)))
    mask = heat_mask(pred, 0.5, (h * stride, w * stride))
    ys, xs = np.mgrid[: h * stride, : w * stride]
    at = heat_at(pred, np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], 1)).reshape(mask.shape)
    assert set(np.unique(mask)) == {0, 255}
    clear = np.abs(at - 0.5) > 0.02  # cv2.remap interpolates in fixed point
    assert np.array_equal(mask[clear] > 0, at[clear] >= 0.5) and clear.mean() > 0.9


def test_the_prior_rescues_a_match_the_ratio_test_throws_away():
    """Two map points 10 m apart with the same descriptor (a repetitive facade): plain matching cannot tell them
    apart (ratio ~1), the prior (2 m around the predicted coordinate) keeps only the right one. The heatmap drops
    the keypoint it scores low."""
    rng = np.random.default_rng(1)
    d = rng.uniform(0, 100, (1, 128))
    others = rng.uniform(0, 100, (20, 128))
    xyz = np.vstack([[0.0, 0.0, 10.0], [10.0, 0.0, 10.0], rng.uniform(-50, 50, (20, 3)) + [0, 0, 100]])
    sift_map = _map(xyz, np.vstack([d, d, others]))
    index, matcher = CandidateIndex(sift_map), SiftMatcher(sift_map)
    h, w, stride = 4, 4, 8
    heat = np.ones((h, w))
    heat[3, 3] = 0.0
    coords = np.zeros((h, w, 3))
    coords[1, 1] = [0.3, 0.2, 10.1]  # the predicted coordinate at the first keypoint: 0.4 m from point 0
    pred = _grid_prediction(h, w, stride, heat, coords)
    uv = np.array([[12.0, 12.0], [28.0, 28.0]])  # cells (1, 1) and (3, 3)
    desc = np.vstack([d, others[5]]).astype(np.float32)
    sel = SelectConfig(strategy="guided", guided_radius=2.0)
    m = match_guided(pred, uv, desc, index, matcher, sel, radius=2.0)
    assert list(m.kept_K) == [0] and m.n_with_candidates == 1  # keypoint 1 scores 0 on the heatmap
    assert list(m.feature_idx_N) == [0] and np.allclose(m.xyz_N3, [[0.0, 0.0, 10.0]])
    plain = match_guided(pred, uv, desc, index, matcher, sel, radius=2.0, prior=False)
    assert len(plain.feature_idx_N) == 0  # the ratio test between the twin points rejects it
    # without the heatmap filter the second keypoint is tried too: its predicted coordinate (0, 0, 0) has no
    # map point within 2 m, so it gets no candidate and no match
    everything = match_guided(pred, uv, desc, index, matcher, sel, radius=2.0, heatmap=False)
    assert list(everything.kept_K) == [0, 1] and everything.n_with_candidates == 1
    assert list(everything.feature_idx_N) == [0]
    assert not match_guided(pred, uv, desc, index, matcher, sel, radius=0.1).uv_N2.size
    # one mean descriptor per point: the twins' means are as alike, and the prior still tells them apart
    by_mean = CandidateIndex(sift_map, "mean")
    assert len(by_mean.map.descriptors_MD) == len(by_mean.xyz_P3) == 22
    m = match_guided(pred, uv, desc, by_mean, matcher, sel, radius=2.0)
    assert list(m.feature_idx_N) == [0] and np.allclose(m.xyz_N3, [[0.0, 0.0, 10.0]])


def test_a_points_mean_descriptor_is_its_observations_mean_at_a_descriptors_length():
    xyz = np.array([[0.0, 0, 0], [5.0, 0, 0]])
    desc = np.zeros((5, 128), np.float32)
    desc[0, 0], desc[1, 0], desc[1, 1] = 300.0, 100.0, 200.0  # point 7: two observations
    desc[2:, 2] = [50.0, 60.0, 70.0]  # point 3: three, along one axis
    desc[3:, 3] = [1.0, 700.0]  # rows of other lengths: the median length (512 here) is the means'
    desc[:3] *= 512.0 / np.linalg.norm(desc[:3], axis=1, keepdims=True)
    m = mean_descriptors(SiftMap(desc, np.array([7, 7, 3, 3, 3]), np.repeat(xyz, [2, 3], axis=0)))
    assert list(m.point_ids_M) == [3, 7] and np.allclose(m.xyz_M3, [xyz[1], xyz[0]])
    assert np.allclose(np.linalg.norm(m.descriptors_MD, axis=1), 512.0)
    mean7 = desc[0] + desc[1]  # point 7's two observations, each 512 long
    assert np.allclose(m.descriptors_MD[1], mean7 / np.linalg.norm(mean7) * 512, atol=1e-3)
    unit = mean_descriptors(SiftMap(desc / 512.0, np.array([7, 7, 3, 3, 3]), np.repeat(xyz, [2, 3], axis=0)))
    assert np.allclose(np.linalg.norm(unit.descriptors_MD, axis=1), 1.0)  # XFeat's unit rows keep unit means


def test_prior_errors_are_the_distances_from_the_predicted_cell_to_the_point():
    h, w, stride = 2, 3, 8
    coords = np.zeros((h, w, 3))
    coords[0, 2] = [1.0, 2.0, 2.0]
    pred = _grid_prediction(h, w, stride, np.ones((h, w)), coords)
    uv = np.array([[20.0, 4.0], [4.0, 12.0]])  # cells (0, 2) and (1, 0)
    assert np.allclose(prior_errors(pred, uv, np.array([[1.0, 2.0, 5.0], [0.0, 4.0, 0.0]])), [3.0, 4.0])
    assert prior_errors(pred, np.zeros((0, 2)), np.zeros((0, 3))).shape == (0,)


class _WithOracle(Localizer):
    has_network = True  # the predictions put in its cache (GT depth + noise) stand in for a network


@pytest.fixture(scope="module")
def oracle_localizer(tiny_scene):
    scene = load_scene(tiny_scene)
    loc = _WithOracle(scene, model=None)
    train = scene.train_names
    spread = train[:: max(1, len(train) // PRIOR_IMAGES)][:PRIOR_IMAGES]  # the automatic radius is measured on them
    for n in scene.test_names + spread:
        loc._cache.put(n, depth_oracle(scene, n, stride=8, noise=0.1, seed=0, random_heat=False))
    return loc


def test_the_automatic_radius_is_a_multiple_of_the_priors_median_error_on_the_train_images(oracle_localizer):
    loc = oracle_localizer
    names = loc.scene.train_names
    spread = names[::max(1, len(names) // PRIOR_IMAGES)][:PRIOR_IMAGES]  # eight train images over the list
    assert len(spread) == PRIOR_IMAGES < len(names)
    errs = []
    for name in spread:
        uv, xyz, _ids = loc.scene.observations(name)
        errs.append(prior_errors(loc.prediction(name), uv, xyz))
    expected = AUTO_FACTOR * np.median(np.concatenate(errs))
    assert expected > 0
    assert loc.guided_radius(SelectConfig()) == pytest.approx(expected)
    assert loc.guided_radius(SelectConfig(guided_radius=0.7)) == 0.7
    r = loc.localize(loc.scene.test_names[0], SelectConfig(strategy="guided"), PnPConfig())
    assert r.diagnostics["guided"]["radius"] == pytest.approx(expected)


def test_a_tiny_scene_query_localizes_with_guided_where_sift_does(oracle_localizer):
    """Wherever ``sift`` localizes (within 1% of the extent), ``guided`` does too, but for at most one query: on
    seq5/frame00005 guided ends 1.96 m off (2.3%) in every run, and ``sift`` there, 0.09 m or 20 m off with the
    FLANN trees of the process (now seeded), had decided whether the test passed."""
    loc = oracle_localizer
    sel, pnp = SelectConfig(), PnPConfig()
    extent = loc.scene.extent()
    both, missed = 0, []
    for name in loc.scene.test_names:
        sift = loc.localize(name, dataclasses.replace(sel, strategy="sift"), pnp)
        guided = loc.localize(name, dataclasses.replace(sel, strategy="guided"), pnp)
        if sift.ok and sift.t_err < 0.01 * extent:
            if guided.ok and guided.t_err < 0.01 * extent:
                both += 1
            else:
                missed.append((name, sift.t_err, guided.status, guided.t_err))
        g = guided.diagnostics["guided"]
        assert g["matches"] == guided.n_keypoints <= g["with_candidates"] <= g["kept"] <= g["keypoints"]
        assert guided.features["kept_F"].sum() == g["kept"] and len(guided.features["uv_F2"]) == g["keypoints"]
        for stage in ("network", "extract", "filter", "candidates", "match", "pnp", "total"):
            assert stage in guided.timings
    assert len(missed) <= 1, missed
    assert both >= len(loc.scene.test_names) // 2


def test_compare_lists_guided_and_its_ablations_with_stage_timings(oracle_localizer, tmp_path, monkeypatch):
    from pixviz.core.patch_align import TrainImages
    from pixviz.core.strategies import PIXSELECT
    from pixviz.runs.comparison import run_compare
    from pixviz.runs.localize_split import LocalizeConfig

    ckpt = tmp_path / "none.pt"
    ckpt.write_bytes(b"")
    loads = []  # the train views are read before the timings only where a set searches them (its alignment)
    monkeypatch.setattr(TrainImages, "load_all", lambda self, desc="": loads.append(desc))
    sets = ["guided", "guided_noheat", "guided_noprior", "sift"]
    table = run_compare(oracle_localizer, LocalizeConfig(), ckpt, sets=sets, out=tmp_path / "cmp")
    assert loads == []  # SIFT's features: no alignment
    run_compare(oracle_localizer, LocalizeConfig(), ckpt, sets=["sift", PIXSELECT])  # the cells aligned
    assert loads == ["compare: train views"]
    assert list(table["strategies"]) == sets
    for name in sets:
        assert (tmp_path / "cmp" / name / "results.jsonl").is_file()
        ms = table["strategies"][name]["median_ms"]
        assert {"extract", "match", "pnp"} <= set(ms)
    for name in sets[:3]:
        assert {"network", "filter", "candidates"} <= set(table["strategies"][name]["median_ms"])


def test_the_viewer_offers_guided_with_live_controls_and_draws_its_keypoints(oracle_localizer, tmp_path):
    from pixviz.rerun_log.serve import free_port
    from pixviz.viewer.debugger import ViewerApp

    loc = oracle_localizer
    app = ViewerApp(loc.scene, loc, host="127.0.0.1", port=free_port(), export_dir=tmp_path / "exports")
    try:
        assert app.wait_split(120)
        assert {"guided", "guided_noheat", "guided_noprior"} <= set(app.gui.controls_a.strategy.options)
        plain = app.panels["A"].copy()
        app.set_settings(strategy="guided", guided_radius=0.7, guided_threshold=0.4, guided_ratio=0.85)
        r = app.results["A"]
        assert r.select.strategy == "guided" and (r.select.guided_radius, r.select.guided_threshold,
                                                  r.select.guided_ratio) == (0.7, 0.4, 0.85)
        assert r.diagnostics["guided"]["keypoints"] > r.n_keypoints > 0
        assert not app.gui.controls_a.guided_radius.disabled and app.gui.controls_a.threshold.disabled
        kept_only = r.diagnostics["guided"]["keypoints"]  # extracted where the heatmap keeps: none grey
        app.set_settings(guided_extract="all")
        r = app.results["A"]
        assert r.select.guided_extract == "all" and r.diagnostics["guided"]["keypoints"] > kept_only
        # the panel now carries every SIFT keypoint (grey dropped, white kept) beside the matched ones
        panel = app.panels["A"]
        grey = (np.abs(panel.astype(int) - 150).sum(-1) == 0).sum()
        assert grey > (np.abs(plain.astype(int) - 150).sum(-1) == 0).sum()
        assert "keypoints / kept / with candidates / matched" in app.gui.diagnosis.content
        app.set_settings(guided_candidates=1)  # one candidate each, the nearest: every match a lone one
        r = app.results["A"]
        assert r.select.guided_candidates == 1 and r.n_keypoints > 0
        assert np.allclose(r.scores_N, 1.0)  # a match's score is 1 - its ratio; a lone candidate's is 1
        app.set_settings(strategy="pixselect")
        assert app.gui.controls_a.guided_radius.disabled and app.results["A"].features is None
    finally:
        app.stop()


def test_every_guided_and_sift_setting_is_a_flag_of_the_localization_commands():
    import argparse

    from pixviz.commands.localize import add_localization_args, localization_config

    p = argparse.ArgumentParser()
    add_localization_args(p)
    fields = [f.name for f in dataclasses.fields(SelectConfig) if f.name.startswith(("guided_", "sift_"))]
    assert "guided_candidates" in fields
    args = p.parse_args(["--guided-candidates", "48", "--guided-radius", "0.25", "--guided-extract", "all"])
    sel = localization_config(args).select
    assert (sel.guided_candidates, sel.guided_radius, sel.guided_extract) == (48, 0.25, "all")
    flags = {a.dest for a in p._actions}
    assert set(fields) <= flags, set(fields) - flags
