"""Bad images in a scene folder: each is a failed result with its reason; the rest of the split is localized."""

import shutil

import cv2
import numpy as np

from pixviz.core.localizer import Localizer
from pixviz.core.network import build_model
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import load_scene
from pixviz.runs.localize_split import localize_all


def test_bad_images_fail_one_by_one(tiny_scene, tmp_path):
    root = tmp_path / "scene"
    shutil.copytree(tiny_scene, root, symlinks=True)
    scene = load_scene(root)
    names = scene.test_names[:6]
    truncated, empty, wrong_ext, gray, deep, missing = (scene.image_path(n) for n in names)
    data = truncated.read_bytes()
    truncated.write_bytes(data[: len(data) // 3])
    empty.write_bytes(b"")
    wrong_ext.write_bytes(b"GIF89a not really an image")
    img = cv2.imread(str(gray))
    cv2.imwrite(str(gray), cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))  # grayscale: readable
    cv2.imwrite(str(deep), (cv2.imread(str(deep)).astype(np.uint16) * 257))  # 16-bit: readable
    missing.unlink()

    loc = Localizer(scene, build_model("tiny").eval())
    results = {r.name: r for r in localize_all(loc, scene.test_names, SelectConfig(strategy="dense"), PnPConfig())}
    assert len(results) == len(scene.test_names)  # the run went on past every bad image
    for n, why in zip(names, ["truncated", "empty", "truncated", None, None, "not found"]):
        r = results[n]
        if why is None:
            assert not r.status.startswith("failed: unreadable"), r.status
            assert r.n_keypoints > 0
        else:
            assert r.status.startswith("failed: unreadable image") and why in r.status, r.status
            assert r.to_json()["t_err"] is None
    assert all(not r.status.startswith("failed: unreadable") for n, r in results.items() if n not in names)


def test_huge_image_is_refused_from_its_header(tmp_path, monkeypatch):
    import cv2
    import pytest
    from PIL import Image

    from pixviz.data import images
    from pixviz.data.images import MAX_PIXELS, ImageReadError, read_rgb

    path = tmp_path / "huge.png"
    Image.new("L", (12_000, MAX_PIXELS // 12_000 + 10)).save(path)  # tiny on disk, > MAX_PIXELS decoded
    decoded, real_imdecode = [], cv2.imdecode
    monkeypatch.setattr(images.cv2, "imdecode", lambda *a: decoded.append(a) or real_imdecode(*a))
    with pytest.raises(ImageReadError, match="too large"):
        read_rgb(path)
    assert decoded == []  # refused from the header: never decoded (the check after decoding would also say so)


def test_depth_and_class_maps_are_checked_on_load(tiny_scene, tmp_path):
    import pytest

    from pixviz.util.errors import PixvizError

    root = tmp_path / "scene"
    shutil.copytree(tiny_scene, root, symlinks=True)
    scene = load_scene(root)
    a, b, c, d = scene.test_names[:4]
    H, W = scene.depth(a).shape
    assert scene.semantics(a).shape == (H, W)
    depth = lambda n: (scene.depth_dir / n).with_suffix(".npy")  # noqa: E731
    np.save(depth(a), np.zeros((H // 2, W), np.float32))  # another size
    np.save(depth(b), np.zeros((H, W), np.int64))  # not a float map
    np.save(depth(c), np.array([{"x": 1}], dtype=object), allow_pickle=True)  # a pickle
    depth(d).write_bytes(b"\x93NUMPY garbage")
    for name, message in ((a, "of shape"), (b, "int64"), (c, "unreadable depth map"), (d, "unreadable depth map")):
        with pytest.raises(PixvizError, match=message) as e:
            scene.depth(name)
        assert e.value.path == depth(name) and "\n" not in str(e.value)
    sem = (scene.semantics_dir / a).with_suffix(".png")
    sem.unlink()  # (a link into the shared scene: replaced, not written through)
    cv2.imwrite(str(sem), np.zeros((H, W + 8), np.uint8))
    with pytest.raises(PixvizError, match="the class map is uint8 of shape") as e:
        scene.semantics(a)
    assert e.value.path == sem
