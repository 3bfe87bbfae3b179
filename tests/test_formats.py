"""Readers of the scene formats: real Cambridge pose lists and NVM, COLMAP templeRing, a written Cambridge scene."""

import numpy as np
import pycolmap
import pytest

from pixviz.data.formats import cambridge, colmap, nvm
from pixviz.data.geometry import Pose, project, quat_to_rotmat
from pixviz.data.images import write_image
from pixviz.data.scene import load_scene
from pixviz.util.errors import PixvizError

from .helpers import FORMATS, TEMPLE, run_cli

LISTS = FORMATS / "cambridge_pose_lists"


@pytest.mark.parametrize("scene,n_train,n_test", [("ShopFacade", 231, 103), ("KingsCollege", 1220, 343),
                                                  ("OldHospital", 895, 182)])
def test_cambridge_real_pose_lists(scene, n_train, n_test):
    train = cambridge.read_pose_list(LISTS / scene / "dataset_train.txt")
    test = cambridge.read_pose_list(LISTS / scene / "dataset_test.txt")
    assert (len(train), len(test)) == (n_train, n_test)
    names = [n for n, _ in train + test]
    assert all(n.startswith("seq") and n.count("/") == 1 and n.endswith(".png") for n in names)  # prefix dropped
    assert not {n.split("/")[0] for n, _ in train} & {n.split("/")[0] for n, _ in test}  # disjoint sequences


def test_cambridge_pose_convention():
    # First ShopFacade train line: XYZ is the camera centre, WPQR the world-to-camera rotation.
    name, pose = cambridge.read_pose_list(LISTS / "ShopFacade" / "dataset_train.txt")[0]
    assert name == "seq2/frame00008.png"
    np.testing.assert_allclose(pose.center, [237.180100, -1.869335, 204.433200], atol=1e-9)
    np.testing.assert_allclose(pose.R, quat_to_rotmat([0.924292, 0.014015, -0.380247, -0.029988]), atol=1e-6)


def test_cambridge_negative_w_is_the_same_rotation():
    poses = cambridge.read_pose_list(LISTS / "KingsCollege" / "dataset_train.txt")
    assert all(p.qvec[0] >= 0 and abs(np.linalg.det(p.R) - 1) < 1e-9 for _, p in poses)


def test_cambridge_malformed_line_names_file_and_line(tmp_path):
    lines = (LISTS / "ShopFacade" / "dataset_test.txt").read_text().splitlines()[:10]
    lines[6] = lines[6].rsplit(" ", 1)[0]  # drop a field on line 7
    bad = tmp_path / "dataset_test.txt"
    bad.write_text("\n".join(lines))
    with pytest.raises(PixvizError) as e:
        cambridge.read_pose_list(bad)
    assert e.value.line == 7 and f"{bad}:7:" in str(e.value)
    lines[6] = "seq1/frame00001.png 1 2 3 0.5 x 0.5 0.5"
    bad.write_text("\n".join(lines))
    with pytest.raises(PixvizError, match=":7: non-numeric"):
        cambridge.read_pose_list(bad)


def test_nvm_real_file():
    model = nvm.read_nvm(FORMATS / "nvm" / "aachen_cvpr2018_db.nvm")
    assert [c.name for c in model.cameras] == ["db/1045.jpg", "db/4446.jpg", "db/1135.jpg"]
    c0 = model.cameras[0]
    assert c0.focal == pytest.approx(1084.59) and c0.radial == pytest.approx(0.0810989)
    np.testing.assert_allclose(c0.pose.center, [738.038, -6.17486, -41.8371])
    assert len(model.points) == 5 and [len(p.observations) for p in model.points] == [4, 4, 3, 3, 13]
    assert model.points[0].rgb.tolist() == [64, 57, 51]
    assert model.points[0].observations[0] == (1, 333, 980.898, 247.696)


def test_nvm_malformed_lines(tmp_path):
    text = (FORMATS / "nvm" / "aachen_cvpr2018_db.nvm").read_text().splitlines()
    cases = {
        4: lambda s: s.rsplit(" ", 1)[0],  # a camera line with 10 fields
        9: lambda s: s.replace(" 4 1 333 ", " 5 1 333 "),  # wrong observation count
        10: lambda s: s.replace(" 4 1 13334 ", " 4 7 13334 "),  # observation of a camera that does not exist
    }
    for lineno, mutate in cases.items():
        lines = list(text)
        lines[lineno - 1] = mutate(lines[lineno - 1])
        bad = tmp_path / "bad.nvm"
        bad.write_text("\n".join(lines) + "\n")
        with pytest.raises(PixvizError) as e:
            nvm.read_nvm(bad)
        assert e.value.line == lineno, (lineno, str(e.value))
    (tmp_path / "hdr.nvm").write_text("NVM_V2\n")
    with pytest.raises(PixvizError, match=":1: not an NVM_V3"):
        nvm.read_nvm(tmp_path / "hdr.nvm")


def _write_cambridge_scene(root, rng):
    """A tiny Cambridge-format scene with known 3D points and exact observations."""
    w, h, f = 160, 120, 150.0
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=w, height=h, params=[f, w / 2, h / 2, 0.0])
    X = rng.uniform([-2, -2, 8], [2, 2, 12], size=(40, 3))
    train, test, cams, obs = [], [], [], {}
    for k in range(5):
        pose = Pose.look_at([k * 0.5 - 1, -0.2 * k, 0], [0, 0, 10], up=(0, -1, 0))
        name = f"seq{1 if k < 3 else 2}/frame{k:05d}.png"
        (train if k < 3 else test).append((name, pose))
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        write_image(root / name, np.zeros((h, w, 3), np.uint8))
        if k < 3:
            cams.append(nvm.NvmCamera(name.replace(".png", ".jpg"), f, pose, 0.0))
            uv, _ = project(cam, pose, X)
            obs[k] = uv
    points = [nvm.NvmPoint(X[i], np.array([i, 2 * i, 3 * i], np.uint8),
                           [(k, i, obs[k][i, 0] - w / 2, obs[k][i, 1] - h / 2) for k in range(3)]) for i in range(len(X))]
    nvm.write_nvm(root / "reconstruction.nvm", nvm.NvmModel(cams, points))
    cambridge.write_pose_list(root / "dataset_train.txt", train)
    cambridge.write_pose_list(root / "dataset_test.txt", test)
    return X, train, test


def test_cambridge_scene_round_trip(tmp_path):
    X, train, test = _write_cambridge_scene(tmp_path, np.random.default_rng(0))
    scene = load_scene(tmp_path)
    assert scene.kind == "cambridge"
    assert scene.train_names == sorted(n for n, _ in train) and scene.test_names == sorted(n for n, _ in test)
    assert scene.num_points3D == len(X)
    np.testing.assert_allclose(np.sort(scene.points["xyz"], axis=0), np.sort(X, axis=0), atol=1e-6)
    for name, pose in train:
        assert np.allclose(scene.pose(name).matrix, pose.matrix, atol=1e-6)
        uv, xyz, _ = scene.observations(name)
        assert len(uv) == len(X)
        uv_proj, _ = project(scene.camera(name), scene.pose(name), xyz)
        assert np.abs(uv_proj - uv).max() < 1e-3  # NVM centre-relative coords mapped to COLMAP pixels
    assert all(len(scene.observations(n)[0]) == 0 for n, _ in test)
    assert scene.camera(test[0][0]).model.name == "SIMPLE_RADIAL"


def test_cambridge_scene_missing_image_is_named(tmp_path):
    _, train, _ = _write_cambridge_scene(tmp_path, np.random.default_rng(0))
    (tmp_path / train[0][0]).unlink()
    with pytest.raises(PixvizError, match="image file not found"):
        load_scene(tmp_path)


def test_colmap_templering():
    scene = load_scene(TEMPLE)
    assert scene.kind == "colmap" and len(scene.names) == 47
    assert (len(scene.train_names), len(scene.test_names)) == (36, 11)
    assert "templeR0004.png" in scene.test_names  # every 4th from index 3
    cam = scene.camera("templeR0001.png")
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (640, 480)
    np.testing.assert_allclose(cam.params, [1520.4, 1525.9, 302.32, 246.87])
    np.testing.assert_allclose(scene.pose("templeR0001.png").qvec,
                               [0.08223447706375948, -0.7100531542698233, -0.6977871577708566, 0.0464229613832895])
    assert scene.num_points3D == 0 and scene.load_rgb("templeR0001.png").shape == (480, 640, 3)


def test_colmap_binary_and_sparse_layouts(tmp_path):
    rec = pycolmap.Reconstruction(TEMPLE)
    colmap.write_model(rec, tmp_path / "sparse" / "0", text=False)
    (tmp_path / "images").symlink_to(TEMPLE / "images")
    scene = load_scene(tmp_path)
    assert scene.model_dir == tmp_path / "sparse" / "0" and len(scene.names) == 47
    assert scene.split_source.startswith("every 8th") and len(scene.test_names) == 6


def _temple_copy(tmp_path):
    for f in ("cameras.txt", "images.txt", "points3D.txt"):
        (tmp_path / f).write_text((TEMPLE / f).read_text())
    return tmp_path


@pytest.mark.parametrize("fname,lineno,mutate,match", [
    ("images.txt", 5, lambda s: s.replace(s.split()[2], "abc", 1), "is not a number"),
    ("images.txt", 7, lambda s: " ".join(s.split()[:6]), "image line needs"),
    ("cameras.txt", 4, lambda s: s + " 7", "PINHOLE needs 4 parameters"),
    ("cameras.txt", 4, lambda s: s.replace("PINHOLE", "PINHOL"), "unknown camera model"),
])
def test_colmap_malformed_line_names_file_and_line(tmp_path, fname, lineno, mutate, match):
    _temple_copy(tmp_path)
    lines = (tmp_path / fname).read_text().splitlines()
    lines[lineno - 1] = mutate(lines[lineno - 1])
    (tmp_path / fname).write_text("\n".join(lines) + "\n")
    with pytest.raises(PixvizError, match=match) as e:
        load_scene(tmp_path)
    assert e.value.path == tmp_path / fname and e.value.line == lineno


def test_split_with_unknown_image_names_line(tmp_path):
    _temple_copy(tmp_path)
    (tmp_path / "train.txt").write_text("templeR0001.png\n\nnot_there.png\n")
    with pytest.raises(PixvizError) as e:
        load_scene(tmp_path)
    assert e.value.path == tmp_path / "train.txt" and e.value.line == 3


def test_cli_missing_folder_and_bad_input_exit_2(tmp_path):
    proc = run_cli("info", tmp_path / "nope")
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "scene folder not found" in proc.stderr
    assert "Traceback" not in proc.stderr
    _temple_copy(tmp_path)
    (tmp_path / "images.txt").write_text((tmp_path / "images.txt").read_text().replace("templeR0001.png", "", 1))
    proc = run_cli("info", tmp_path)
    assert proc.returncode == 2 and "images.txt:" in proc.stderr and "Traceback" not in proc.stderr
    assert run_cli("info", tmp_path / "images.txt").returncode == 2


def test_cli_info_json_templering():
    import json

    proc = run_cli("info", TEMPLE, "--json", check=True)
    info = json.loads(proc.stdout)
    assert (info["n_train"], info["n_test"], info["n_points3D"]) == (36, 11, 0)
    assert info["mean_track_length"] == 0.0 and 0.1 < info["extent"] < 10
