"""The pretrained XFeat backbone: loaded from the wheel, fingerprinted, frozen while both heads are fitted."""

import dataclasses
import shutil

import numpy as np
import pytest
import torch

from pixviz.core import backbone as backbones
from pixviz.core.checkpoint import load_checkpoint, read_checkpoint
from pixviz.core.inference import predict, prepare_image
from pixviz.core.network import CONFIGS, CoordHead, PixSelectNet
from pixviz.core.prediction import Prediction
from pixviz.core.selection import SelectConfig, select
from pixviz.data.scene import load_scene
from pixviz.train.mapping import main as train
from pixviz.train.presets import preset
from pixviz.util.errors import PixvizError

from .helpers import run_cli


def tiny_xfeat(**changes):
    return dataclasses.replace(preset("tiny-xfeat"), device="cpu", num_threads=1, **changes)


@pytest.fixture(scope="module")
def mapped(tiny_scene, tmp_path_factory):
    """The tiny scene mapped with the xfeat recipe, and the wheel's backbone weights (folded) before it."""
    before = {k: v.clone() for k, v in backbones.fold_batchnorm(backbones.load_xfeat_model()).state_dict().items()}
    out = tmp_path_factory.mktemp("xfeat") / "x.pt"
    train(tiny_xfeat(), tiny_scene, out)
    return out, before


def test_the_backbone_loads_from_the_wheel_with_weights_only(monkeypatch):
    calls = []
    real_load = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs.get("weights_only"))
        return real_load(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    net = backbones.load_xfeat_model()
    assert calls == [True]
    assert backbones.xfeat_weights_path().parent.name == "weights"
    assert not any(p.requires_grad for p in net.parameters()) and not net.training
    backbone, image = backbones.XFeatBackbone(), torch.rand(1, 3, 100, 150)
    out = backbone(image)  # padded to 128 x 160 inside, cropped back
    assert out["desc_B64hw"].shape == (1, 64, 13, 19) and out["reliability_B1hw"].shape == (1, 1, 13, 19)
    assert torch.allclose(out["desc_B64hw"].norm(dim=1), torch.ones(1, 13, 19), atol=1e-4)
    trunk = backbone(image, heads=False)  # the pyramid's and a query's path: XFeat without its heads at first
    assert set(trunk) == {"feats_B64hw", "desc_B64hw", "gray_B1HW"} and trunk["gray_B1HW"].shape == (1, 1, 104, 152)
    assert torch.equal(trunk["feats_B64hw"], out["feats_B64hw"])
    later = backbone.heads(trunk)  # the heads run afterwards on the cropped maps give the full forward's values
    for k in ("keypoints_B65hw", "reliability_B1hw"):
        assert later[k].shape == out[k].shape and torch.allclose(later[k], out[k], atol=1e-5), k
    assert len(backbones.fingerprint("xfeat")) == 16 and backbones.fingerprint("own") == ""


def test_the_folded_backbone_gives_the_wheels_network_values():
    """What runs (each BatchNorm folded into its convolution, channels-last) against XFeat's network as the wheel
    builds it, on an image that needs no padding: the same features, logits and reliability to float rounding."""
    torch.manual_seed(0)
    image = torch.rand(1, 3, 96, 128)
    with torch.inference_mode():
        feats, keypoints, reliability = backbones.load_xfeat_model()(image)
        out = backbones.XFeatBackbone()(image)
        grey = backbones.XFeatBackbone()(image.mean(dim=1, keepdim=True))  # what the network passes: its grey levels
    assert all(torch.equal(grey[k], out[k]) for k in out)
    assert not any(type(m).__name__ == "BatchNorm2d" for m in backbones.XFeatBackbone().net.modules())
    for ref, got in ((feats, out["feats_B64hw"]), (keypoints, out["keypoints_B65hw"]),
                     (reliability, out["reliability_B1hw"])):
        assert got.shape == ref.shape and got.is_contiguous()
        assert torch.allclose(got, ref, rtol=1e-4, atol=1e-4 * float(ref.abs().max())), float((got - ref).abs().max())


def test_mapping_keeps_the_backbone_frozen_and_lowers_both_heads_losses(mapped):
    out, before = mapped
    model, meta = load_checkpoint(out)
    after = model.backbone.net.state_dict()
    assert set(after) == set(before)
    assert all(torch.equal(before[k], after[k]) for k in before), "the frozen backbone changed during mapping"
    # The checkpoint holds the heads, the backbone's name and fingerprint, not its weights.
    data = read_checkpoint(out)
    assert not any(k.startswith("backbone.") for k in data["model"])
    assert data["backbone"] == {"name": "xfeat", "fingerprint": backbones.fingerprint("xfeat")}
    head = [h for h in data["history"] if h["stage"] == "head"]
    heat = [h for h in data["history"] if h["stage"] == "heatmap"]
    assert len(head) == 3 and len(heat) == 2  # 150 and 60 steps logged every 50 (and the last)
    assert head[-1]["rep_med_px"] < 0.5 * head[0]["rep_med_px"]
    assert heat[-1]["l_sim"] < heat[0]["l_sim"]
    assert set(meta["extra"]["mapping_minutes"]) >= {"buffer", "head", "heatmap"}


def test_a_checkpoint_on_other_backbone_weights_is_refused(mapped, tmp_path, monkeypatch):
    out, _ = mapped
    changed = tmp_path / "xfeat.pt"
    shutil.copy(backbones.xfeat_weights_path(), changed)
    with open(changed, "ab") as f:
        f.write(b"\0")  # another file: another fingerprint
    monkeypatch.setattr(backbones, "xfeat_weights_path", lambda: changed)
    with pytest.raises(PixvizError, match="made on xfeat weights .* the installed ones are") as e:
        load_checkpoint(out)
    assert str(out) in str(e.value) and "\n" not in str(e.value)


def test_resume_with_another_backbone_is_refused_in_one_line(mapped, tiny_scene, tmp_path):
    out, _ = mapped
    mine = tmp_path / "x.pt"
    shutil.copy(out, mine)
    r = run_cli("train", str(tiny_scene), "--out", str(mine), "--config", "tiny-xfeat", "--backbone", "own",
                "--resume")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "made with the xfeat backbone, not own" in r.stderr
    assert read_checkpoint(mine)["backbone"]["name"] == "xfeat"  # left as it was


def test_predictions_carry_xfeat_reliability_and_xfeat_rel_selects_on_it(mapped, tiny_scene):
    out, _ = mapped
    model, _ = load_checkpoint(out)
    scene = load_scene(tiny_scene)
    rgb = scene.load_rgb(scene.test_names[0])
    pred = predict(model, rgb)
    assert pred._backbone_fn is not None  # XFeat's own heads wait until a strategy reads their maps
    assert pred.reliability_hw is not None and pred.reliability_hw.shape == pred.heatmap_hw.shape
    assert pred._backbone_fn is None and pred.backbone_maps.keypoints_165hw.shape[-2:] == pred.heatmap_hw.shape
    with torch.inference_mode():  # the values of XFeat's full forward on the network's input
        full = model.backbone(prepare_image(rgb, model.conf).tensor().unsqueeze(0))
    assert np.allclose(pred.reliability_hw, full["reliability_B1hw"][0, 0].numpy(), atol=1e-5)
    # xfeat_rel ranks by the map it is given (the reliability), not by a threshold: top K of the NMS maxima.
    rel = np.zeros((6, 8), np.float32)
    rel[1, 1], rel[4, 6], rel[2, 4] = 0.3, 0.2, 0.1
    assert list(select(rel, SelectConfig(strategy="xfeat_rel", max_kps=2))) == [1 * 8 + 1, 4 * 8 + 6]
    assert len(select(rel, SelectConfig(strategy="pixselect", max_kps=2))) == 0  # 0.5 threshold


def test_xfeat_rel_on_an_own_network_fails_as_a_result():
    import pycolmap

    from pixviz.core.localizer import localize_prediction
    from pixviz.core.pnp import PnPConfig

    pred = Prediction(np.ones((4, 4), np.float32), np.zeros((4, 4, 3), np.float32), np.zeros((4, 4, 2)))
    cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=32, height=32, params=[30, 16, 16])
    res = localize_prediction(pred, cam, SelectConfig(strategy="xfeat_rel"), PnPConfig())
    assert res.status == "failed: xfeat_rel needs a network on the xfeat backbone"


def test_the_xfeat_network_config_round_trips_and_refuses_own_widths():
    conf = CONFIGS["xfeat"]
    assert conf.backbone == "xfeat" and conf.output_stride == 8
    from pixviz.core.network import NetConfig

    assert NetConfig.from_dict(conf.to_dict()) == conf
    with pytest.raises(ValueError, match="empty widths"):
        conf.replace(encoder_widths=CONFIGS["cpu"].encoder_widths)
    model = PixSelectNet(conf)
    n_trainable = sum(p.numel() for n, p in model.named_parameters() if not n.startswith("backbone."))
    assert n_trainable < 2_000_000 and model.head_channels == 64


def test_automatic_step_counts_follow_the_buffer_within_bounds():
    from pixviz.train.buffer_mapping import HEAD_STEPS, HEAT_STEPS, auto_steps

    # The sizes measured (the default scene, templeRing): the steps those runs used.
    cost = CoordHead(1152, 512, 3).macs_per_row  # the cpu preset's head
    assert cost == 1152 * 512 + 2 * 512 * 512 + 512 * 3
    assert auto_steps(2_296_969, 2048, HEAD_STEPS, cost) == 6000 and auto_steps(136_538, 2048, HEAD_STEPS, cost) == 3000
    assert auto_steps(600, 8, HEAT_STEPS) == 1500 and auto_steps(72, 8, HEAT_STEPS) == 600
    assert auto_steps(500_000, 2048, HEAD_STEPS, cost) == round(16 * 500_000 / 2048)  # between the bounds: 16 passes
    assert auto_steps(2_296_969, 4096, HEAD_STEPS, cost) == 3000  # another batch, the same samples (B30's steps)
    # Another head: the same work, so the same minutes (H2's and B40's 512 x 4 head: 4860 steps, docs/mapping.md).
    assert auto_steps(2_296_969, 2048, HEAD_STEPS, CoordHead(1152, 512, 4).macs_per_row) == 4858
    assert preset("cpu").head_iters == 0 and preset("cpu").heat_iters == 0


def test_the_xfeat_pyramid_reads_the_half_size_image_beside_the_image():
    import torch.nn.functional as F

    torch.manual_seed(0)
    model = PixSelectNet(CONFIGS["xfeat"].replace(head_features="pyramid", head_width=16, head_layers=1)).eval()
    assert model.head_channels == 128
    image = torch.rand(1, 3, 96, 128)
    with torch.inference_mode():
        hidden, feats = model.coord_features(image)
        half = model.backbone(F.interpolate(image, scale_factor=0.5, mode="bilinear", antialias=True))
    assert hidden.shape == (1, 128, 12, 16)
    assert torch.equal(hidden[:, :64], feats["desc_B64hw"])
    coarse = F.interpolate(half["desc_B64hw"], size=(12, 16), mode="bilinear")  # 6 x 8 cells up to 12 x 16
    assert torch.allclose(hidden[:, 64:], coarse, atol=1e-6)
    assert not torch.allclose(hidden[:, 64:], hidden[:, :64], atol=0.1)
    with pytest.raises(ValueError, match="coord or pyramid"):
        CONFIGS["xfeat"].replace(head_features="blocks")


def test_a_pyramid_head_reads_the_same_coordinates_at_selected_cells_as_on_the_dense_grid():
    torch.manual_seed(0)
    conf = CONFIGS["xfeat"].replace(head_features="pyramid", head_width=16, head_layers=1, input_height=96)
    model = PixSelectNet(conf, torch.zeros(3), 5.0).eval()
    rgb = (np.random.default_rng(0).random((96, 128, 3)) * 255).astype(np.uint8)
    lazy, dense = predict(model, rgb), predict(model, rgb, lazy=False)
    cells = np.array([50, 0, 7, 50, lazy.heatmap_hw.size - 1, 7])  # unsorted, a cell twice: each row its own cell's
    assert np.allclose(lazy.coords_at(cells), dense.coords_hw3.reshape(-1, 3)[cells], atol=1e-5)
    assert lazy.coords_at(cells[:0]).shape == (0, 3)
