"""The structure-based SIFT strategy: descriptors from the mapping database, 2D-3D matching, PnP."""

import dataclasses

import numpy as np
import pytest

from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.core.sift import MapMatcher, SiftMap, load_sift_map
from pixviz.data.scene import load_scene
from pixviz.util.errors import PixvizError

from .helpers import TEMPLE, run_cli, temple_subset

SIFT = SelectConfig(strategy="sift")


@pytest.fixture(scope="module")
def temple12(tmp_path_factory):
    src = temple_subset(tmp_path_factory.mktemp("t12src"), n_train=12, n_test=3)
    out = tmp_path_factory.mktemp("t12") / "mapped"
    run_cli("map", src, "--out", out, check=True)
    return load_scene(out)


def test_sift_map_from_database(temple12):
    m = load_sift_map(temple12)
    n_obs = sum(len(temple12.observations(n)[0]) for n in temple12.train_names)
    assert m.descriptors_MD.shape == (n_obs, 128) and len(m.point_ids_M) == n_obs
    assert set(m.point_ids_M) == set(temple12.points["ids"])


def test_reading_the_sift_map_leaves_the_database_untouched(temple12, tmp_path):
    db = temple12.root / "database.db"
    before = (db.read_bytes(), db.stat().st_mtime_ns)
    files = sorted(p.name for p in temple12.root.iterdir())
    load_sift_map(temple12)
    assert (db.read_bytes(), db.stat().st_mtime_ns) == before  # pycolmap.Database.open rewrote it
    assert sorted(p.name for p in temple12.root.iterdir()) == files  # no -wal/-shm left beside it
    broken = tmp_path / "scene"
    broken.mkdir()
    (broken / "database.db").write_bytes(b"not a database" * 100)
    with pytest.raises(PixvizError, match="unreadable mapping database"):
        load_sift_map(dataclasses.replace(temple12, root=broken))


def test_sift_localizes_test_images(temple12):
    loc = Localizer(temple12, model=None)
    extent = temple12.extent()
    for name in temple12.test_names:
        r = loc.localize(name, SIFT, PnPConfig())
        assert r.ok, r.status
        assert r.t_err < 0.01 * extent and r.r_err_deg < 1.0
        assert r.n_inliers > 50 and len(r.uv_N2) == len(r.xyz_N3) == len(r.scores_N)
        assert {"extract", "match", "pnp", "total"} <= set(r.timings)
        assert r.to_json()["select"]["strategy"] == "sift"


def test_query_without_matches_is_failed_result(temple12):
    loc = Localizer(temple12, model=None)
    name = temple12.test_names[0]
    loc._images.put(name, np.full((480, 640, 3), 128, np.uint8))  # the query image, blank
    r = loc.localize(name, SIFT, PnPConfig())
    assert r.status == "failed: too few matches" and r.pose is None and r.t_err == float("inf")


def test_sift_without_database_is_a_user_error():
    loc = Localizer(load_scene(TEMPLE), model=None)
    with pytest.raises(PixvizError, match="run `pixviz map`"):
        loc.localize("templeR0004.png", SIFT, PnPConfig())


def test_sift_localizes_the_tiny_synthetic_scene(tiny_scene):
    """Half the tiny scene's test images or more localize to centimetres; the rest are results too (the first
    test walk's views are poorly covered by the 1713-point tiny map: 9-17 matches each)."""
    scene = load_scene(tiny_scene)
    loc = Localizer(scene, model=None)
    results = [loc.localize(n, SIFT, PnPConfig()) for n in scene.test_names]
    assert all(r.ok or r.status.startswith("failed: ") for r in results)
    good = [r for r in results if r.ok and r.t_err < 0.002 * scene.extent() and r.r_err_deg < 1.0]
    assert len(good) >= len(results) // 2, [(r.name, r.n_keypoints, r.t_err) for r in results]
    assert np.median([r.n_inliers for r in good]) > 30


def test_opencvs_sift_finds_colmaps_keypoints_with_colmaps_descriptors():
    """The guided strategies' fast extractor: on a templeRing image OpenCV's keypoints lie where COLMAP's do (its
    precise upscaling and COLMAP's +0.5 pixel convention: without either the median offset is 0.35-0.5 px) and
    their descriptors, root-normalized on COLMAP's uint8 scale, sit close to COLMAP's (raw OpenCV descriptors:
    0.35 of a descriptor's length from them against 0.075)."""
    import cv2

    from pixviz.core.sift import SiftMap, SiftMatcher

    rgb = cv2.cvtColor(cv2.imread(str(sorted((TEMPLE / "images").iterdir())[3])), cv2.COLOR_BGR2RGB)
    matcher = SiftMatcher(SiftMap(np.zeros((2, 128), np.float32), np.array([1, 2]), np.zeros((2, 3))))
    uv_c, desc_c = matcher.features(rgb)
    uv_o, desc_o = matcher.features(rgb, extractor="opencv")
    assert desc_o.dtype == np.float32 and desc_o.shape == (len(uv_o), 128) and desc_o.max() <= 255
    assert 0.8 < len(uv_o) / len(uv_c) < 1.2
    pairs = [(a.queryIdx, a.trainIdx, a.distance)
             for a, b in cv2.BFMatcher(cv2.NORM_L2).knnMatch(desc_o, desc_c, k=2) if a.distance < 0.8 * b.distance]
    q, t, dist = (np.array(v) for v in zip(*pairs))
    offset = np.linalg.norm(uv_o[q] - uv_c[t], axis=1)
    assert len(pairs) > 0.7 * len(uv_o) and np.mean(offset < 1.0) > 0.95
    assert np.median(offset) < 0.05  # the same keypoints
    assert np.median(dist[offset < 1.0]) < 0.15 * 512  # the same descriptors
    # a mask keeps only the keypoints inside it, the same ones
    mask = np.zeros(rgb.shape[:2], np.uint8)
    mask[:, : rgb.shape[1] // 2] = 255
    uv_m, desc_m = matcher.features(rgb, extractor="opencv", mask_HW=mask)
    left = uv_o[:, 0] < rgb.shape[1] // 2
    assert np.all(uv_m[:, 0] < rgb.shape[1] // 2 + 1) and abs(len(uv_m) - left.sum()) <= 0.02 * left.sum()


def test_a_maps_matches_do_not_depend_on_what_drew_from_opencvs_random_numbers_before():
    """FLANN's randomized k-d trees draw from OpenCV's global RNG: two matchers of one map, built after different
    draws, match alike (unseeded they did not, and a test passed or failed with the order of the tests)."""
    import cv2

    rng = np.random.default_rng(0)
    fmap = SiftMap(rng.normal(size=(20000, 64)).astype(np.float32), np.arange(20000), rng.normal(size=(20000, 3)))
    uv = rng.uniform(0, 100, (2000, 2))
    desc = (fmap.descriptors_MD[rng.integers(0, 20000, 2000)] + rng.normal(0, 0.7, (2000, 64))).astype(np.float32)
    got = []
    for draws in (1, 7):
        for _ in range(draws):
            cv2.randu(np.zeros((50, 50), np.float32), 0, 1)
        m = MapMatcher(fmap).match_features(uv, desc)
        got.append((m["feature_idx_N"], m["point_ids_N"]))
    assert len(got[0][0]) > 100
    assert np.array_equal(got[0][0], got[1][0]) and np.array_equal(got[0][1], got[1][1])
