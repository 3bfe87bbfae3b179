"""Mapping without poses: `pixviz frames` from a video, `pixviz map --sfm` with pycolmap, the split after mapping."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pycolmap
import pytest

from pixviz.data.geometry import pose_error, umeyama
from pixviz.data.scene import load_scene

from .helpers import TEMPLE, run_cli

# Every other view of the ring (24 of 47; 28 s against 79 s for all 47, which the README's figures are of): the
# whole ring, 15 deg apart. 16 consecutive views registered only 7 (incremental) or 12 + 4 (global).
N_TEMPLE = 24


@pytest.fixture(scope="module")
def temple_unposed(tmp_path_factory):
    """templeRing's images (every other one) and nothing else (no poses, no intrinsics), mapped by `--sfm
    incremental` with exhaustive matching (sequential matching, overlap 10, registered only 33 of 47: the ring does
    not close)."""
    root = tmp_path_factory.mktemp("temple_unposed")
    (root / "images").mkdir()
    names = sorted(p.name for p in (TEMPLE / "images").iterdir())[::2]
    assert len(names) == N_TEMPLE
    for n in names:
        shutil.copyfile(TEMPLE / "images" / n, root / "images" / n)
    proc = run_cli("map", root, "--test-every", "4", check=True)  # images only: --sfm incremental by itself
    return root, names, proc


def test_temple_without_poses_maps_and_aligns_to_the_real_poses(temple_unposed):
    root, names, proc = temple_unposed
    assert "has images and no poses: structure from motion (--sfm incremental)" in proc.stdout
    assert "map --sfm incremental:" in proc.stdout and "images registered" in proc.stdout
    scene = load_scene(root)
    registered = sorted(scene.names)
    assert len(registered) >= N_TEMPLE - 1
    # the split came after mapping: every 4th registered image is a test image, and makes no points
    assert scene.test_names == registered[3::4] and not set(scene.test_names) & set(scene.train_names)
    for name in scene.test_names:
        assert len(scene.observations(name)[0]) == 0
    assert scene.num_points3D > 1000 and scene.points["track_length"].min() >= 2
    # camera centres against the real GT after a similarity (Umeyama)
    gt = load_scene(TEMPLE)
    est_c, gt_c = scene.centers(registered), gt.centers(registered)
    s, R, t = umeyama(est_c, gt_c)
    aligned = s * est_c @ R.T + t
    extent = np.linalg.norm(gt_c.max(0) - gt_c.min(0))
    pos_err = np.linalg.norm(aligned - gt_c, axis=1) / extent
    assert np.median(pos_err) < 0.005, np.median(pos_err)  # measured 0.07% (all 47, exhaustive matching)
    rot_err = []
    for n in registered:
        R_est = scene.pose(n).R @ R.T  # world_gt -> world_est -> camera
        rot_err.append(np.degrees(np.arccos(np.clip((np.trace(R_est @ gt.pose(n).R.T) - 1) / 2, -1, 1))))
    # measured 0.78 deg: mostly calibration, the GT's principal point (302, 247) is 18 and 7 px from the image
    # centre SIMPLE_RADIAL assumes, 0.68 and 0.26 deg at f = 1520 px
    assert np.median(rot_err) < 1.5, np.median(rot_err)
    # its database has every image's features (the sift strategy's map reads the train images')
    assert (root / "database.db").is_file()


def test_a_mapped_scene_refuses_a_second_sfm_and_too_few_images_say_so(temple_unposed, tmp_path):
    root, _names, _ = temple_unposed
    proc = run_cli("map", root, "--sfm", "global")
    assert proc.returncode == 2 and "has a model already" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    few = tmp_path / "few"
    (few / "images").mkdir(parents=True)
    for n in sorted(p.name for p in (TEMPLE / "images").iterdir())[:2]:
        shutil.copyfile(TEMPLE / "images" / n, few / "images" / n)
    proc = run_cli("map", few, "--sfm", "incremental")
    assert proc.returncode == 2 and "at least 3 images, found 2" in proc.stderr and str(few / "images") in proc.stderr
    assert not (few / "sparse").exists()


def _write_video(path, frames_bgr, fps=10.0):
    h, w = frames_bgr[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert out.isOpened()
    for f in frames_bgr:
        out.write(f)
    out.release()


@pytest.mark.slow
def test_a_video_of_the_default_scenes_test_walk_goes_through_frames_map_train_localize(tmp_path):
    """The default synthetic scene's first test walk (25 frames, 0.8 m apart, 640 x 480; one frame blurred on
    purpose) rendered as `pixviz synth` renders it and written as a video -> frames -> map --sfm (sequential
    matching) -> train --config tiny -> localize, and the sift strategy on the map made without poses."""
    from pixviz.synth.config import preset
    from pixviz.synth.generate import FrameRenderer

    frames = FrameRenderer(preset("default"))
    walk = [i for i, (_name, _pose, split) in enumerate(frames.items) if split == "test"][:25]
    bgr = [np.ascontiguousarray(frames.render(i)[0].rgb[:, :, ::-1]) for i in walk]
    bgr[7] = cv2.GaussianBlur(bgr[7], (0, 0), 4.0)
    video = tmp_path / "walk.avi"
    _write_video(video, bgr)
    out = tmp_path / "scene"
    proc = run_cli("frames", video, "--out", out, "--every", "1", check=True)
    written = sorted(p.name for p in (out / "images").iterdir())
    assert len(written) == 24 and "frame00007.jpg" not in written and "1 of 25 dropped as blurred" in proc.stdout
    # every other frame (1.6 m apart) registered only 6 of 13
    run_cli("map", out, "--sfm", "incremental", "--matcher", "sequential", "--test-every", "4", check=True)
    mapped = load_scene(out)
    assert len(mapped.names) >= 22 and len(mapped.test_names) >= 5  # measured: 24 of 24 registered
    ckpt = tmp_path / "tiny.pt"
    # the tiny config, shortened: the path is under test here, not the network's accuracy (test_training's)
    run_cli("train", out, "--out", ckpt, "--config", "tiny", "--iters-3d", "30", "--iters-joint", "20", check=True,
            timeout=900)
    run_cli("localize", out, ckpt, "--out", tmp_path / "res", check=True)
    rows = [json.loads(line) for line in (tmp_path / "res" / "results.jsonl").read_text().splitlines()]
    assert sorted(r["name"] for r in rows) == sorted(mapped.test_names)
    # the sift strategy localizes the test frames against the map made without poses
    from pixviz.core.localizer import Localizer
    from pixviz.core.pnp import PnPConfig
    from pixviz.core.selection import SelectConfig

    loc = Localizer(mapped, model=None)
    results = [loc.localize(n, SelectConfig(strategy="sift"), PnPConfig()) for n in mapped.test_names]
    errs = [pose_error(r.pose, r.gt_pose)[0] for r in results if r.ok]
    assert len(errs) >= len(results) - 1 and np.median(errs) < 0.02 * mapped.extent(), (errs, mapped.extent())


def test_cameras_are_shared_by_size_and_exif_and_across_extraction_calls(tmp_path):
    """One camera per (size, EXIF make/model/focal) group: photos of two phones get two, a video's frames one; a
    group longer than one pycolmap call (8 images) still shares its camera."""
    import sqlite3

    from PIL import Image

    from pixviz.data.reconstruct import _extract, camera_groups

    def save(name, size=(64, 48), model=None, focal=None):
        exif = Image.Exif()
        if model:
            exif[272] = model
            exif.get_ifd(0x8769)[37386] = focal
        Image.new("RGB", size, (90, 90, 90)).save(tmp_path / name, exif=exif)

    save("a1.jpg", model="Pixel 7", focal=6.8)
    save("a2.jpg", model="Pixel 7", focal=6.8)
    save("b1.jpg", model="iPhone 13", focal=5.1)
    save("a_zoomed.jpg", model="Pixel 7", focal=20.0)
    save("frame.jpg")
    save("other_size.jpg", size=(48, 64))
    groups = camera_groups(tmp_path, sorted(p.name for p in tmp_path.iterdir()))
    assert sorted(map(sorted, groups)) == [["a1.jpg", "a2.jpg"], ["a_zoomed.jpg"], ["b1.jpg"], ["frame.jpg"],
                                           ["other_size.jpg"]]
    names = sorted(p.name for p in (TEMPLE / "images").iterdir())[:11]
    assert camera_groups(TEMPLE / "images", names) == [names]
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads, ext.sift.max_num_features = 2, 500
    db = tmp_path / "database.db"
    _extract(db, TEMPLE / "images", [names[:10], names[10:]], ext)
    con = sqlite3.connect(db)
    cams = dict(con.execute("SELECT name, camera_id FROM images").fetchall())
    con.close()
    assert len(cams) == 11 and len({cams[n] for n in names[:10]}) == 1 and cams[names[10]] != cams[names[0]]
