"""XFeat's keypoints and descriptors (pixviz.core.xfeat), the scene's XFeat map (pixviz.core.feature_map), and the
``xfeat`` / ``guided --guided-features xfeat`` strategies on the tiny scene."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree

from pixviz.core import feature_map
from pixviz.core.guided import CandidateIndex, _match_candidates, _match_dense, mean_descriptors
from pixviz.core.patch_align import AlignConfig
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig, window_max
from pixviz.core.xfeat import NMS_KERNEL, XFeatExtractor, descriptors_at, detect, mutual_nearest
from pixviz.data import feature_cache
from pixviz.data.geometry import unproject
from pixviz.data.scene import load_scene
from pixviz.util.errors import PixvizError

from .test_guided import _match_one_by_one


@pytest.fixture(scope="module")
def extractor():
    return XFeatExtractor(height=240)


def test_xfeat_keypoints_come_back_in_original_pixels_at_either_image_size(tiny_scene, extractor):
    """The same view at 320 x 240 and at 640 x 480, both run at height 240: the big one's keypoints, in its own
    pixels, are twice the small one's (the scale undone), and their descriptors agree."""
    scene = load_scene(tiny_scene)
    small = scene.load_rgb(scene.test_names[0])
    assert small.shape[:2] == (240, 320)
    big = cv2.resize(small, (640, 480), interpolation=cv2.INTER_CUBIC)
    f_small, f_big = detect(extractor.maps(small), top_k=300), detect(extractor.maps(big), top_k=300)
    assert len(f_small) >= 100 and len(f_big) >= 100
    dist, j = cKDTree(f_big.uv_F2 / 2.0).query(f_small.uv_F2)
    near = dist < 0.75
    assert near.mean() > 0.8, np.median(dist)
    cos = np.einsum("nd,nd->n", f_small.desc_FD[near], f_big.desc_FD[j[near]])
    assert np.median(cos) > 0.95
    assert np.allclose(np.linalg.norm(f_small.desc_FD, axis=1), 1.0, atol=1e-3)
    # described on demand (what guided reads: the kept rows only), the rows are those of the whole array
    lazy = detect(extractor.maps(small), top_k=300, describe=False)
    rows = np.array([5, 0, 77, 5, len(lazy) - 1])
    assert np.array_equal(lazy.uv_F2, f_small.uv_F2) and lazy.desc_FD.shape == f_small.desc_FD.shape
    assert np.array_equal(lazy.desc_FD[rows], f_small.desc_FD[rows]) and lazy.desc_FD[rows[:0]].shape == (0, 64)


def test_the_keypoints_max_filter_equals_max_pooling_at_the_borders_and_on_ties():
    """The NMS's window maxima (``window_max``, OpenCV's dilation) are torch's ``max_pool2d`` with -inf padding, value
    for value: on a random heatmap, on one quantized to many ties, and with a peak in a corner and on an edge."""
    rng = np.random.default_rng(0)
    heat = rng.random((37, 53)).astype(np.float32) ** 4
    quantized = np.round(heat * 8) / 8
    edges = np.zeros((37, 53), np.float32)
    edges[0, 0], edges[36, 20], edges[10, 52] = 1.0, 0.5, 0.25
    for h in (heat, quantized, edges):
        t = torch.from_numpy(h)
        ref = F.max_pool2d(t[None, None], NMS_KERNEL, stride=1, padding=NMS_KERNEL // 2)[0, 0]
        assert torch.equal(torch.from_numpy(window_max(h, NMS_KERNEL)), ref)
    assert window_max(edges, NMS_KERNEL)[2, 2] == 1.0  # the corner's peak reaches 2 px in


def test_mutual_nearest_keeps_only_pairs_that_choose_each_other_above_the_threshold():
    a = np.eye(4, 8, dtype=np.float32)
    b = np.stack([a[2], a[0], (a[1] + a[3]) / np.sqrt(2), a[3] * 0.5 + a[1] * 0.1]).astype(np.float32)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    m = mutual_nearest(a, b, min_cossim=0.8)
    # a0-b1 and a2-b0 are exact; a3 chooses b3 (cos 0.98) and b3 chooses it back; a1 chooses b2 (0.71 < 0.8)
    assert {tuple(r) for r in m} == {(0, 1), (2, 0), (3, 3)}
    assert len(mutual_nearest(a, b, min_cossim=0.99)) == 2
    assert mutual_nearest(a[:0], b).shape == (0, 2)


@pytest.fixture(scope="module")
def xfeat_map(tiny_scene, extractor):
    conf = feature_map.FeatureMapConfig(top_k=1024, num_neighbors=6)
    scene = load_scene(tiny_scene)
    fmap, tri = feature_map.build(scene, extractor, conf)
    return scene, fmap, tri


def test_an_xfeat_map_points_descriptors_are_those_sampled_at_its_observations(xfeat_map, extractor):
    scene, fmap, tri = xfeat_map
    assert tri.num_points3D() > 300 and len(fmap.point_ids_M) == sum(p.track.length() for p in tri.points3D.values())
    start, offsets = 0, {}
    for img in tri.images.values():  # the map lists images in the reconstruction's order, observations in order
        offsets[img.image_id] = start
        start += sum(p.has_point3D() for p in img.points2D)
    checked = 0
    for img in list(tri.images.values())[:: max(1, tri.num_reg_images() // 5)]:
        obs = [p for p in img.points2D if p.has_point3D()]
        rows = slice(offsets[img.image_id], offsets[img.image_id] + len(obs))
        want = descriptors_at(extractor.maps(scene.load_rgb(img.name)), np.array([p.xy for p in obs]))
        assert np.array_equal(fmap.point_ids_M[rows], [p.point3D_id for p in obs])
        assert np.allclose(fmap.descriptors_MD[rows], want, atol=2e-3)
        assert np.array_equal(fmap.image_ids_M[rows], np.full(len(obs), img.image_id))
        # the positions aligned within the search of the keypoints, the points triangulated again near them
        assert np.abs(fmap.uv_M2[rows] - [p.xy for p in obs]).max() <= AlignConfig().search + 1
        tri_xyz = np.array([tri.points3D[p.point3D_id].xyz for p in obs])
        assert np.median(np.linalg.norm(fmap.xyz_M3[rows] - tri_xyz, axis=1)) < 0.01 * scene.extent()
        checked += len(obs)
    assert checked > 100
    # one descriptor per point: its observations' mean, unit length (what guided matches against by default)
    single = mean_descriptors(fmap)
    pid = int(single.point_ids_M[0])
    mean = fmap.descriptors_MD[fmap.point_ids_M == pid].mean(0)
    assert np.allclose(single.descriptors_MD[0], mean / np.linalg.norm(mean), atol=1e-5)


def test_the_xfeat_maps_observations_are_aligned_onto_one_surface_point_each(xfeat_map):
    """Each point's observations back-projected with the GT depth: aligned (the map's positions), they land nearer
    one another on the surface than XFeat's keypoints do (the reconstruction's)."""
    scene, fmap, tri = xfeat_map
    names = {img.image_id: img.name for img in tri.images.values()}
    depth = {i: scene.depth(n) for i, n in names.items()}

    def spread(uv_M2: np.ndarray) -> float:
        X = np.full((len(uv_M2), 3), np.nan)
        for i, n in names.items():
            rows = np.flatnonzero(fmap.image_ids_M == i)
            col, row = np.floor(uv_M2[rows]).astype(int).T
            d = depth[i][row.clip(0, depth[i].shape[0] - 1), col.clip(0, depth[i].shape[1] - 1)]
            X[rows] = unproject(scene.camera(n), scene.pose(n), uv_M2[rows], d)
        out = []
        for pid in np.unique(fmap.point_ids_M):
            P = X[fmap.point_ids_M == pid]
            P = P[np.isfinite(P).all(1)]
            if len(P) >= 3:
                out.append(np.median(np.linalg.norm(P - np.median(P, 0), axis=1)))
        return float(np.median(out))

    raw = np.zeros_like(fmap.uv_M2)
    start = 0
    for img in tri.images.values():
        obs = [p.xy for p in img.points2D if p.has_point3D()]
        raw[start:start + len(obs)] = obs
        start += len(obs)
    aligned, keypoints = spread(fmap.uv_M2), spread(raw)
    assert aligned < 0.5 * keypoints, (aligned, keypoints)


def test_the_xfeat_map_is_cached_per_scene_and_read_back_checked(xfeat_map, extractor, tmp_path, monkeypatch):
    scene, fmap, _ = xfeat_map
    conf = feature_map.FeatureMapConfig(top_k=1024, num_neighbors=6)
    builds = []
    monkeypatch.setattr(feature_map, "build", lambda *a, **k: builds.append(1) or (fmap, None))
    first = feature_map.load_or_build(scene, extractor, tmp_path, conf)
    again = feature_map.load_or_build(scene, extractor, tmp_path, conf)
    assert builds == [1] and np.array_equal(first.point_ids_M, again.point_ids_M)
    assert np.allclose(again.descriptors_MD, fmap.descriptors_MD, atol=1e-3)  # stored in float16
    (path,) = tmp_path.glob("xfeat-*.npz")
    (listed,) = feature_cache.cached_maps(scene, tmp_path)  # what `pixviz info` shows
    assert listed["path"] == str(path) and listed["height"] == 240
    assert listed["n_observations"] == len(fmap.point_ids_M) and listed["n_points3D"] == len(set(fmap.point_ids_M))
    assert np.array_equal(again.image_ids_M, fmap.image_ids_M) and np.allclose(again.uv_M2, fmap.uv_M2)
    np.savez(path, descriptors=np.zeros((3, 64)), point_ids=np.zeros(2, np.int64), xyz=np.zeros((3, 3)))
    with pytest.raises(PixvizError, match="point_ids"):
        feature_map.load_or_build(scene, extractor, tmp_path, conf)
    assert feature_cache.cached_maps(scene, tmp_path) == []  # no scene fingerprint in it: not this scene's
    other = dataclasses.replace(conf, top_k=512)
    assert feature_map.cache_key(scene, 240, other) != feature_map.cache_key(scene, 240, conf)
    assert feature_map.cache_key(scene, 480, conf) != feature_map.cache_key(scene, 240, conf)


def test_guided_matching_of_xfeat_descriptors_equals_the_plain_ratio_test_on_the_candidates():
    """Unit 64-d descriptors (XFeat's) through the candidate lists and the dense matching, against the plain
    per-keypoint ratio test over the same candidates."""
    rng = np.random.default_rng(3)
    n_points = 300
    xyz = rng.uniform(-5, 5, (n_points, 3))
    base = rng.normal(size=(n_points, 64))
    ids = np.repeat(np.arange(1, n_points + 1), 3)
    desc = np.repeat(base, 3, axis=0) + rng.normal(0, 0.3, (len(ids), 64))
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    from pixviz.core.sift import SiftMap

    fmap = SiftMap(desc.astype(np.float32), ids, np.repeat(xyz, 3, axis=0))
    query = base[rng.integers(0, n_points, 200)] + rng.normal(0, 0.4, (200, 64))
    query = (query / np.linalg.norm(query, axis=1, keepdims=True)).astype(np.float32)
    coords = rng.uniform(-5, 5, (200, 3))
    kept = np.arange(200)
    for descriptors in ("all", "mean"):
        index = CandidateIndex(fmap, descriptors)
        cands = index.candidates(coords, 2.0)
        want = _match_one_by_one(kept, cands, query, index, 0.9)
        got = _match_candidates(kept, cands, query, index, 0.9, chunk=17)
        assert len(want[0]) > 10, descriptors
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1]) and np.allclose(got[2], want[2])
        if descriptors == "mean":  # one descriptor per point: the dense path gives the same matches
            q, best, score, _n, _ms = _match_dense(kept, coords, query, index, 2.0, 0.9)
            assert np.array_equal(q, want[0]) and np.array_equal(best, want[1]) and np.allclose(score, want[2])


def test_xfeat_and_guided_on_xfeat_features_localize_tiny_scene_queries(tiny_scene, tmp_path):
    """The ``xfeat`` strategy (no network) and ``guided --guided-features xfeat`` (an oracle network) through the
    localizer: the XFeat map is built once into the cache folder, the stages are timed, the counts add up."""
    from pixviz.core.localizer import Localizer

    from .helpers import depth_oracle

    scene = load_scene(tiny_scene)
    loc = Localizer(scene, model=None, feature_maps=tmp_path)
    assert "xfeat" in loc.strategies() and "guided" not in loc.strategies()
    for n in scene.test_names + scene.train_names[:: max(1, len(scene.train_names) // 8)][:8]:
        loc._cache.put(n, depth_oracle(scene, n, stride=8, noise=0.1, seed=0, random_heat=False))
    pnp = PnPConfig()
    sel = SelectConfig(strategy="xfeat", xfeat_height=240)
    guided = dataclasses.replace(sel, strategy="guided", guided_features="xfeat")
    extent = scene.extent()
    good = 0
    for name in scene.test_names:
        plain, with_prior = loc.localize(name, sel, pnp), loc.localize(name, guided, pnp)
        for r in (plain, with_prior):
            g = r.diagnostics["guided"]
            assert g["features"] == "xfeat" and g["matches"] == r.n_keypoints <= g["with_candidates"] <= g["kept"]
            assert {"xfeat", "keypoints", "match", "align", "pnp"} <= set(r.timings)
        assert plain.diagnostics["guided"]["kept"] == plain.diagnostics["guided"]["keypoints"]  # no heatmap filter
        assert plain.timings["network"] == 0.0
        good += with_prior.ok and with_prior.t_err < 0.01 * extent
    assert good >= len(scene.test_names) // 2
    assert len(list(tmp_path.glob("xfeat-*.npz"))) == 1


def test_a_querys_stages_read_its_image_once_and_never_its_ground_truth(tiny_scene, tmp_path, monkeypatch):
    """The features, the matching and the alignment of ``guided`` on XFeat's features read the query image, decoded
    once, and not the ground truth (depth, semantics) that a user's query does not have (it cost the stage's time)."""
    from pixviz.core.localizer import Localizer

    from .helpers import depth_oracle

    scene = load_scene(tiny_scene)
    loc = Localizer(scene, model=None, feature_maps=tmp_path)
    name = scene.test_names[0]
    sel = SelectConfig(strategy="guided", guided_features="xfeat", xfeat_height=240)
    for n in [name] + scene.train_names[:: max(1, len(scene.train_names) // 8)][:8]:
        loc._cache.put(n, depth_oracle(scene, n, stride=8, noise=0.1, seed=0, random_heat=False))
    loc._aligned(name, sel, PnPConfig(), loc.guided_matches(name, sel))  # the map, radius, train views: once
    loc._features.clear()
    loc._images.clear()
    reads, load_rgb = [], scene.load_rgb
    monkeypatch.setattr(scene, "load_rgb", lambda n: reads.append(n) or load_rgb(n))
    monkeypatch.setattr(loc, "ground_truth", lambda n: pytest.fail(f"the query's stages read {n}'s ground truth"))
    m = loc.guided_matches(name, sel)
    uv, _ms = loc._aligned(name, sel, PnPConfig(), m)
    assert reads == [name] and len(m.uv_N2) >= 20 and uv.shape == m.uv_N2.shape and not np.array_equal(uv, m.uv_N2)
