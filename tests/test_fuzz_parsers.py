"""Parsers under fuzzing: every input either loads or raises PixvizError naming the file (and line).

Inputs are real files mutated by hypothesis (lines dropped, duplicated, swapped, fields deleted, replaced with
junk, bytes flipped) plus generated text. Sizes are bounded; no other exception type may escape.
"""

import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pixviz.data.formats import cambridge, nvm, splits
from pixviz.data.scene import load_scene
from pixviz.util.errors import PixvizError

from .helpers import FORMATS, TEMPLE

FUZZ = settings(max_examples=int(__import__("os").environ.get("PIXVIZ_FUZZ_EXAMPLES", "150")), deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
                derandomize=True)

JUNK = st.sampled_from(["", "x", "nan", "inf", "-1", "1e309", "0", "99999999999999999999", "1.5", "\t", "é", "#",
                        "NVM_V3", "PINHOLE", "-0", "1e-320", " ", "0x10"])


@st.composite
def mutated(draw, lines: list[str], max_ops: int = 4):
    out = list(lines)
    for _ in range(draw(st.integers(1, max_ops))):
        if not out:
            out.append(draw(JUNK))
            continue
        i = draw(st.integers(0, len(out) - 1))
        op = draw(st.sampled_from(["drop", "dup", "swap", "field_drop", "field_junk", "field_add", "truncate"]))
        fields = out[i].split(" ")
        if op == "drop":
            del out[i]
        elif op == "dup":
            out.insert(i, out[i])
        elif op == "swap":
            j = draw(st.integers(0, len(out) - 1))
            out[i], out[j] = out[j], out[i]
        elif op == "field_drop" and len(fields) > 1:
            del fields[draw(st.integers(0, len(fields) - 1))]
            out[i] = " ".join(fields)
        elif op == "field_junk":
            fields[draw(st.integers(0, len(fields) - 1))] = draw(JUNK)
            out[i] = " ".join(fields)
        elif op == "field_add":
            fields.insert(draw(st.integers(0, len(fields))), draw(JUNK))
            out[i] = " ".join(fields)
        elif op == "truncate":
            out[i] = out[i][: draw(st.integers(0, max(0, len(out[i]) - 1)))]
    return "\n".join(out) + draw(st.sampled_from(["", "\n"]))


def check_error(e: PixvizError, path: Path):
    """The error names the mutated file (or, for a split problem, a file beside it) and fits on one line."""
    assert e.path is not None and e.path.parent == path.parent, (str(e), path)
    assert "\n" not in str(e)


CAMBRIDGE_LINES = (FORMATS / "cambridge_pose_lists" / "ShopFacade" / "dataset_test.txt").read_text().splitlines()[:12]
NVM_LINES = (FORMATS / "nvm" / "aachen_cvpr2018_db.nvm").read_text().splitlines()


def _both_outcomes(fuzz) -> None:
    """Run a fuzzer whose examples return "loads" or "error"; over them, both outcomes must occur."""
    outcomes = {"loads": 0, "error": 0}
    fuzz(outcomes)
    assert outcomes["loads"] > 0 and outcomes["error"] > 0, outcomes


def test_fuzz_cambridge_pose_list(tmp_path):
    @FUZZ
    @given(text=mutated(CAMBRIDGE_LINES))
    def fuzz(outcomes, text):
        path = tmp_path / "dataset_test.txt"
        path.write_text(text)
        try:
            poses = cambridge.read_pose_list(path)
        except PixvizError as e:
            check_error(e, path)
            assert e.line is not None or "not a text file" in str(e) or "not found" in str(e)
            outcomes["error"] += 1
        else:  # what loads is a pose per data line: a name and a rigid transform with finite numbers
            for name, pose in poses:
                R = pose.matrix[:3, :3]
                assert name and np.isfinite(pose.matrix).all() and np.allclose(R @ R.T, np.eye(3), atol=1e-6)
            outcomes["loads"] += 1

    _both_outcomes(lambda outcomes: fuzz(outcomes))


def test_fuzz_nvm(tmp_path):
    @FUZZ
    @given(text=mutated(NVM_LINES, max_ops=3))
    def fuzz(outcomes, text):
        path = tmp_path / "model.nvm"
        path.write_text(text)
        try:
            model = nvm.read_nvm(path)
        except PixvizError as e:
            check_error(e, path)
            assert e.line is not None
            outcomes["error"] += 1
        else:  # every observation names a camera of the model, every number is finite
            assert model.cameras
            assert all(0 <= i < len(model.cameras) for p in model.points for i, *_ in p.observations)
            assert all(np.isfinite(p.xyz).all() for p in model.points)
            outcomes["loads"] += 1

    _both_outcomes(lambda outcomes: fuzz(outcomes))


@FUZZ
@given(data=st.binary(max_size=300))
def test_fuzz_binary_garbage(tmp_path, data):
    for name, reader in (("a.nvm", nvm.read_nvm), ("dataset_train.txt", cambridge.read_pose_list),
                         ("train.txt", splits.read_split)):
        path = tmp_path / name
        path.write_bytes(data)
        try:
            reader(path)
        except PixvizError as e:
            check_error(e, path)


@pytest.mark.parametrize("which", ["cameras.txt", "images.txt", "train.txt"])
def test_fuzz_colmap_text_model_and_split(tmp_path_factory, which):
    """The whole file mutated (images.txt too: cut short, its images would no longer hold train.txt's names and
    nothing could load); over the examples, both outcomes must occur: loads, and a clean one-line error."""
    lines = (TEMPLE / which).read_text().splitlines()
    outcomes = {"loads": 0, "error": 0}

    @FUZZ
    @given(data=st.data())
    def fuzz(data):
        root = tmp_path_factory.mktemp("colmap")
        for f in ("cameras.txt", "images.txt", "points3D.txt", "train.txt", "test.txt"):
            shutil.copyfile(TEMPLE / f, root / f)
        (root / which).write_text(data.draw(mutated(lines)))
        try:
            scene = load_scene(root)
        except PixvizError as e:
            check_error(e, root / which)
            assert e.line is not None or "not a text file" in str(e), str(e)
            outcomes["error"] += 1
        else:
            assert len(scene.names) > 0 and scene.train_names
            outcomes["loads"] += 1

    fuzz()
    assert outcomes["loads"] > 0 and outcomes["error"] > 0, outcomes


@pytest.fixture(scope="module")
def model_with_points(tmp_path_factory):
    """A text model with 3D points and tracks (templeRing's cameras and poses, 30 points seen by 3 images)."""
    import numpy as np
    import pycolmap

    from pixviz.data.formats.colmap import write_model
    from pixviz.data.geometry import project
    from pixviz.data.scene import build_reconstruction

    scene = load_scene(TEMPLE)
    names = scene.names[:3]
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.03, 0.03, (30, 3))
    cams = {1: pycolmap.Camera(model="PINHOLE", width=640, height=480, params=np.asarray(scene.camera(names[0]).params))}
    imgs = [(k + 1, n, 1, scene.pose(n)) for k, n in enumerate(names)]
    kps = {k + 1: project(cams[1], scene.pose(n), X)[0] for k, n in enumerate(names)}
    rec = build_reconstruction(cams, imgs, keypoints=kps)
    for i in range(len(X)):
        rec.add_point3D(X[i], pycolmap.Track([pycolmap.TrackElement(k + 1, i) for k in range(3)]))
    root = tmp_path_factory.mktemp("with_points")
    write_model(rec, root)
    assert load_scene(root).num_points3D == 30
    return root


@pytest.mark.parametrize("which", ["points3D.txt", "images.txt"])
def test_fuzz_colmap_points_and_tracks(tmp_path_factory, model_with_points, which):
    @FUZZ
    @given(data=st.data())
    def fuzz(outcomes, data):
        root = tmp_path_factory.mktemp("pts")
        for f in ("cameras.txt", "images.txt", "points3D.txt"):
            shutil.copyfile(model_with_points / f, root / f)
        text = data.draw(mutated((model_with_points / which).read_text().splitlines()))
        (root / which).write_text(text)
        try:
            scene = load_scene(root)
        except PixvizError as e:
            check_error(e, root / which)
            assert e.line is not None, str(e)
            outcomes["error"] += 1
        else:  # every track element names an image of the model and a keypoint it has
            rec = scene.reconstruction
            for point in rec.points3D.values():
                for el in point.track.elements:
                    assert el.image_id in rec.images and el.point2D_idx < len(rec.images[el.image_id].points2D)
            outcomes["loads"] += 1

    _both_outcomes(lambda outcomes: fuzz(outcomes))


def test_fuzz_colmap_binary_model(tmp_path_factory, model_with_points):
    """A binary model with counts, bytes or lengths corrupted: loads or a one-line error naming the file; never a
    hang (pycolmap trusted a count of 2**40 and allocated for it) or a crash."""
    import pycolmap

    from pixviz.data.formats.colmap import read_model

    base = tmp_path_factory.mktemp("bin_base")
    pycolmap.Reconstruction(model_with_points).write_binary(base)
    files = sorted(p.name for p in base.glob("*.bin"))

    @FUZZ
    @given(which=st.sampled_from(files), op=st.sampled_from(["count", "flip", "cut"]), data=st.data())
    def fuzz(outcomes, which, op, data):
        root = tmp_path_factory.mktemp("bin")
        for f in files:
            shutil.copyfile(base / f, root / f)
        raw = bytearray((base / which).read_bytes())
        if op == "count":
            raw[:8] = data.draw(st.sampled_from([0, 1, 29, 31, 2**31, 2**40, 2**64 - 1])).to_bytes(8, "little")
        elif op == "flip":
            for _ in range(data.draw(st.integers(1, 4))):
                raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
        else:
            raw = raw[:data.draw(st.integers(0, len(raw) - 1))]
        (root / which).write_bytes(bytes(raw))
        try:
            rec = read_model(root)
        except PixvizError as e:
            assert e.path in (root, root / e.path.name) and "\n" not in str(e), str(e)  # the file, or the folder
            outcomes["error"] += 1
        else:
            for point in rec.points3D.values():
                for el in point.track.elements:
                    assert el.image_id in rec.images and el.point2D_idx < len(rec.images[el.image_id].points2D)
            outcomes["loads"] += 1

    _both_outcomes(lambda outcomes: fuzz(outcomes))
    cut = tmp_path_factory.mktemp("bin_huge")
    for f in files:
        shutil.copyfile(base / f, cut / f)
    raw = bytearray((base / "points3D.bin").read_bytes())
    raw[:8] = (2**40).to_bytes(8, "little")
    (cut / "points3D.bin").write_bytes(bytes(raw))
    with pytest.raises(PixvizError, match="1099511627776 points cannot fit in the file") as e:
        read_model(cut)
    assert e.value.path == cut / "points3D.bin"
