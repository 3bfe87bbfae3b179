"""The compact map (points + tracks) that lets the demo skip matching and triangulation, and the shipped one."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pycolmap
import pytest

from pixviz.data import compact_map, sfm
from pixviz.data.scene import load_scene
from pixviz.util.errors import PixvizError
from pixviz.util.stopwatch import Stopwatch


def _posed_with_database_keypoints(scene, keypoints=None):
    """The scene's train images, posed, with the keypoints of its database (or the given ones) as points2D."""
    if keypoints is None:
        keypoints = sfm.database_keypoints(scene.root / sfm.DATABASE_NAME)
    return sfm._train_reconstruction(scene, keypoints)


def _verified_pairs(scene_dir) -> int:
    with sfm.read_only_database(scene_dir / sfm.DATABASE_NAME) as con:
        return con.execute("SELECT COUNT(*) FROM two_view_geometries WHERE rows > 0").fetchone()[0]


def _points(rec):
    ids = sorted(rec.points3D)
    return (np.array([rec.points3D[i].xyz for i in ids]), np.array([rec.points3D[i].color for i in ids]),
            [sorted((e.image_id, e.point2D_idx) for e in rec.points3D[i].track.elements) for i in ids],
            np.array([rec.points3D[i].error for i in ids]))


def test_a_saved_map_attaches_to_the_same_points_tracks_and_colours(tiny_scene, tmp_path):
    scene = load_scene(tiny_scene)
    path = compact_map.export_scene(tiny_scene, tmp_path / "map.npz")
    cmap = compact_map.load(path)
    assert cmap.scene_fingerprint == scene.fingerprint() and cmap.n_points == scene.num_points3D > 100
    rec = _posed_with_database_keypoints(scene)
    fit = compact_map.attach(cmap, rec)
    assert fit.ok and fit.found == 1.0 and fit.n_points == scene.num_points3D
    xyz, rgb, tracks, err = _points(rec)
    xyz0, rgb0, tracks0, err0 = _points(scene.reconstruction)
    assert np.array_equal(xyz, xyz0) and np.array_equal(rgb, rgb0) and tracks == tracks0
    np.testing.assert_allclose(err, err0, atol=1e-9)


def test_keypoints_another_cpu_moved_or_renumbered_are_found_again(tiny_scene):
    scene = load_scene(tiny_scene)
    cmap = compact_map.from_reconstruction(scene.reconstruction, scene.fingerprint())
    kps = sfm.database_keypoints(scene.root / sfm.DATABASE_NAME)
    assert np.array_equal(compact_map.find_keypoints(cmap, kps), cmap.track_point2D_T)
    # A hair (0.01 px) everywhere, 0.3 px on every 10th keypoint, and in half the images one keypoint less near
    # the start (every later index shifts by one): all found again, at the keypoints where they now are.
    rng = np.random.default_rng(0)
    moved, shifted = {}, sorted(kps)[::2]
    for i, k in kps.items():
        k = k + 0.01
        k[::10] += rng.choice([-0.3, 0.3], size=k[::10].shape) / np.sqrt(2)
        moved[i] = np.delete(k, 3, axis=0) if i in shifted else k
    index_T = compact_map.find_keypoints(cmap, moved)
    assert (index_T >= 0).mean() > 0.999 and not np.array_equal(index_T, cmap.track_point2D_T)
    found = np.flatnonzero(index_T >= 0)
    uv = np.array([moved[int(cmap.track_image_T[o])][index_T[o]] for o in found])
    # the keypoint at the stored pixel (of the same orientation, or of its twin at that pixel: the same point)
    assert np.linalg.norm(uv - cmap.track_uv_T2[found], axis=1).max() <= compact_map.REFIND_PX
    rec = _posed_with_database_keypoints(scene, moved)
    fit = compact_map.attach(cmap, rec)
    assert fit.ok and fit.found > 0.99 and fit.n_points >= 0.99 * cmap.n_points
    # Observations lost in a few images (moved 2 px, beyond REFIND_PX): those are dropped, the rest attached.
    few = sorted(kps)[:3]
    far = {i: k + (2.0 if i in few else 0.0) for i, k in kps.items()}
    lost = np.isin(cmap.track_image_T, few)
    assert 0 < lost.mean() < 1 - compact_map.MIN_FOUND
    assert np.array_equal(compact_map.find_keypoints(cmap, far) < 0, lost)
    rec = _posed_with_database_keypoints(scene, far)
    fit = compact_map.attach(cmap, rec)
    assert fit.ok and fit.n_observations == (~lost).sum() - _singletons(cmap, ~lost)
    assert all(e.image_id not in few for p in rec.points3D.values() for e in p.track.elements)
    # Moved in half the images: the map no longer fits, nothing is added.
    half = sorted(kps)[::2]
    rec = _posed_with_database_keypoints(scene, {i: k + (2.0 if i in half else 0.0) for i, k in kps.items()})
    fit = compact_map.attach(cmap, rec)
    assert not fit.ok and rec.num_points3D() == 0
    # Another extractor's single keypoint per image: not found.
    assert (compact_map.find_keypoints(cmap, {i: k[:1] for i, k in kps.items()}) < 0).mean() > 0.99


def _singletons(cmap, kept_T) -> int:
    """Observations kept that belong to points left with fewer than two (which are dropped)."""
    per_point = np.bincount(cmap.track_point_T[kept_T], minlength=cmap.n_points)
    return int(per_point[per_point == 1].sum())


def test_mapping_with_the_prior_skips_matching_and_makes_the_same_map(tiny_scene, tmp_path):
    from pixviz.core.sift import load_sift_map

    scene = load_scene(tiny_scene)
    prior = compact_map.from_reconstruction(scene.reconstruction, scene.fingerprint())
    clock = Stopwatch()
    out = tmp_path / "remapped"
    sfm.main(sfm.MapConfig(matcher="exhaustive"), tiny_scene, out_dir=out, clock=clock, prior=prior)
    assert "matching" not in clock.seconds and "triangulation" not in clock.seconds and "SIFT" in clock.seconds
    assert _verified_pairs(out) == 0  # nothing matched: the database holds the features only
    again = load_scene(out)
    xyz, rgb, tracks, _ = _points(again.reconstruction)
    xyz0, rgb0, tracks0, _ = _points(scene.reconstruction)
    assert np.array_equal(xyz, xyz0) and np.array_equal(rgb, rgb0) and tracks == tracks0
    assert sorted(again.test_names) == sorted(scene.test_names)  # the test images are in the model, posed
    # The sift strategy reads the same descriptors for the same points (ids are renumbered 1..P in id order).
    a, b = load_sift_map(again), load_sift_map(scene)
    assert np.array_equal(a.xyz_M3, b.xyz_M3) and np.array_equal(a.descriptors_MD, b.descriptors_MD)


def test_a_prior_of_other_images_is_not_used(tiny_scene, tmp_path, capsys):
    # the tiny scene's first 8 train images (28 pairs; all 40 made 780 and took 19-52 s)
    src = tmp_path / "src"
    (src / "sparse").mkdir(parents=True)
    shutil.copytree(tiny_scene / "sparse" / "0", src / "sparse" / "0")
    (src / "images").symlink_to(tiny_scene / "images", target_is_directory=True)
    (src / "train.txt").write_text("\n".join(load_scene(tiny_scene).train_names[:8]) + "\n")
    shutil.copyfile(tiny_scene / "test.txt", src / "test.txt")
    scene = load_scene(src)
    prior = compact_map.from_reconstruction(scene.reconstruction, "0123456789abcdef")
    clock = Stopwatch()
    sfm.main(sfm.MapConfig(matcher="exhaustive"), src, out_dir=tmp_path / "m", clock=clock, prior=prior)
    assert "matching" in clock.seconds and load_scene(tmp_path / "m").num_points3D > 30  # 63 measured
    assert _verified_pairs(tmp_path / "m") > 10  # matched (8 train images, exhaustively)
    assert "scene fingerprint differs" in capsys.readouterr().out


def test_an_unreadable_map_names_its_file(tmp_path):
    bad = tmp_path / "map.npz"
    bad.write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(PixvizError, match="unreadable arrays file") as e:
        compact_map.load(bad)
    assert str(bad) in str(e.value)


def test_a_compact_map_is_checked_on_load(tiny_scene, tmp_path):
    scene = load_scene(tiny_scene)
    good = compact_map.from_reconstruction(scene.reconstruction, scene.fingerprint())
    cases = {  # what is broken -> what the error says
        "rows": (dict(rgb_P3=good.rgb_P3[:-1]), "rgb_P3 is uint8 of shape"),
        "dtype": (dict(xyz_P3=good.xyz_P3.astype(np.int64)), "xyz_P3 is int64"),
        "index": (dict(track_point_T=good.track_point_T + good.n_points), "out of range"),
        "nan": (dict(track_uv_T2=np.full_like(good.track_uv_T2, np.nan)), "non-finite"),
    }
    for what, (changes, message) in cases.items():
        path = compact_map.save(dataclasses.replace(good, **changes), tmp_path / f"{what}.npz")
        with pytest.raises(PixvizError, match=message) as e:
            compact_map.load(path)
        assert e.value.path == path, what
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(PixvizError, match="not a compact map"):
        compact_map.load(tmp_path / "other.npz")


def test_an_npz_that_would_decompress_past_the_limit_is_refused_unread(tmp_path, monkeypatch):
    from pixviz.util import arrays

    bomb = tmp_path / "bomb.npz"
    np.savez_compressed(bomb, x=np.zeros(4_000_000, np.uint8))  # 4 MB of zeros in a few KB
    assert bomb.stat().st_size < 50_000
    monkeypatch.setattr(np, "load", lambda *a, **k: pytest.fail("decompressed"))
    with pytest.raises(PixvizError, match="would take 4 MB once decompressed") as e:
        arrays.load_npz(bomb, max_bytes=1_000_000)
    assert e.value.path == bomb


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_the_shipped_default_map_fits_every_train_image_synth_renders(tmp_path):
    """examples/default_map.npz against `pixviz synth`'s default scene: the same posed images (fingerprint), and
    every train image rendered here has SIFT keypoints where the shipped tracks say (at their index, or re-found
    near their position: another CPU moves some by a fraction of a pixel)."""
    from pixviz.runs import defaults
    from pixviz.synth import generate
    from pixviz.synth.config import preset

    conf = preset("default", seed=0)
    generate.write_posed_model(conf, tmp_path)
    scene = load_scene(tmp_path)
    cmap = defaults.shipped_map("default", 0)
    assert cmap is not None and cmap.scene_fingerprint == scene.fingerprint()
    assert defaults.shipped_map("default", 1) is None

    frames = generate.FrameRenderer(conf)
    train = [i for i, (_n, _p, split) in enumerate(frames.items) if split == "train"]
    for index in train:
        frames.write(index, tmp_path)
    db = tmp_path / sfm.DATABASE_NAME
    sfm._write_database(db, sfm._train_reconstruction(scene))
    mconf = sfm.MapConfig(max_num_features=conf.max_num_features)
    ext = pycolmap.FeatureExtractionOptions()
    ext.max_image_size, ext.sift.max_num_features = mconf.max_image_size, mconf.max_num_features
    pycolmap.extract_features(db, tmp_path / "images", image_names=[frames.items[i][0] for i in train],
                              extraction_options=ext, device=pycolmap.Device.cpu)
    assert len(np.unique(cmap.track_image_T)) == len(train) == len(scene.train_names)
    index_T = compact_map.find_keypoints(cmap, sfm.database_keypoints(db))
    at_index = (index_T == cmap.track_point2D_T).mean()
    print(f"shipped map: {100 * at_index:.2f}% of observations at their index, "
          f"{100 * (index_T >= 0).mean():.2f}% found")
    assert (index_T >= 0).mean() >= compact_map.MIN_FOUND
    fit = compact_map.attach(cmap, _posed_with_database_keypoints(scene, sfm.database_keypoints(db)))
    assert fit.ok and fit.n_points >= 0.95 * cmap.n_points


def test_a_database_keypoint_blob_of_the_wrong_size_names_the_database(tiny_scene, tmp_path):
    import sqlite3

    db = tmp_path / sfm.DATABASE_NAME
    shutil.copyfile(tiny_scene / sfm.DATABASE_NAME, db)
    assert len(sfm.database_keypoints(db)) == len(load_scene(tiny_scene).train_names)
    con = sqlite3.connect(db)  # one image's blob cut short (its rows and cols say more)
    (image_id, data), = con.execute("SELECT image_id, data FROM keypoints LIMIT 1").fetchall()
    with con:
        con.execute("UPDATE keypoints SET data = ? WHERE image_id = ?", (data[:-5], image_id))
    con.execute("PRAGMA journal_mode=DELETE")  # out of the WAL into the file (the reader opens it immutable)
    con.close()
    with pytest.raises(PixvizError, match=f"keypoints of image {image_id} are not") as e:
        sfm.database_keypoints(db)
    assert e.value.path == db and "\n" not in str(e.value)
