"""`pixviz map` on a small subset of templeRing: real SIFT, matching and triangulation with known poses."""

import json

import numpy as np
import pytest

from pixviz.data.geometry import project
from pixviz.data.scene import load_scene
from pixviz.data.sfm import MapConfig, _pairs

from .helpers import TEMPLE, run_cli, temple_subset


@pytest.fixture(scope="module")
def mapped_temple8(tmp_path_factory):
    src = temple_subset(tmp_path_factory.mktemp("temple8_src"), n_train=8, n_test=2)
    out = tmp_path_factory.mktemp("temple8") / "mapped"
    proc = run_cli("map", src, "--out", out, check=True)
    return src, out, proc


def test_map_points_reproject_under_1px(mapped_temple8):
    _, out, proc = mapped_temple8
    assert "mean reprojection error" in proc.stdout
    scene = load_scene(out)
    assert scene.model_dir == out / "sparse" / "0" and (out / "database.db").is_file()
    assert scene.num_points3D > 500
    errors = []
    for name in scene.train_names:
        uv, xyz, _ = scene.observations(name)
        assert len(uv) > 100
        uv_proj, depth = project(scene.camera(name), scene.pose(name), xyz)
        assert (depth > 0).all()
        errors.append(np.linalg.norm(uv_proj - uv, axis=1))
    errors = np.concatenate(errors)
    assert errors.max() < 2.0 + 1e-6  # the filter threshold
    assert np.median(errors) < 1.0 and errors.mean() < 1.0
    assert scene.points["track_length"].min() >= 2


def test_map_keeps_test_images_without_points_and_poses_unchanged(mapped_temple8):
    src, out, _ = mapped_temple8
    before, after = load_scene(src), load_scene(out)
    assert after.names == before.names and after.test_names == before.test_names
    for name in after.test_names:
        assert len(after.observations(name)[0]) == 0  # test images never contribute 3D points
    for name in after.names:
        np.testing.assert_allclose(after.pose(name).matrix, before.pose(name).matrix, atol=1e-9)


def test_map_info_json(mapped_temple8):
    _, out, _ = mapped_temple8
    info = json.loads(run_cli("info", out, "--json", check=True).stdout)
    assert info["n_train"] == 8 and info["n_test"] == 2 and info["n_points3D"] > 500
    assert info["mean_track_length"] > 2.0 and info["mean_reproj_error_px"] < 1.0
    assert {"n_train", "n_test", "n_points3D", "mean_track_length", "extent"} <= info.keys()


def test_map_refuses_read_only_scene_and_leaves_it_alone(tmp_path):
    """On a copy made read-only here (never the shared data: writable on some machines, where map would write)."""
    import shutil

    scene = tmp_path / "temple"
    shutil.copytree(TEMPLE, scene)
    before = sorted(p.name for p in scene.iterdir())
    scene.chmod(0o555)
    try:
        proc = run_cli("map", scene)
    finally:
        scene.chmod(0o755)
    assert proc.returncode == 2 and "--out" in proc.stderr and "Traceback" not in proc.stderr
    assert sorted(p.name for p in scene.iterdir()) == before


def test_pair_selection_strategies():
    scene = load_scene(TEMPLE)
    names = scene.train_names
    assert len(_pairs(scene, names, MapConfig(matcher="exhaustive"))) == len(names) * (len(names) - 1) // 2
    seq = _pairs(scene, names, MapConfig(matcher="sequential", overlap=3))
    assert len(seq) == 3 * len(names) - 6 and (names[0], names[3]) in seq and (names[0], names[4]) not in seq
    near = _pairs(scene, names, MapConfig(matcher="poses", num_neighbors=4))
    assert all(a < b for a, b in near) and len(names) * 2 <= len(near) <= len(names) * 4
    centers = scene.centers(names)
    # every chosen pair is among either image's 4 nearest by camera centre
    idx = {n: i for i, n in enumerate(names)}
    d = np.linalg.norm(centers[:, None] - centers[None], axis=2)
    np.fill_diagonal(d, np.inf)
    for a, b in near:
        i, j = idx[a], idx[b]
        assert j in np.argsort(d[i])[:4] or i in np.argsort(d[j])[:4]


def test_map_is_deterministic(mapped_temple8, tmp_path):
    src, out, _ = mapped_temple8
    run_cli("map", src, "--out", tmp_path / "again", check=True)
    a, b = load_scene(out), load_scene(tmp_path / "again")
    assert a.num_points3D == b.num_points3D
    np.testing.assert_array_equal(a.points["xyz"], b.points["xyz"])
