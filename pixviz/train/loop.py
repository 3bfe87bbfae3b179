"""Training a :class:`pixviz.core.network.PixSelectNet` on a scene's SfM model.

Two stages (SPEC.md): stage ``3d`` with L_3D only (the heatmap branch is frozen and not even run), then stage
``joint`` with ``lambda_sim * L_sim + lambda_rep * L_rep + lambda_3d * L_3D``. Adam (0.9, 0.999, 1e-8) with
weight decay; the learning rate, its schedule, batch size and iteration counts come per network config
(:data:`TRAIN_PRESETS`; the measurements behind the ``cpu`` preset are in docs/training.md).

Every iteration draws its images and augmentation from ``numpy.random.default_rng([seed, iteration, rank])``, so
a run resumed from a checkpoint (weights, optimizer state, iteration, curve) continues exactly as if it had not
stopped. Under ``torchrun`` (``WORLD_SIZE`` > 1) training is data-parallel with DistributedDataParallel: gloo on
CPUs, NCCL on GPUs; rank 0 writes checkpoints and the progress bar.

Hooks: ``on_step(iteration, stage, losses, model)`` runs after every optimizer step. With ``--rerun`` the trainer
asks ``pixviz.rerun_log.training_hook(scene=..., training_set=..., out=...)`` (on rank 0) for one more such
callable; when that module or function does not exist it says so and trains without it. The model has no
dropout or batch norm, so a hook may run a probe image through it under ``torch.no_grad()`` without ``eval()``.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.distributed as dist

from pixviz.core.checkpoint import check_scene, read_checkpoint, save_checkpoint
from pixviz.core.inference import resolve_device
from pixviz.core.losses import coord_loss, keypoint_heatmap, peak_loss, reprojection_loss, sample_at, sim_loss
from pixviz.core.network import NetConfig, PixSelectNet, get_config
from pixviz.data.scene import Scene, load_scene
from pixviz.train.dataset import TrainingSet, collate, make_sample
from pixviz.train.presets import TRAIN_PRESETS, TrainConfig, preset  # noqa: F401  (re-exported)
from pixviz.util import progress
from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)

Stage = Literal["3d", "joint"]
OnStep = Callable[[int, str, dict[str, float], PixSelectNet], Any]


def learning_rate(conf: TrainConfig, iteration: int) -> float:
    """The learning rate of (1-based) ``iteration``."""
    lr = conf.lr
    if conf.lr_schedule == "cosine":
        t = min(1.0, max(0.0, (iteration - 1) / max(1, conf.total_iters - 1)))
        lr = conf.lr * (conf.lr_min_factor + (1 - conf.lr_min_factor) * 0.5 * (1 + math.cos(math.pi * t)))
    if conf.warmup and iteration <= conf.warmup:
        lr *= 0.1 + 0.9 * (iteration - 1) / conf.warmup
    return lr


def heatmap_learning_rate(conf: TrainConfig, iteration: int) -> float:
    """The heatmap branch's learning rate: the global one, or with ``heatmap_lr_restart`` a schedule of its own over
    stage 2 (warm-up and cosine from ``lr``), since the branch starts learning only there."""
    if not conf.heatmap_lr_restart or iteration <= conf.iters_3d:
        return learning_rate(conf, iteration)
    return learning_rate(dataclasses.replace(conf, iters_3d=0), iteration - conf.iters_3d)


def use_bf16(conf: TrainConfig, device: torch.device) -> bool:
    """Whether training runs under bf16 autocast (``precision``; ``auto``: where the hardware has bf16 units)."""
    if conf.precision != "auto":
        return conf.precision == "bf16"
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return cpu_has_native_bf16()


def cpu_has_native_bf16() -> bool:
    """AVX-512 BF16 or AMX. oneDNN also runs bf16 on plain AVX-512 by emulation, which is slower than float32 (a
    forward + backward of the ``cpu`` net at batch 4 on an AVX-512 Xeon without BF16: 310 ms fp32, 730-810 ms bf16)."""
    try:
        native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
        return bool(native and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def stage_of(conf: TrainConfig, iteration: int) -> Stage:
    return "3d" if iteration <= conf.iters_3d else "joint"


# --- distributed ------------------------------------------------------------------------------------------------
@dataclass
class _Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    local_world: int = 1

    @property
    def active(self) -> bool:
        return self.world > 1


def _init_distributed(device: torch.device) -> _Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    ctx = _Dist(int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0")),
                int(os.environ.get("LOCAL_WORLD_SIZE", str(world))))
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend)
        _logger.info("distributed: rank %d of %d (%s)", ctx.rank, ctx.world, backend)
    return ctx


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _cpu_times() -> tuple[float, float] | None:
    """``(busy, total)`` jiffies of the whole machine from /proc/stat (None where there is none)."""
    try:
        with open("/proc/stat") as f:
            vals = [float(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0.0)
    total = sum(vals[:8])
    return total - idle, total


class ThreadTuner:
    """Chooses the torch thread count from the cores that other processes leave free, and re-checks while training.

    On a shared 2-core machine, two OpenMP threads competing with other processes ran 0.4-10 it/s (a descheduled
    spinning thread stalls the other), one thread a steady 4.4-8 it/s; on a free machine two threads are faster.
    So: threads = the cores per process on this machine, minus the cores other processes kept busy over the last
    window (the machine's busy time from /proc/stat minus this process's own CPU time).
    """

    def __init__(self, local_world: int = 1, every: int = 200) -> None:
        self.cores = _cores()
        self.max_threads = max(1, self.cores // max(1, local_world))
        self.every = every
        self._mark()

    def _mark(self) -> None:
        self.t_wall, self.t_own, self.stat = time.perf_counter(), sum(os.times()[:2]), _cpu_times()

    def choose(self) -> int:
        """Threads for the next window, from the window since the last call (or since construction)."""
        wall, own, stat = time.perf_counter(), sum(os.times()[:2]), _cpu_times()
        threads = self.max_threads
        if stat is not None and self.stat is not None and stat[1] > self.stat[1] and wall > self.t_wall:
            n_cpu = os.cpu_count() or self.cores
            busy_cores = (stat[0] - self.stat[0]) / (stat[1] - self.stat[1]) * n_cpu
            own_cores = (own - self.t_own) / (wall - self.t_wall)
            others = max(0.0, busy_cores - own_cores)
            threads = max(1, min(self.max_threads, int(self.cores - others + 0.5)))
            _logger.debug("threads: %d (other processes busy on %.1f of %d cores)", threads, others, self.cores)
        self._mark()
        return threads

    def initial(self, sample_s: float = 0.3) -> int:
        time.sleep(sample_s)
        return self.choose()


def auto_threads(local_world: int = 1) -> int:
    """A one-off :class:`ThreadTuner` choice (samples the machine for 0.3 s)."""
    return ThreadTuner(local_world).initial()


def _wrap_for_stage(model: PixSelectNet, stage: Stage, ctx: _Dist, device: torch.device) -> torch.nn.Module:
    """Freeze the heatmap branch in stage ``3d``; wrap in DDP (which only syncs parameters that need grads)."""
    for p in model.heatmap_branch.parameters():
        p.requires_grad_(stage == "joint")
    if not ctx.active:
        return model
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


# --- rerun hook -------------------------------------------------------------------------------------------------
def _rerun_hook(scene: Scene, data: TrainingSet, out: Path) -> OnStep | None:
    """The Rerun streamer, when :mod:`pixviz.rerun_log` exists (it provides ``training_hook(...) -> on_step``)."""
    if importlib.util.find_spec("pixviz.rerun_log") is None:
        print("pixviz train: --rerun: Rerun streaming of training is not available yet (no pixviz.rerun_log); "
              "training without it", file=sys.stderr)
        return None
    mod = importlib.import_module("pixviz.rerun_log")
    factory = getattr(mod, "training_hook", None)
    if factory is None:
        print("pixviz train: --rerun: pixviz.rerun_log has no training_hook; training without it", file=sys.stderr)
        return None
    return factory(scene=scene, training_set=data, out=out)


# --- one step ---------------------------------------------------------------------------------------------------
def compute_losses(model: torch.nn.Module, batch: Any, conf: TrainConfig, stage: Stage, *, stride: int,
                   min_depth: float, bf16: bool = False) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``(loss to minimize, {l_3d, l_rep, l_sim})`` for a batch; L_rep is reported (not trained) in stage 3d.

    With ``bf16`` the network runs under bf16 autocast; its outputs and every loss are float32.
    """
    with torch.autocast(batch.image_B3HW.device.type, dtype=torch.bfloat16, enabled=bf16):
        heat_B1hw, coords_B3hw = model(batch.image_B3HW, with_heatmap=(stage == "joint"))
    pred_xyz_BK3 = sample_at(coords_B3hw, batch.uv_BK2, stride)
    l_3d = coord_loss(pred_xyz_BK3, batch.xyz_BK3, batch.mask_BK)
    if stage == "3d":
        with torch.no_grad():
            l_rep = reprojection_loss(pred_xyz_BK3, batch.uv_rep_BK2, batch.K_B33, batch.pose_B44, batch.mask_BK,
                                      gt_xyz_BK3=batch.xyz_BK3, min_depth=min_depth, max_reproj=conf.rep_max_px,
                                      soft_clamp=conf.rep_soft_px)
        return conf.lambda_3d * l_3d, {"l_3d": l_3d, "l_rep": l_rep}
    l_rep = reprojection_loss(pred_xyz_BK3, batch.uv_rep_BK2, batch.K_B33, batch.pose_B44, batch.mask_BK,
                              gt_xyz_BK3=batch.xyz_BK3, min_depth=min_depth, max_reproj=conf.rep_max_px,
                                      soft_clamp=conf.rep_soft_px)
    h, w = heat_B1hw.shape[-2:]
    ref_B1hw = keypoint_heatmap(batch.uv_BK2, batch.mask_BK, h, w, stride)
    l_sim = sim_loss(heat_B1hw, ref_B1hw, conf.sim_patch, conf.sim_empty)
    total = conf.lambda_sim * l_sim + conf.lambda_rep * l_rep + conf.lambda_3d * l_3d
    parts = {"l_3d": l_3d, "l_rep": l_rep, "l_sim": l_sim}
    if conf.lambda_peak:
        parts["l_peak"] = peak_loss(heat_B1hw, ref_B1hw, conf.sim_patch)
        total = total + conf.lambda_peak * parts["l_peak"]
    return total, parts


def make_batch(data: TrainingSet, conf: TrainConfig, iteration: int, rank: int):
    rng = np.random.default_rng([conf.seed, iteration, rank])
    n = len(data)
    idx = rng.choice(n, conf.batch_size, replace=n < conf.batch_size)
    aug = conf.augment_config()
    samples = [make_sample(data.images[i], rng, aug, max_keypoints=conf.max_keypoints) for i in idx]
    return collate(samples, data.conf.output_stride)


class _Prefetcher:
    """Builds the next iteration's batch (augmentation, collation) in a thread while the current one trains."""

    def __init__(self, data: TrainingSet, conf: TrainConfig, rank: int, last: int) -> None:
        self.data, self.conf, self.rank, self.last = data, conf, rank, last
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="pixviz-batch")
        self.pending: dict[int, Future] = {}

    def _submit(self, it: int) -> None:
        if it <= self.last and it not in self.pending:
            self.pending[it] = self.pool.submit(make_batch, self.data, self.conf, it, self.rank)

    def get(self, it: int):
        self._submit(it)
        fut = self.pending.pop(it)
        self._submit(it + 1)
        return fut.result()

    def close(self) -> None:
        for f in self.pending.values():
            f.cancel()
        self.pool.shutdown(wait=True)


# --- the entry --------------------------------------------------------------------------------------------------
def _net_config_of(ck: dict[str, Any]) -> NetConfig | None:
    try:
        return NetConfig.from_dict(dict(ck["net_config"]))
    except (TypeError, ValueError):
        return None


def main(conf: TrainConfig, scene_dir: Path, out: Path, *, resume: bool = False, on_step: OnStep | None = None,
         net_conf: NetConfig | None = None) -> Path:
    """Train on ``scene_dir`` and write the checkpoint ``out``; returns ``out``.

    Args:
        conf: Settings (start from :func:`preset`).
        scene_dir: A mapped scene (its train images need SfM observations).
        out: The checkpoint file, rewritten atomically during training and at the end.
        resume: Continue from ``out`` if it exists (same scene and network config required).
        on_step: Called after every optimizer step on every rank as ``on_step(iteration, stage, losses, model)``
            with the losses as floats (``l_3d``, ``l_rep``, ``l_sim`` in stage joint, ``total``, ``lr``,
            ``grad_norm``) and the
            unwrapped model (in train mode: don't change it).
        net_conf: A network config not in :data:`pixviz.core.network.CONFIGS` (for experiments); default
            ``CONFIGS[conf.config]``.
    """
    out = Path(out)
    if conf.mapping == "buffer":
        from pixviz.train.buffer_mapping import main as map_with_buffer

        return map_with_buffer(conf, scene_dir, out, resume=resume, net_conf=net_conf)
    device = resolve_device(conf.device)
    ctx = _init_distributed(device)
    if ctx.active and device.type == "cuda":
        device = torch.device("cuda", ctx.local_rank)
        torch.cuda.set_device(device)
    tuner = ThreadTuner(ctx.local_world) if conf.num_threads <= 0 else None
    torch.set_num_threads(conf.num_threads if tuner is None else tuner.initial())
    try:
        net_conf = net_conf or get_config(conf.config)
    except ValueError as e:
        raise PixvizError(str(e)) from None
    if conf.iters_3d < 0 or conf.iters_joint < 0 or conf.batch_size < 1:
        raise PixvizError("iteration counts must be >= 0 and the batch size >= 1")

    scene = load_scene(scene_dir)
    fingerprint = scene.fingerprint()
    ck = None
    if resume and out.is_file():
        ck = read_checkpoint(out)
        check_scene(ck, scene, out)
        if _net_config_of(ck) != net_conf:
            raise PixvizError(f"checkpoint's network config {ck['net_config'].get('name')!r} differs from "
                              f"{net_conf.name!r}: resume with the config it was trained with", path=out)
    data = TrainingSet(scene, net_conf)
    mean, scale = data.normalization()
    min_depth = conf.rep_min_depth * data.median_depth()

    torch.manual_seed(conf.seed)
    model = PixSelectNet(net_conf, torch.as_tensor(mean), scale).to(device)
    if conf.channels_last:
        model = model.to(memory_format=torch.channels_last)
    heat_ids = {id(p) for p in model.heatmap_branch.parameters()}
    groups = [{"params": [p for p in model.parameters() if id(p) not in heat_ids]},  # encoder + coordinates
              {"params": list(model.heatmap_branch.parameters())}]
    optimizer = torch.optim.Adam(groups, lr=conf.lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=conf.weight_decay)
    start, history = 0, []
    if ck is not None:
        model.load_state_dict(ck["model"])
        if ck.get("optimizer") is not None:
            if len(ck["optimizer"]["param_groups"]) != len(optimizer.param_groups):
                raise PixvizError("the checkpoint's optimizer state is from an older pixviz (one parameter group): "
                                  "it cannot be resumed; train anew", path=out)
            optimizer.load_state_dict(ck["optimizer"])
        start, history = int(ck["iteration"]), list(ck.get("history", []))
        if ctx.rank == 0:
            print(f"pixviz train: resuming {out} at iteration {start}", file=sys.stderr)
    elif resume:
        _logger.info("--resume: %s does not exist yet, starting from scratch", out)
    elif out.exists() and ctx.rank == 0:
        _logger.warning("overwriting %s", out)

    total = conf.total_iters
    hooks = [h for h in (on_step,) if h is not None]
    if conf.rerun and ctx.rank == 0:
        hook = _rerun_hook(scene, data, out)
        if hook is not None:
            hooks.append(hook)

    def save(iteration: int, finished: bool = False) -> None:
        if ctx.rank != 0:
            return
        save_checkpoint(out, model, scene_fingerprint=fingerprint, iteration=iteration,
                        stage=stage_of(conf, max(iteration, 1)), finished=finished, optimizer=optimizer,
                        train_config=dataclasses.asdict(conf), history=history, scene_root=str(scene.root),
                        extra={"num_images": len(data), "num_observations": data.num_observations,
                               "min_depth": min_depth})

    if start >= total:
        if ctx.rank == 0:
            print(f"pixviz train: {out} has already done {start} of {total} iterations", file=sys.stderr)
            save(start, finished=True)
        return out

    stride = net_conf.output_stride
    bf16 = use_bf16(conf, device)
    _logger.info("training in %s", "bf16 autocast" if bf16 else "float32")
    model.train()
    stage: Stage | None = None
    wrapped: torch.nn.Module = model
    bar = progress.bar(total=total, initial=start, desc="train", unit="it") if ctx.rank == 0 else None
    window: dict[str, list[float]] = {}
    t_window, n_window = time.perf_counter(), 0
    last_save_t, done = time.perf_counter(), start
    prefetcher = _Prefetcher(data, conf, ctx.rank, total)
    try:
        for it in range(start + 1, total + 1):
            if stage_of(conf, it) != stage:
                stage = stage_of(conf, it)
                wrapped = _wrap_for_stage(model, stage, ctx, device)
                if bar is not None:
                    bar.set_description(f"train [{'1/2 L_3D' if stage == '3d' else '2/2 joint'}]")
            if tuner is not None and it % tuner.every == 0:
                n = tuner.choose()
                if n != torch.get_num_threads():
                    torch.set_num_threads(n)
            lr = learning_rate(conf, it)
            optimizer.param_groups[0]["lr"] = lr
            optimizer.param_groups[1]["lr"] = heatmap_learning_rate(conf, it)
            batch = prefetcher.get(it).to(device, channels_last=conf.channels_last)
            loss, parts = compute_losses(wrapped, batch, conf, stage, stride=stride, min_depth=min_depth, bf16=bf16)
            if not torch.isfinite(loss):
                raise PixvizError(f"the loss became {loss.item()} at iteration {it}; try a lower --lr")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), conf.grad_clip or float("inf"))
            optimizer.step()
            done = it

            values = {k: float(v.detach()) for k, v in parts.items()}
            values["total"], values["lr"], values["grad_norm"] = float(loss.detach()), lr, float(grad_norm)
            for k, v in values.items():
                window.setdefault(k, []).append(v)
            n_window += 1
            for h in hooks:
                h(it, stage, values, model)
            if bar is not None:
                bar.update(1)
                if it % 5 == 0 or it == total:
                    bar.set_postfix_str(" ".join(f"{k}={v:.4g}" for k, v in values.items()
                                                   if k not in ("total", "grad_norm")))
            if it % conf.log_every == 0 or it == total or stage_of(conf, it + 1) != stage:
                now = time.perf_counter()
                entry: dict[str, Any] = {"iteration": it, "stage": stage,
                                         "it_s": n_window / max(now - t_window, 1e-9)}
                entry.update({k: float(np.mean(v)) for k, v in window.items()})
                history.append(entry)
                _logger.info("it %d %s", it, entry)
                window, t_window, n_window = {}, now, 0
            if it < total and (it % conf.checkpoint_every == 0
                               or time.perf_counter() - last_save_t > conf.checkpoint_seconds):
                save(it)
                last_save_t = time.perf_counter()
    except KeyboardInterrupt:
        # Keep every finished step: the weights and optimizer state are those after iteration `done`.
        save(done)
        if bar is not None:
            bar.close()
        raise
    finally:
        prefetcher.close()
    if bar is not None:
        bar.close()
    save(total, finished=True)
    if ctx.active:
        dist.barrier()
    return out


def is_main_process() -> bool:
    return not dist.is_initialized() or dist.get_rank() == 0


def shutdown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def curve_summary(history: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """First and last logged value of each loss per stage: ``{stage: {"l_3d_first": ..., "l_3d_last": ...}}``."""
    out: dict[str, dict[str, float]] = {}
    for stage in ("3d", "joint"):
        rows = [h for h in history if h.get("stage") == stage]
        if not rows:
            continue
        d: dict[str, float] = {"it_s": float(np.median([r["it_s"] for r in rows]))}
        for k in ("l_3d", "l_rep", "l_sim"):
            vals = [r[k] for r in rows if k in r]
            if vals:
                d[f"{k}_first"], d[f"{k}_last"] = float(vals[0]), float(vals[-1])
        out[stage] = d
    return out


def summarize(out: Path, scene_dir: Path, *, device: str = "auto") -> str:
    """A few lines on a finished training: the losses at the start and end of each stage, the speed, and the
    median scene-coordinate error (test images with GT depth, else train images)."""
    from pixviz.core.checkpoint import load_checkpoint
    from pixviz.train.coord_eval import coord_errors, default_eval_names

    scene = load_scene(scene_dir)
    model, meta = load_checkpoint(out, scene=scene, device=resolve_device(device))
    lines = [f"train: {meta['iteration']} {'head steps' if meta.get('stage') == 'head' else 'iterations'} -> {out}"]
    minutes = (meta.get("extra") or {}).get("mapping_minutes")
    if minutes:
        lines.append("  mapping minutes: " + ", ".join(f"{k} {v:.1f}" for k, v in minutes.items())
                     + f" (total {sum(minutes.values()):.1f})")
    head = [h for h in meta.get("history", []) if h.get("stage") == "head"]
    if head:
        lines.append(f"  head: reprojection median {head[0]['rep_med_px']:.4g} -> {head[-1]['rep_med_px']:.4g} px, "
                     f"under 10 px {head[0]['under_10px']:.0%} -> {head[-1]['under_10px']:.0%}, "
                     f"l_3d {head[0]['l_3d']:.4g} -> {head[-1]['l_3d']:.4g}")
    for stage, d in curve_summary(meta.get("history", [])).items():
        parts = [f"{k} {d[k + '_first']:.4g} -> {d[k + '_last']:.4g}" for k in ("l_3d", "l_rep", "l_sim")
                 if k + "_first" in d]
        lines.append(f"  stage {stage}: " + ", ".join(parts) + f" ({d['it_s']:.2f} it/s)")
    names, what = default_eval_names(scene)
    try:
        ce = coord_errors(model, scene, names)
        extent = scene.extent()
        rel = f" ({100 * ce.median / extent:.2f}% of the scene extent)" if extent > 0 else ""
        lines.append(f"  median scene-coordinate error: {ce.median:.4g}{rel} on {len(ce.per_image_median)} {what}")
    except PixvizError as e:
        lines.append(f"  scene-coordinate error: n/a ({e.message})")
    return "\n".join(lines)
