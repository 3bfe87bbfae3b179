"""The checkpoint shipped in examples/ (the project's own `cpu` training on the default synthetic scene) still
loads, fits the scene `pixviz demo` generates, and localizes (gives results) through the normal path."""

from pathlib import Path

import numpy as np
import pytest

from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.localizer import localize_prediction
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import Scene, build_reconstruction
from pixviz.runs.defaults import SHIPPED

CKPT = SHIPPED["default"]
pytestmark = pytest.mark.skipif(not CKPT.is_file(), reason=f"no shipped checkpoint at {CKPT}")


def default_scene_without_rendering() -> Scene:
    """The default preset's cameras and poses, exactly as `pixviz synth` writes them, without the images."""
    from pixviz.synth.cameras import make_camera, sequences
    from pixviz.synth.config import preset

    conf = preset("default")
    seqs = sequences(conf)
    items = [(name, pose, seq.split) for seq in seqs for name, pose in zip(seq.image_names(), seq.poses)]
    rec = build_reconstruction({1: make_camera(conf)}, [(i, n, 1, p) for i, (n, p, _) in enumerate(items, start=1)])
    return Scene(Path("/nonexistent"), rec, Path("/nonexistent"), sorted(n for n, _, s in items if s == "train"),
                 sorted(n for n, _, s in items if s == "test"))


def test_shipped_checkpoint_fits_the_default_scene():
    model, meta = load_checkpoint(CKPT, scene=default_scene_without_rendering())  # fingerprint check inside
    assert meta["finished"] and meta["net_config"]["name"] == "cpu" and meta.get("optimizer") is None
    assert CKPT.stat().st_size < 12e6


def test_shipped_checkpoint_localizes(tiny_scene):
    from pixviz.core.inference import predict
    from pixviz.data.scene import load_scene

    model, _ = load_checkpoint(CKPT)
    scene = load_scene(tiny_scene)
    name = scene.test_names[0]
    pred = predict(model, scene.load_rgb(name))
    assert np.isfinite(pred.coords_hw3).all() and 0 <= pred.heatmap_hw.min() and pred.heatmap_hw.max() <= 1
    res = localize_prediction(pred, scene.camera(name), SelectConfig(strategy="dense"), PnPConfig(), name=name)
    assert res.status == "ok" or res.status.startswith("failed: ")
    assert res.n_keypoints == pred.heatmap_hw.size
