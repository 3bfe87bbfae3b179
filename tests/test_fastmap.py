"""Buffer mapping: the head reads what inference reads, the buffer's pixels match their targets under
augmentation, the loss is zero at the truth, the head trains and lowers its loss, the frozen part stays frozen."""

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pixviz.core.checkpoint import load_checkpoint, read_checkpoint
from pixviz.core.network import build_model, get_config, patch_at, patches_at_cells, unfold_patches
from pixviz.data.scene import load_scene
from pixviz.train.buffer_mapping import head_network
from pixviz.train.dataset import AugmentConfig, TrainingSet
from pixviz.train.head_fit import HeadFit, clamp_px, fit_head, mapping_loss
from pixviz.train.mapping import main as train
from pixviz.train.pixel_buffer import build_buffer
from pixviz.train.presets import preset


def _cell_centres(h, w, stride):
    jj, ii = torch.meshgrid(torch.arange(w), torch.arange(h), indexing="xy")
    return (torch.stack([jj.reshape(-1), ii.reshape(-1)], -1).float() + 0.5) * stride


@pytest.mark.parametrize("dilation", [1, 3])
def test_patch_reads_at_cell_centres_equal_inference_unfold(dilation):
    torch.manual_seed(0)
    model = build_model(get_config("tiny").replace(head_width=16, head_layers=2, head_dilation=dilation)).eval()
    image = torch.rand(1, 3, 96, 128)
    with torch.no_grad():
        hidden, _ = model.coord_features(image)
        h, w = hidden.shape[-2:]
        rows = patch_at(hidden, _cell_centres(h, w, 8)[None], 8, 3, dilation)[0]
        unfolded = unfold_patches(hidden, 3, dilation)[0].permute(1, 2, 0).reshape(h * w, -1)
        assert rows.shape == (h * w, hidden.shape[1] * 9)
        assert torch.allclose(rows, unfolded, atol=1e-5)
        i, j = 5, 7  # an inner cell: its first entry is channel 0 of the neighbour `dilation` cells up and left
        assert torch.isclose(rows[i * w + j, 0], hidden[0, 0, i - dilation, j - dilation], atol=1e-6)
        _, coords = model(image)  # the forward runs the head on every cell
        assert torch.allclose(model.head_coords(rows).T.reshape(3, h, w), coords[0], atol=1e-5)


@pytest.mark.parametrize(("patch", "dilation"), [(3, 1), (3, 5), (5, 2), (1, 1)])
def test_patches_gathered_at_cells_equal_the_unfolded_grid(patch, dilation):
    """The lazy head's reads (a query's few cells, borders included) are exactly the dense grid's unfold."""
    hidden = torch.randn(1, 6, 7, 9, generator=torch.Generator().manual_seed(0))
    dense = unfold_patches(hidden, patch, dilation)[0].flatten(1).T  # (h * w, C * patch**2)
    cells = torch.tensor([0, 8, 31, 62, 40, 40])  # corners, an inner cell, a repeat
    assert torch.equal(patches_at_cells(hidden, cells, patch, dilation), dense[cells])


@pytest.fixture(scope="module")
def scene(tiny_scene):
    return load_scene(tiny_scene)


def _position_encoding_model(scene, patch):
    """A network whose 'hidden features' are the input's red and green channels pooled to the output grid."""
    model = build_model(get_config("tiny").replace(head_width=8, head_patch=patch))
    stride = model.conf.output_stride

    def coord_features(image_B3HW, **_):
        return F.avg_pool2d(image_B3HW[:, :2], stride), {}

    model.coord_features = coord_features
    return model


def test_buffer_rows_match_their_pixels_and_targets_under_augmentation(scene):
    """Every row's feature must come from the place its ray and SfM point say: checked with images whose colour
    encodes the original pixel position, warped by real augmentations (scale, rotation)."""
    model = _position_encoding_model(scene, patch=1)
    conf = model.conf
    data = TrainingSet(scene, conf, scene.train_names[:6], threads=1)
    for im in data.images:
        H, W = im.rgb_hw3.shape[:2]
        u = (np.arange(W) + 0.5) / W
        v = (np.arange(H) + 0.5) / H
        im.rgb_hw3 = np.stack([np.broadcast_to(u[None], (H, W)), np.broadcast_to(v[:, None], (H, W)),
                               np.zeros((H, W))], -1).__mul__(255).round().astype(np.uint8)
    aug = AugmentConfig(scale_min=0.8, scale_max=1.25, rotation_deg=20, brightness=0, contrast=0, saturation=0, hue=0)
    buf = build_buffer(model, data, scene, passes=3, cells=64, aug=aug, seed=1)
    assert len(buf) > 3 * 6 * 40 and buf.has_xyz_N.any() and (~buf.has_xyz_N).any()
    for v, im in enumerate(data.images):
        cam = scene.camera(im.name)
        rows = buf.view_N == v
        ray = buf.ray_N2[rows].double().numpy()
        # The original pixel each row stands for, from its ray; the feature must encode that same pixel.
        uv = np.asarray(cam.img_from_cam(np.concatenate([ray, np.ones((len(ray), 1))], 1)))
        enc = buf.feat_ND[rows].float().numpy()
        enc_uv = enc * [cam.width, cam.height]
        H, W = cam.height, cam.width
        interior = (uv[:, 0] > 40) & (uv[:, 0] < W - 40) & (uv[:, 1] > 40) & (uv[:, 1] < H - 40)
        assert interior.sum() > 50
        err = np.linalg.norm(enc_uv[interior] - uv[interior], axis=1)
        assert np.median(err) < 1.5 and np.percentile(err, 95) < 4.0, (np.median(err), np.percentile(err, 95))
        # SfM rows: the point projects onto the row's ray (the GT pose is the original camera's), within the
        # map's triangulation error (filtered at 2 px, mean 0.14 px on this scene).
        xyz = buf.xyz_N3[rows].double().numpy()
        has = np.isfinite(xyz).all(1)
        cam_xyz = xyz[has] @ im.pose_44[:3, :3].T + im.pose_44[:3, 3]
        reproj = cam_xyz[:, :2] / cam_xyz[:, 2:]
        px = np.linalg.norm(reproj - ray[has], axis=1) * buf.focal_V[v].item()
        assert np.median(px) < 0.4 and px.max() < 2.5, (np.median(px), px.max())
    # On a GPU the head is fitted where the buffer is: every tensor moves with it (checked on the meta device).
    moved = buf.to("meta")
    for f in dataclasses.fields(buf):
        a, b = getattr(buf, f.name), getattr(moved, f.name)
        if isinstance(a, torch.Tensor):
            assert b.device.type == "meta" and b.shape == a.shape and b.dtype == a.dtype, f.name
        else:
            assert b == a, f.name


def test_mapping_loss_is_zero_at_the_truth_and_pulls_points_behind_the_camera():
    R = torch.eye(3)[None].repeat(3, 1, 1)
    t = torch.zeros(3, 3)
    ray = torch.tensor([[0.1, -0.2], [0.0, 0.0], [0.3, 0.1]])
    truth = torch.cat([ray, torch.ones(3, 1)], 1) * 5.0
    rows = {"R_N33": R, "t_N3": t, "ray_N2": ray, "focal_N": torch.full((3,), 500.0),
            "xyz_N3": torch.tensor([[0.5, -1.0, 5.0], [float("nan")] * 3, [float("nan")] * 3])}
    fit = HeadFit()
    loss, parts = mapping_loss(truth, rows, fit, tau_px=10.0, depth_ref=5.0)
    assert loss.item() < 1e-3 and parts["valid"].item() == 1.0
    behind = truth * torch.tensor([1.0, 1.0, -1.0])
    behind.requires_grad_(True)
    loss, parts = mapping_loss(behind, rows, fit, tau_px=10.0, depth_ref=5.0)
    assert parts["valid"].item() == 0.0
    loss.backward()
    assert (behind.grad[:, 2] < 0).all()  # gradient descent moves z towards the front (positive depth)
    assert clamp_px(fit, 0.0) == fit.rep_max_px and clamp_px(fit, 1.0) == fit.rep_min_px


def test_head_fits_on_the_tiny_scene_and_the_frozen_network_does_not_change(scene, tiny_scene, tmp_path):
    torch.manual_seed(0)
    base = build_model("tiny", np.zeros(3), 10.0)
    conf = dataclasses.replace(preset("tiny"), mapping="buffer", head_width=64, head_layers=2)
    model = head_network(base, conf)
    frozen = {k: v.clone() for k, v in model.state_dict().items() if not k.startswith("coord_head.")}
    data = TrainingSet(scene, model.conf, threads=1)
    buf = build_buffer(model, data, scene, passes=2, cells=32, aug=conf.augment_config())
    history = fit_head(model, buf, HeadFit(iters=150, batch=512, lr=3e-3, log_every=25))
    assert len(history) == 6
    assert history[-1]["total"] < 0.7 * history[0]["total"]
    assert history[-1]["l_3d"] < history[0]["l_3d"]
    after = model.state_dict()
    assert all(torch.equal(after[k], v) for k, v in frozen.items())
    assert all(not p.requires_grad for n, p in model.named_parameters() if not n.startswith("coord_head."))


def test_train_mapping_buffer_writes_a_checkpoint_that_reloads_with_its_head(tiny_scene, tiny_ckpt, tmp_path):
    out = tmp_path / "mapped.pt"
    conf = dataclasses.replace(preset("tiny"), mapping="buffer", encoder_from=str(tiny_ckpt), head_width=32,
                               head_layers=2, head_iters=30, head_batch=256, buffer_passes=1, buffer_cells=16,
                               num_threads=1, device="cpu")
    train(conf, tiny_scene, out)
    data = read_checkpoint(out)
    assert data["stage"] == "head" and data["finished"]
    assert set(data["extra"]["mapping_minutes"]) == {"end2end", "buffer", "head", "heatmap"}
    assert data["extra"]["mapping_minutes"]["heatmap"] == 0.0  # the own encoder's heatmap branch is kept as it is
    model, meta = load_checkpoint(out, scene=load_scene(tiny_scene))
    assert model.coord_head is not None and meta["net_config"]["head_width"] == 32
    base, _ = load_checkpoint(tiny_ckpt)
    for k, v in base.state_dict().items():  # the frozen network is the encoder_from one, bit for bit
        assert torch.equal(model.state_dict()[k], v), k
    # --resume on a mapped checkpoint does nothing
    before = out.stat().st_mtime_ns
    train(conf, tiny_scene, out, resume=True)
    assert out.stat().st_mtime_ns == before


def test_lazy_head_coordinates_equal_the_dense_forward():
    """pixselect runs the head on its few hundred cells only; those coordinates must be the dense ones."""
    from pixviz.core.inference import predict

    torch.manual_seed(0)
    model = build_model(get_config("tiny").replace(head_width=16, head_layers=2), np.array([1.0, 2.0, 3.0]), 5.0)
    model.eval()
    rgb = (np.random.default_rng(0).random((240, 320, 3)) * 255).astype(np.uint8)
    lazy = predict(model, rgb)
    dense = predict(model, rgb, lazy=False)
    assert not lazy.coords_dense and dense.coords_dense
    cells = np.array([0, 5, 17, 100, lazy.heatmap_hw.size - 1])
    assert np.allclose(lazy.coords_at(cells), dense.coords_hw3.reshape(-1, 3)[cells], atol=1e-5)
    assert np.allclose(lazy.heatmap_hw, dense.heatmap_hw)
    assert np.allclose(lazy.coords_hw3, dense.coords_hw3, atol=1e-5) and lazy.coords_dense


def test_standardized_head_takes_the_buffer_statistics_and_round_trips(scene, tiny_scene, tmp_path):
    from pixviz.core.checkpoint import save_checkpoint

    torch.manual_seed(0)
    conf = dataclasses.replace(preset("tiny"), mapping="buffer", head_width=32, head_layers=2,
                               head_features="pyramid", head_patch=1, head_standardize=True)
    model = head_network(build_model("tiny", np.zeros(3), 10.0), conf)
    data = TrainingSet(scene, model.conf, scene.train_names[:8], threads=1)
    buf = build_buffer(model, data, scene, passes=1, cells=16, aug=conf.augment_config())
    assert buf.feat_ND.shape[1] == model.head_channels  # both hidden layers and the encoder levels
    fit_head(model, buf, HeadFit(iters=5, batch=128, log_every=5))
    feats = buf.feat_ND.float()
    assert torch.allclose(model.coord_head.in_mean, feats.mean(0), atol=1e-3)
    assert torch.allclose(model.coord_head.in_std, feats.std(0).clamp_min(1e-3), rtol=1e-2, atol=1e-3)
    path = save_checkpoint(tmp_path / "std.pt", model, scene_fingerprint=load_scene(tiny_scene).fingerprint())
    again, _ = load_checkpoint(path)
    assert torch.equal(again.coord_head.in_std, model.coord_head.in_std)
