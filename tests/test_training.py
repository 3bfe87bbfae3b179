"""Training end to end on a small mapped scene: losses fall, checkpoints, resume, wrong scene, DDP, the CLI."""

import dataclasses
import os
import pickle
import socket
from pathlib import Path

import numpy as np
import pytest
import torch

from pixviz.core.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from pixviz.core.inference import predict
from pixviz.core.losses import project_points
from pixviz.core.network import CONFIGS, PixSelectNet
from pixviz.data.geometry import Pose
from pixviz.data.scene import load_scene
from pixviz.train.coord_eval import coord_errors, scene_coord_error
from pixviz.train.dataset import TrainingSet, make_sample
from pixviz.train.distributed import shutdown
from pixviz.train.mapping import main as train
from pixviz.train.precision import use_bf16
from pixviz.train.presets import preset
from pixviz.util.errors import PixvizError

from .helpers import run_cli, temple_subset


@pytest.fixture(scope="module")
def scene_dir(request, tmp_path_factory):
    """The synthetic tiny scene when the session provides it, else a mapped 6-image templeRing subset."""
    try:
        return Path(request.getfixturevalue("tiny_scene"))
    except pytest.FixtureLookupError:
        pass
    from pixviz.data.sfm import MapConfig
    from pixviz.data.sfm import main as map_main

    src = temple_subset(tmp_path_factory.mktemp("temple6_src"), n_train=6, n_test=2)
    out = tmp_path_factory.mktemp("temple6") / "mapped"
    map_main(MapConfig(), src, out_dir=out)
    return out


def tiny(**changes):
    conf = preset("tiny")
    return dataclasses.replace(conf, device="cpu", num_threads=1, **changes)


@pytest.fixture(scope="module")
def trained(scene_dir, tmp_path_factory):
    """A tiny training with its per-step losses."""
    out = tmp_path_factory.mktemp("ckpt") / "tiny.ckpt"
    steps = []
    train(tiny(iters_3d=150, iters_joint=150), scene_dir, out,
          on_step=lambda it, stage, losses, model: steps.append((it, stage, dict(losses))))
    return out, steps


def test_tiny_training_lowers_all_three_losses(trained):
    out, steps = trained
    assert [s[0] for s in steps] == list(range(1, 301))
    assert {s[1] for s in steps[:150]} == {"3d"} and {s[1] for s in steps[150:]} == {"joint"}

    def mean(key, rows):
        return float(np.mean([r[2][key] for r in rows]))

    first, last = steps[:30], steps[-30:]
    assert mean("l_3d", last) < 0.8 * mean("l_3d", first)
    assert mean("l_rep", last) < 0.85 * mean("l_rep", first)
    joint = steps[150:]
    assert mean("l_sim", joint[-30:]) < 0.9 * mean("l_sim", joint[:30])
    meta = read_checkpoint(out)
    assert meta["iteration"] == 300 and meta["finished"] and meta["stage"] == "joint"
    assert len(meta["history"]) >= 30 and {"l_3d", "l_rep", "it_s"} <= meta["history"][0].keys()


def test_checkpoint_round_trip(trained, scene_dir):
    out, _ = trained
    scene = load_scene(scene_dir)
    model, meta = load_checkpoint(out, scene=scene)
    assert not model.training and model.conf == CONFIGS["tiny"]
    assert meta["scene_fingerprint"] == scene.fingerprint()
    assert meta["net_config"] == CONFIGS["tiny"].to_dict()
    assert len(meta["normalization"]["mean"]) == 3 and meta["normalization"]["scale"] > 0
    torch.testing.assert_close(model.coord_mean, torch.tensor(meta["normalization"]["mean"]))
    # the whole file loads with weights_only=True (plain data only), and predictions survive a re-save
    raw = torch.load(out, weights_only=True)
    assert raw["optimizer"]["state"] and isinstance(raw["train_config"], dict)
    rgb = scene.load_rgb(scene.train_names[0])
    p1 = predict(model, rgb)
    again = out.with_name("again.ckpt")
    save_checkpoint(again, model, scene_fingerprint=scene.fingerprint())
    model2, _ = load_checkpoint(again, scene=scene)
    p2 = predict(model2, rgb)
    np.testing.assert_array_equal(p1.coords_hw3, p2.coords_hw3)
    np.testing.assert_array_equal(p1.heatmap_hw, p2.heatmap_hw)
    # the scene-coordinate error is defined on train images (SfM observations) and below the scene's size
    err = scene_coord_error(model, scene, scene.train_names[:2])
    assert 0 < err < scene.extent()
    assert set(coord_errors(model, scene, scene.train_names[:1], source="sfm").sources.values()) == {"sfm"}
    if scene.has_depth and scene.test_names:  # the synthetic scene: test images against their GT depth
        ce = coord_errors(model, scene, scene.test_names[:2])
        assert set(ce.sources.values()) == {"depth"} and 0 < ce.median < scene.extent()


def test_resume_continues_exactly(scene_dir, tmp_path):
    conf = tiny(iters_3d=6, iters_joint=6, log_every=2)
    full = tmp_path / "full.ckpt"
    train(conf, scene_dir, full)

    part = tmp_path / "part.ckpt"

    def interrupt(it, stage, losses, model):
        if it == 8:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(conf, scene_dir, part, on_step=interrupt)
    ck = read_checkpoint(part)
    assert ck["iteration"] == 8 and not ck["finished"]
    seen = []
    train(conf, scene_dir, part, resume=True, on_step=lambda it, *a: seen.append(it))
    assert seen == [9, 10, 11, 12]
    a, b = read_checkpoint(full), read_checkpoint(part)
    assert b["iteration"] == 12 and b["finished"]
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=1e-5, atol=1e-6)
    # resuming a finished training does nothing
    seen.clear()
    train(conf, scene_dir, part, resume=True, on_step=lambda it, *a: seen.append(it))
    assert seen == []


def test_wrong_scene_checkpoint_is_refused(trained, scene_dir, tmp_path):
    out, _ = trained
    other = temple_subset(tmp_path / "other", n_train=3, n_test=1)
    with pytest.raises(PixvizError, match="different scene") as e:
        load_checkpoint(out, scene=load_scene(other))
    assert str(out) in str(e.value)
    # the CLI: one line, exit code 2 (resume into a checkpoint of another scene)
    mapped_other = tmp_path / "ck_other.ckpt"
    mapped_other.write_bytes(out.read_bytes())
    proc = run_cli("train", other, "--out", mapped_other, "--config", "tiny", "--resume")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "different scene" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


class _Evil:
    def __reduce__(self):
        return (os.system, (f"touch {os.environ.get('PIXVIZ_EVIL_MARK', '/tmp/pixviz-evil-mark')}",))


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_malicious_truncated_and_foreign_files_are_refused(trained, tmp_path, monkeypatch):
    out, _ = trained
    mark = tmp_path / "pwned"
    monkeypatch.setenv("PIXVIZ_EVIL_MARK", str(mark))
    evil = tmp_path / "evil.ckpt"
    torch.save({"format": "pixviz-checkpoint", "model": _Evil()}, evil)
    with pytest.raises(PixvizError, match="refused") as e:
        load_checkpoint(evil)
    assert str(evil) in str(e.value) and not mark.exists()
    raw_pickle = tmp_path / "evil.pkl"
    raw_pickle.write_bytes(pickle.dumps(_Evil()))
    with pytest.raises(PixvizError):
        load_checkpoint(raw_pickle)
    assert not mark.exists()

    truncated = tmp_path / "trunc.ckpt"
    data = out.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(PixvizError, match="trunc") as e:
        load_checkpoint(truncated)
    assert str(truncated) in str(e.value)
    garbage = tmp_path / "garbage.ckpt"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(PixvizError):
        load_checkpoint(garbage)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(PixvizError, match="not a pixviz checkpoint"):
        load_checkpoint(foreign)
    with pytest.raises(PixvizError, match="not found"):
        load_checkpoint(tmp_path / "missing.ckpt")


def test_augmented_targets_project_onto_their_keypoints(scene_dir):
    scene = load_scene(scene_dir)
    data = TrainingSet(scene, CONFIGS["tiny"], scene.train_names[:2])
    aug = tiny().augment_config()
    rng = np.random.default_rng(3)
    for im in data.images:
        for _ in range(5):
            s = make_sample(im, rng, aug)
            assert len(s.uv_N2) > 0
            H, W = s.rgb_hw3.shape[:2]
            assert (s.uv_N2 >= 0).all() and (s.uv_N2[:, 0] < W).all() and (s.uv_N2[:, 1] < H).all()
            uv, depth = project_points(torch.from_numpy(s.xyz_N3)[None], torch.from_numpy(s.K_33)[None],
                                       torch.from_numpy(s.pose_44)[None])
            assert (depth > 0).all()
            # exact for the undistorted keypoints; within the SfM reprojection error (2 px at full size,
            # scaled to the network input) for the observed ones
            err_rep = np.linalg.norm(uv[0].numpy() - s.uv_rep_N2, axis=1)
            assert np.median(err_rep) < 0.5 and err_rep.max() < 2.0
            Pose.from_matrix(s.pose_44)  # still a rigid transform
            np.testing.assert_allclose(s.pose_44[:3, :3] @ s.pose_44[:3, :3].T, np.eye(3), atol=1e-9)


def test_ddp_two_cpu_processes_end_with_identical_weights(scene_dir, tmp_path):
    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mp.spawn(_ddp_worker, args=(2, port, str(scene_dir), str(tmp_path)), nprocs=2, join=True)
    w0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    w1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    # training happened: the weights moved from the initialization the run started from (the same seed, the same
    # normalization), in the encoder and in both branches; and rank 0 wrote the checkpoint
    init = _seeded_init(scene_dir, tiny().seed)
    moved = {k.split(".")[0] for k in init if not torch.equal(w0[k], init[k])}
    assert {"encoder", "coord_branch", "heatmap_branch"} <= moved, moved
    assert read_checkpoint(tmp_path / "ddp.ckpt")["iteration"] == 6


def _seeded_init(scene_dir, seed: int) -> dict[str, torch.Tensor]:
    """The weights a training of the tiny network with ``seed`` starts from (as :mod:`pixviz.train.loop` makes them)."""
    mean, scale = TrainingSet(load_scene(scene_dir), CONFIGS["tiny"]).normalization()
    torch.manual_seed(seed)
    return PixSelectNet(CONFIGS["tiny"], torch.as_tensor(mean), scale).state_dict()


def _ddp_worker(rank, world, port, scene_dir, tmp):
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank), LOCAL_WORLD_SIZE=str(world), PIXVIZ_PROGRESS="0")
    conf = tiny(iters_3d=3, iters_joint=3)

    def dump(it, stage, losses, model):
        if it == conf.total_iters:
            torch.save({k: v.detach().clone() for k, v in model.state_dict().items()}, Path(tmp) / f"rank{rank}.pt")

    try:
        train(conf, Path(scene_dir), Path(tmp) / "ddp.ckpt", on_step=dump)
    finally:
        shutdown()


def test_cli_train_and_rerun_flag(scene_dir, tmp_path):
    from pixviz.rerun_log.readback import read_recording

    out = tmp_path / "cli.ckpt"
    proc = run_cli("train", scene_dir, "--out", out, "--config", "tiny", "--iters-3d", "3", "--iters-joint", "2",
                   "--device", "cpu", "--rerun", check=True, env={"PIXVIZ_RERUN_PROBE_EVERY": "2"})
    ckpt = read_checkpoint(out)
    assert out.is_file() and ckpt["iteration"] == 5
    assert "train: 5 iterations" in proc.stdout and "median scene-coordinate error" in proc.stdout
    assert f"--rerun: recording to {out.with_suffix('.rrd')}" in proc.stderr
    # CKPT.rrd: the training layout, a loss point per iteration of each stage, the probe at the first call and
    # every 2nd iteration; the curves carry the checkpoint's own numbers (its history averages each stage).
    c = read_recording(out.with_suffix(".rrd"), timeline="iteration")
    assert c.application_id == "pixviz" and c.blueprints == 1
    history = {h["stage"]: h for h in ckpt["history"]}
    assert [h["iteration"] for h in ckpt["history"]] == [3, 5]
    for stage, its, terms in (("3d", [1, 2, 3], ("l_3d", "l_rep", "total")),
                              ("joint", [4, 5], ("l_3d", "l_rep", "l_sim", "total"))):
        for term in terms:
            rows = c.rows[f"/train/loss/{term}/{stage}"]["Scalars:scalars"]
            assert [t for t, _ in rows] == its, (term, stage)
            assert np.mean([v[0] for _, v in rows]) == pytest.approx(history[stage][term], rel=1e-5), (term, stage)
    assert "/train/loss/l_sim/3d" not in c.entities
    assert c.steps("/train/other/lr", "Scalars:scalars") == [1, 2, 3, 4, 5]
    assert c.count("/train/probe/image", "EncodedImage:blob", None) == 1
    assert c.at("/train/probe/image", "EncodedImage:media_type", None) == ["image/jpeg"]
    for entity, component in (("/train/probe/heatmap", "Image:buffer"), ("/train/probe/coord_err", "Image:buffer"),
                              ("/train/probe/metrics/median", "Scalars:scalars")):
        assert c.steps(entity, component) == [1, 2, 4], entity
    proc = run_cli("train", tmp_path / "nowhere", "--out", out)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_scene_coord_error_against_gt_depth(scene_dir, tmp_path):
    """Test images with depth maps: the GT of an output cell is the back-projection of its centre pixel."""
    import shutil

    from pixviz.core.inference import cell_centers, input_size
    from pixviz.data.geometry import unproject

    src = load_scene(scene_dir)
    dst = tmp_path / "with_depth"
    shutil.copytree(src.model_dir, dst / "sparse" / "0")
    (dst / "images").symlink_to(src.image_dir.resolve(), target_is_directory=True)
    for f in ("train.txt", "test.txt"):
        (dst / f).write_text("\n".join(getattr(src, f[:-4] + "_names")) + "\n")
    name = src.test_names[0]
    cam = src.camera(name)
    depth = np.full((cam.height, cam.width), 2.0, np.float32)
    depth[: cam.height // 2] = np.inf  # "sky": no GT
    (dst / "depth" / name).parent.mkdir(parents=True, exist_ok=True)
    np.save((dst / "depth" / name).with_suffix(".npy"), depth)
    scene = load_scene(dst)

    class Const(PixSelectNet):
        def forward(self, image_B3HW, *, with_heatmap=True):
            s = self.conf.output_stride
            h, w = image_B3HW.shape[-2] // s, image_B3HW.shape[-1] // s
            heat = torch.zeros(image_B3HW.shape[0], 1, h, w) if with_heatmap else None
            return heat, torch.zeros(image_B3HW.shape[0], 3, h, w)

    model = Const(CONFIGS["tiny"])
    ce = coord_errors(model, scene, [name], where="all")
    assert ce.sources == {name: "depth"}
    w_in, h_in = input_size(cam.width, cam.height, model.conf)
    uv = cell_centers(h_in // 8, w_in // 8, 8, (w_in / cam.width, h_in / cam.height)).reshape(-1, 2)
    px = np.floor(uv)
    keep = px[:, 1] >= cam.height // 2
    gt = unproject(cam, scene.pose(name), px[keep] + 0.5, np.full(keep.sum(), 2.0))
    np.testing.assert_allclose(np.sort(ce.errors), np.sort(np.linalg.norm(gt, axis=1)), rtol=1e-6)


def test_heatmap_branch_gets_its_own_schedule_in_stage_two():
    from pixviz.train.schedule import heatmap_learning_rate, learning_rate

    conf = dataclasses.replace(preset("cpu-own"), iters_3d=1000, iters_joint=500, lr=1e-3, warmup=50)
    # stage 1: the heatmap branch is frozen; its rate follows the global schedule
    assert heatmap_learning_rate(conf, 10) == learning_rate(conf, 10)
    # stage 2 starts from the global tail for the rest of the network ...
    assert learning_rate(conf, 1001) < 0.3 * conf.lr
    # ... and with a fresh warm-up and cosine for the heatmap branch: up to lr, down to lr * lr_min_factor
    assert heatmap_learning_rate(conf, 1001) == pytest.approx(0.1 * conf.lr)
    assert heatmap_learning_rate(conf, 1051) == pytest.approx(conf.lr, rel=0.03)  # the cosine has begun
    assert heatmap_learning_rate(conf, 1500) == pytest.approx(conf.lr * conf.lr_min_factor)
    off = dataclasses.replace(conf, heatmap_lr_restart=False)
    assert all(heatmap_learning_rate(off, i) == learning_rate(off, i) for i in (1, 999, 1001, 1500))


def test_bf16_autocast_keeps_float32_outputs_and_agrees_with_fp32(scene_dir):
    from pixviz.train.step import compute_losses, make_batch

    data = TrainingSet(load_scene(scene_dir), CONFIGS["tiny"])
    conf = tiny()
    torch.manual_seed(0)
    model = PixSelectNet(CONFIGS["tiny"], *map(torch.as_tensor, data.normalization()))
    batch = make_batch(data, conf, 1, 0)
    losses = {}
    for bf16 in (False, True):
        total, parts = compute_losses(model, batch, conf, "joint", stride=8, min_depth=0.1, bf16=bf16)
        assert total.dtype == torch.float32 and all(v.dtype == torch.float32 for v in parts.values())
        total.backward()
        assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())
        model.zero_grad()
        losses[bf16] = {k: float(v.detach()) for k, v in parts.items()}
    for k, v in losses[False].items():
        assert losses[True][k] == pytest.approx(v, rel=0.05), k
    with torch.autocast("cpu", dtype=torch.bfloat16):
        heat, coords = model(batch.image_B3HW)
    assert heat.dtype == torch.float32 and coords.dtype == torch.float32  # the output layers stay float32


@pytest.mark.parametrize("avx512_bf16, amx, expected", [(False, False, False), (True, False, True), (False, True, True)])
def test_auto_precision_takes_bf16_only_with_native_bf16_instructions(monkeypatch, avx512_bf16, amx, expected):
    # oneDNN reports bf16 support on plain AVX-512 too, where it is emulated and slower than float32.
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    cpu = torch.device("cpu")
    assert use_bf16(preset("cpu"), cpu) is expected
    assert use_bf16(dataclasses.replace(preset("cpu"), precision="bf16"), cpu) is True
    assert use_bf16(dataclasses.replace(preset("cpu"), precision="fp32"), cpu) is False
