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
    assert scene.camera(test[0][0]).model.name == "RADIAL"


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


# --- NVM radial distortion and the focal fallback of a Cambridge scene -------------------------------------------
def _nvm_measurement(focal: float, radial: float, R: np.ndarray, center: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Where VisualSFM's NVM camera model puts world points ``X``: pixels from the image centre, written by hand
    from the format's definition, independently of pixviz's camera conversion.

    An NVM camera is ``focal, world-to-camera R, centre C, r``; its one radial coefficient applies to the
    *measured* point m (pixels from the image centre, as the observations are stored), normalized by the focal
    length (VisualSFM/PBA's ``SetNormalizedMeasurementDistortion(r)``, i.e. ``r / f^2`` per pixel^2):

        f * (x/z, y/z) = m * (1 + r * |m|^2 / f^2)      with (x, y, z) = R (X - C)

    So a projection solves, for rho = |m| / f, the cubic  rho * (1 + r * rho^2) = |(x/z, y/z)|  (Newton from
    the undistorted radius); m points the same way as (x/z, y/z). For r > 0 measured points lie closer to the
    centre than the pinhole projection (barrel distortion).
    """
    Xc = (X - center) @ R.T
    n = Xc[:, :2] / Xc[:, 2:3]
    n_abs = np.linalg.norm(n, axis=1)
    rho = n_abs.copy()
    for _ in range(50):
        rho -= (rho * (1 + radial * rho**2) - n_abs) / (1 + 3 * radial * rho**2)
    assert np.abs(rho * (1 + radial * rho**2) - n_abs).max() < 1e-12
    return focal * n * (rho / np.where(n_abs > 0, n_abs, 1))[:, None]


def _write_radial_scene(root, focals, radials, n_test=2, w=160, h=120, nvm_cameras=True):
    """A Cambridge-format scene whose train cameras (in the NVM) have ``focals``/``radials``; the observations
    are the NVM model's measurements of points spread up to ``0.6`` from the axis (normalized)."""
    rng = np.random.default_rng(3)
    train, test, cams, obs = [], [], [], {}
    poses = [Pose.look_at([0.3 * k - 0.3, 0.1 * k, 0], [0, 0, 10], up=(0, -1, 0)) for k in range(len(focals))]
    # points: rays of the first camera within 0.6 of its axis (normalized), at depths 8..12
    n = rng.uniform(-0.42, 0.42, (60, 2))
    d = rng.uniform(8, 12, 60)
    X = poses[0].inverse().transform(np.column_stack([n * d[:, None], d]))
    for k, (pose, f, r) in enumerate(zip(poses, focals, radials)):
        name = f"seq1/frame{k:05d}.png"
        train.append((name, pose))
        cams.append(nvm.NvmCamera(name.replace(".png", ".jpg"), f, pose, r))
        obs[k] = _nvm_measurement(f, r, pose.R, pose.center, X)
    for k in range(n_test):
        test.append((f"seq2/frame{k:05d}.png", Pose.look_at([0.2 * k, -0.1, 0.5], [0, 0, 10], up=(0, -1, 0))))
    for name, _ in train + test:
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        write_image(root / name, np.zeros((h, w, 3), np.uint8))
    points = [nvm.NvmPoint(X[i], np.array([1, 2, 3], np.uint8),
                           [(k, i, obs[k][i, 0], obs[k][i, 1]) for k in range(len(focals))]) for i in range(len(X))]
    if nvm_cameras:
        nvm.write_nvm(root / "reconstruction.nvm", nvm.NvmModel(cams, points))
    cambridge.write_pose_list(root / "dataset_train.txt", train)
    cambridge.write_pose_list(root / "dataset_test.txt", test)
    return X, train, test, obs


def test_nvm_radial_projects_as_the_nvm_model(tmp_path):
    """The scene's camera for an NVM camera with r != 0 puts points where the NVM model (written by hand above)
    measures them, to the first order of the distortion: a wrong sign, a forgotten coefficient or a coefficient
    in the wrong units leaves (at least) the whole distortion displacement, up to 1.5-2.3 px here, as error."""
    real = nvm.read_nvm(FORMATS / "nvm" / "aachen_cvpr2018_db.nvm").cameras
    # The real cameras' r (0.079-0.086, focal 1084-1557 px on 1600 px images): the same field of view at 160 px.
    w, h = 160, 120
    focals = [c.focal * w / 1600 for c in real]
    radials = [c.radial for c in real]
    X, train, _, obs = _write_radial_scene(tmp_path, focals, radials, w=w, h=h)
    scene = load_scene(tmp_path)
    for k, (name, pose) in enumerate(train):
        cam = scene.camera(name)
        assert cam.model.name == "RADIAL" and (cam.width, cam.height) == (w, h)
        np.testing.assert_allclose(cam.params, [focals[k], w / 2, h / 2, -radials[k], 3 * radials[k] ** 2])
        nvm_px = obs[k] + [w / 2, h / 2]  # the NVM model's measurement as a COLMAP pixel
        uv, xyz, _ = scene.observations(name)
        np.testing.assert_allclose(uv, nvm_px, atol=1e-5)  # observations kept as measured (distorted)
        code_px, depth = project(cam, scene.pose(name), xyz)
        assert (depth > 0).all()
        Xc = pose.transform(xyz)
        pinhole_px = focals[k] * Xc[:, :2] / Xc[:, 2:3] + [w / 2, h / 2]
        displacement = np.linalg.norm(nvm_px - pinhole_px, axis=1)
        error = np.linalg.norm(code_px - nvm_px, axis=1)
        assert displacement.max() > 1.0  # the distortion matters at this size
        big = displacement > 0.05
        assert big.sum() > 20
        # second order (k1 = -r, k2 = 3 r^2): error / displacement is about 12 r^2 |n|^4 (0.01 at |n| = 0.6; the
        # first order alone left 3 r |n|^2, 0.09); a wrong sign gives 2, no distortion 1
        assert (error[big] / displacement[big]).max() < 0.03, (error / np.maximum(displacement, 1e-12)).max()
        # and the other way: a measured pixel undistorts onto the ray of its 3D point
        ray = np.asarray(cam.cam_from_img(np.ascontiguousarray(nvm_px)))
        ideal = Xc[:, :2] / Xc[:, 2:3]
        assert (np.linalg.norm(ray - ideal, axis=1)[big] * focals[k] / displacement[big]).max() < 0.03


def test_cambridge_focal_fallback(tmp_path):
    """Test images are not in the NVM: they get the train cameras' median focal and no distortion; with no NVM
    at all, a 60-degree horizontal field of view."""
    w, h = 160, 120
    _, train, test, _ = _write_radial_scene(tmp_path, [100.0, 130.0, 170.0], [0.05, 0.06, 0.07], w=w, h=h)
    scene = load_scene(tmp_path)
    assert [scene.camera(n).params[0] for n, _ in train] == pytest.approx([100.0, 130.0, 170.0])
    for name, _ in test:
        cam = scene.camera(name)
        np.testing.assert_allclose(cam.params, [130.0, w / 2, h / 2, 0.0, 0.0])  # the median of 100, 130, 170
        # a pinhole camera: a point 1 unit right of the axis at depth 130 lands 1 px right of the centre
        assert np.allclose(cam.img_from_cam(np.array([[1.0, -2.0, 130.0]])), [[w / 2 + 1, h / 2 - 2]])

    bare = tmp_path / "no_nvm"
    bare.mkdir()
    _write_radial_scene(bare, [100.0], [0.0], w=w, h=h, nvm_cameras=False)
    scene = load_scene(bare)
    assert scene.num_points3D == 0
    for name in scene.names:
        cam = scene.camera(name)
        f = cam.params[0]
        assert np.degrees(2 * np.arctan(w / 2 / f)) == pytest.approx(60.0)  # horizontal field of view
        assert cam.params[3] == 0.0 and cam.params[4] == 0.0


@pytest.mark.parametrize("focal,match", [("0", "focal length 0.0 is not positive"),
                                         ("-1084.59", "focal length -1084.59 is not positive"),
                                         ("nan", "non-finite value"), ("f", "non-numeric value"),
                                         (None, "camera line needs 11 fields")])
def test_nvm_bad_or_missing_focal_names_the_line(tmp_path, focal, match):
    lines = (FORMATS / "nvm" / "aachen_cvpr2018_db.nvm").read_text().splitlines()
    fields = lines[4].split()  # the second camera, line 5
    if focal is None:
        del fields[1]
    else:
        fields[1] = focal
    lines[4] = " ".join(fields)
    bad = tmp_path / "bad.nvm"
    bad.write_text("\n".join(lines) + "\n")
    with pytest.raises(PixvizError, match=match) as e:
        nvm.read_nvm(bad)
    assert e.value.line == 5 and e.value.path == bad


@pytest.mark.parametrize("bad", ["../../secret.png", "/etc/passwd", "sub/../../x.png", "C:/x.png"])
def test_image_names_that_leave_the_image_folder_are_refused(tmp_path, bad):
    """A name is joined to the scene's image folder: absolute ones and ``..`` would read (and the viewer serve)
    files outside it."""
    _temple_copy(tmp_path)
    lines = (tmp_path / "images.txt").read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if line.endswith("templeR0002.png"))
    lines[k] = lines[k].replace("templeR0002.png", bad)
    (tmp_path / "images.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(PixvizError, match="not a path inside the scene's image folder") as e:
        load_scene(tmp_path)
    assert e.value.path == tmp_path / "images.txt" and e.value.line == k + 1
    # a Cambridge pose list: the same, at its line (a Windows path keeps its last two parts, which must stay inside)
    rows = (LISTS / "ShopFacade" / "dataset_test.txt").read_text().splitlines()[:6]
    rows[4] = "seq1/../../frame.png " + rows[4].split(" ", 1)[1]
    (tmp_path / "dataset_test.txt").write_text("\n".join(rows) + "\n")
    with pytest.raises(PixvizError, match="not a path inside") as e:
        cambridge.read_pose_list(tmp_path / "dataset_test.txt")
    assert e.value.line == 5
    rows[4] = "D:/data/../frame.png " + rows[4].split(" ", 1)[1]
    (tmp_path / "dataset_test.txt").write_text("\n".join(rows) + "\n")
    with pytest.raises(PixvizError, match="not a path inside"):
        cambridge.read_pose_list(tmp_path / "dataset_test.txt")
