"""The checkpoints shipped in examples/ for the default synthetic scene (the `cpu` preset's, on XFeat, which the demo
loads; and `cpu-own`'s, the own encoder's) still load, fit the scene `pixviz demo` generates, and on that scene's
test views predict scene coordinates and localize as well as they were measured to."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from pixviz.core.checkpoint import load_checkpoint, read_checkpoint
from pixviz.core.localizer import localize_prediction
from pixviz.core.pnp import PnPConfig
from pixviz.core.selection import SelectConfig
from pixviz.data.scene import Scene, build_reconstruction
from pixviz.runs.defaults import SHIPPED


@dataclass(frozen=True)
class Shipped:
    """A shipped checkpoint and what it was measured to do on the 4 views below (bounds a little above)."""

    path: Path
    network: str  # net_config's name
    max_mb: float
    coord_m: float  # the pooled median coordinate error on the facades
    t_median_m: float  # dense's and pixselect's median position error
    t_max_m: float  # ... and the worst view's


SHIPPED_CKPTS = [Shipped(SHIPPED["default"], "xfeat", 6.0, 0.4, 1.2, 4.0),
                 Shipped(SHIPPED["default"].with_name("pixselect_default_cpu_own.pt"), "cpu", 12.0, 1.0, 4.0, 8.0)]
CKPTS = [pytest.param(c, id=c.path.stem, marks=pytest.mark.skipif(not c.path.is_file(), reason=f"no {c.path}"))
         for c in SHIPPED_CKPTS]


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


@pytest.mark.skipif(not SHIPPED["default"].is_file(), reason=f"no {SHIPPED['default']}")
def test_the_demo_loads_the_cpu_presets_checkpoint():
    """The demo's checkpoint was made by the `cpu` preset as it is now (its step count the preset's automatic one,
    and the probes that drew docs/mapping_curve.png aside): red when the preset changes and it is not re-made."""
    import dataclasses

    from pixviz.runs.defaults import TRAIN_CONFIG
    from pixviz.train.buffer_mapping import HEAD_STEPS
    from pixviz.train.presets import preset

    made_with = read_checkpoint(SHIPPED["default"])["train_config"]
    assert TRAIN_CONFIG["default"] == "cpu"
    differ = {k for k, v in dataclasses.asdict(preset("cpu")).items() if made_with.get(k) != v}
    assert differ <= {"head_iters", "head_eval_every"}, differ
    # the default scene's buffer asks for more work than the cap
    cost = load_checkpoint(SHIPPED["default"])[0].coord_head.macs_per_row
    assert made_with["head_iters"] == round(HEAD_STEPS[2] / (made_with["head_batch"] * cost))


@pytest.mark.parametrize("ckpt", CKPTS)
def test_shipped_checkpoint_fits_the_default_scene(ckpt):
    model, meta = load_checkpoint(ckpt.path, scene=default_scene_without_rendering())  # fingerprint checks inside
    assert meta["finished"] and meta["net_config"]["name"] == ckpt.network and meta.get("optimizer") is None
    assert ckpt.path.stat().st_size < ckpt.max_mb * 1e6


# The first frame of each test walk of the default scene (4 walks): rendered here exactly as `pixviz synth` renders
# them (byte-identical to the scene's images), without generating the scene (about 3 s in all).
VIEWS = 4


@pytest.fixture(scope="module")
def rendered_views():
    """``(scene, [(name, Frame), ...])``: the GT-posed scene and the rendered first frame of each test walk."""
    from pixviz.synth.cameras import make_camera, sequences
    from pixviz.synth.config import preset
    from pixviz.synth.render import Renderer
    from pixviz.synth.world import World

    conf = preset("default")
    scene = default_scene_without_rendering()
    world = World(conf)
    renderer = Renderer(world, make_camera(conf), conf.supersample)
    items = [(name, pose, seq.split) for seq in sequences(conf) for name, pose in zip(seq.image_names(), seq.poses)]
    views = []
    for index, (name, pose, split) in enumerate(items):  # index: the image's number in the scene (its randomness)
        if split == "test" and name.endswith("/frame00000.png"):
            assert name in scene.test_names and np.allclose(scene.pose(name).matrix, pose.matrix)
            frame = renderer.render(pose, world.frame_geometry(index, pose), world.frame_params(index),
                                    np.random.default_rng([conf.seed, 4, index]))
            views.append((name, frame))
    assert len(views) == VIEWS
    return scene, views


@pytest.mark.parametrize("ckpt", CKPTS)
def test_shipped_checkpoint_localizes_its_test_views(rendered_views, ckpt):
    """On the default scene's test views, the shipped network's scene coordinates on the facades are within its
    measured bound of GT (scene extent 85 m), and dense and PixSelect PnP each recover the GT pose to within theirs
    (measured at the PnP defaults: the `cpu` preset's pooled median 0.33 m, dense and pixselect medians 0.89 and
    0.99 m, worst view 1.9 m; `cpu-own`'s 0.56 m, 0.98 and 1.44 m, worst 2.7 m). The `cpu` bounds fail on
    `cpu-own`'s network."""
    from pixviz.core.inference import predict
    from pixviz.core.result import QueryGT
    from pixviz.data.geometry import unproject
    from pixviz.synth.world import FACADE, REPETITIVE

    scene, views = rendered_views
    model, _ = load_checkpoint(ckpt.path, scene=scene)
    errors, t_errs = [], {"dense": [], "pixselect": []}
    for name, frame in views:
        pred = predict(model, frame.rgb)
        assert np.isfinite(pred.coords_hw3).all() and 0 <= pred.heatmap_hw.min() and pred.heatmap_hw.max() <= 1
        # GT at each output cell: the back-projection of the pixel holding its centre, on a facade (the map's
        # structure; ground, trees and sky are not what the network is taught on).
        uv = pred.uv_hw2.reshape(-1, 2)
        col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        depth = frame.depth[row, col].astype(np.float64)
        on_facade = np.isin(frame.semantics[row, col], [FACADE, REPETITIVE]) & np.isfinite(depth)
        assert on_facade.sum() > 100, name
        gt = unproject(scene.camera(name), scene.pose(name), np.stack([col + 0.5, row + 0.5], 1)[on_facade],
                       depth[on_facade])
        errors.append(np.linalg.norm(pred.coords_hw3.reshape(-1, 3)[on_facade] - gt, axis=1))
        for strategy in t_errs:
            res = localize_prediction(pred, scene.camera(name), SelectConfig(strategy=strategy), PnPConfig(),
                                      name=name, gt=QueryGT(pose=scene.pose(name)))
            assert res.ok, (name, strategy, res.status)
            t_errs[strategy].append(res.t_err)
    median = float(np.median(np.concatenate(errors)))
    print(f"{ckpt.path.name}: coordinates {median:.3f} m, t {({k: np.round(v, 3).tolist() for k, v in t_errs.items()})}")
    assert median < ckpt.coord_m, median
    for strategy, errs in t_errs.items():
        assert np.median(errs) < ckpt.t_median_m and max(errs) < ckpt.t_max_m, (strategy, errs)
