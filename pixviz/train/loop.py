"""Training a :class:`pixviz.core.network.PixSelectNet` on a scene's SfM model.

Two stages (SPEC.md): stage ``3d`` with L_3D only (the heatmap branch is frozen and not even run), then stage
``joint`` with ``lambda_sim * L_sim + lambda_rep * L_rep + lambda_3d * L_3D`` (:mod:`.step`). Adam (0.9, 0.999,
1e-8) with weight decay; the learning rate, its schedule (:mod:`.schedule`), batch size and iteration counts come
per network config (:data:`pixviz.train.presets.TRAIN_PRESETS`; the measurements behind the ``cpu`` preset are in
docs/training.md).

Every iteration draws its images and augmentation from ``numpy.random.default_rng([seed, iteration, rank])``, so
a run resumed from a checkpoint (weights, optimizer state, iteration, curve) continues exactly as if it had not
stopped. Under ``torchrun`` (``WORLD_SIZE`` > 1) training is data-parallel (:mod:`.distributed`); rank 0 writes
checkpoints and the progress bar.

Hooks: ``on_step(iteration, stage, losses, model)`` runs after every optimizer step. With ``--rerun`` rank 0 adds
the callable of :func:`pixviz.rerun_log.training_hook` (``scene=..., training_set=..., out=...``), which records
the curves and a probe image. The model has no dropout or batch norm, so a hook may run a probe image through it
under ``torch.no_grad()`` without ``eval()``.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from pixviz.core.checkpoint import check_scene, read_checkpoint, save_checkpoint
from pixviz.core.inference import resolve_device
from pixviz.core.network import NetConfig, PixSelectNet, get_config
from pixviz.data.scene import Scene, load_scene
from pixviz.rerun_log import training_hook
from pixviz.train.dataset import TrainingSet
from pixviz.train.distributed import DistContext, init_distributed, wrap_for_stage
from pixviz.train.precision import use_bf16
from pixviz.train.presets import TrainConfig
from pixviz.train.schedule import Stage, heatmap_learning_rate, learning_rate, stage_of
from pixviz.train.step import Prefetcher, compute_losses
from pixviz.util import progress
from pixviz.util.cpu_threads import ThreadTuner
from pixviz.util.errors import PixvizError

_logger = logging.getLogger(__name__)

OnStep = Callable[[int, str, dict[str, float], PixSelectNet], Any]


def main(conf: TrainConfig, scene_dir: Path, out: Path, *, resume: bool = False, on_step: OnStep | None = None,
         net_conf: NetConfig | None = None) -> Path:
    """Train on ``scene_dir`` and write the checkpoint ``out``; returns ``out``.

    Args:
        conf: Settings (start from :func:`pixviz.train.presets.preset`).
        scene_dir: A mapped scene (its train images need SfM observations).
        out: The checkpoint file, rewritten atomically during training and at the end.
        resume: Continue from ``out`` if it exists (same scene and network config required).
        on_step: Called after every optimizer step on every rank as ``on_step(iteration, stage, losses, model)``
            with the losses as floats (``l_3d``, ``l_rep``, ``l_sim`` in stage joint, ``total``, ``lr``,
            ``grad_norm``) and the unwrapped model (in train mode: don't change it).
        net_conf: A network config not in :data:`pixviz.core.network.CONFIGS` (for experiments); default
            ``CONFIGS[conf.config]``.
    """
    out = Path(out)
    if conf.mapping == "buffer" or conf.backbone != "own":
        raise ValueError("buffer mapping is pixviz.train.mapping.main's to run, not the end-to-end loop's")
    device, ctx = _device_and_ranks(conf)
    tuner = ThreadTuner(ctx.local_world) if conf.num_threads <= 0 else None
    torch.set_num_threads(conf.num_threads if tuner is None else tuner.initial())
    net_conf = _checked_net_config(conf, net_conf)

    scene = load_scene(scene_dir)
    ck = _checkpoint_to_resume(out, scene, net_conf) if resume else None
    data = TrainingSet(scene, net_conf)
    mean, scale = data.normalization()
    min_depth = conf.rep_min_depth * data.median_depth()
    torch.manual_seed(conf.seed)
    model = PixSelectNet(net_conf, torch.as_tensor(mean), scale).to(device)
    if conf.channels_last:
        model = model.to(memory_format=torch.channels_last)
    optimizer = _optimizer(model, conf)
    start, history = _resume(ck, model, optimizer, out, resume=resume, rank=ctx.rank)
    run = _Run(conf, ctx, scene, data, out, model, optimizer, history, min_depth, scene.fingerprint())

    hooks = [h for h in (on_step,) if h is not None]
    if conf.rerun and ctx.rank == 0:
        hooks.append(training_hook(scene=scene, training_set=data, out=out))
    if start >= conf.total_iters:
        if ctx.rank == 0:
            print(f"pixviz train: {out} has already done {start} of {conf.total_iters} iterations", file=sys.stderr)
            run.save(start, finished=True)
        return out

    _train(run, device, start, hooks, tuner)
    run.save(conf.total_iters, finished=True)
    if ctx.active:
        dist.barrier()
    return out


def _net_config_of(ck: dict[str, Any]) -> NetConfig | None:
    try:
        return NetConfig.from_dict(dict(ck["net_config"]))
    except (TypeError, ValueError):
        return None


# --- setting up -------------------------------------------------------------------------------------------------
def _device_and_ranks(conf: TrainConfig) -> tuple[torch.device, DistContext]:
    """The device (under DDP on GPUs: this process's GPU) and the process group, joined when there is one."""
    device = resolve_device(conf.device)
    ctx = init_distributed(device)
    if ctx.active and device.type == "cuda":
        device = torch.device("cuda", ctx.local_rank)
        torch.cuda.set_device(device)
    return device, ctx


def _checked_net_config(conf: TrainConfig, net_conf: NetConfig | None) -> NetConfig:
    """``net_conf`` or the preset's network; refuses an unknown network and negative counts."""
    try:
        net_conf = net_conf or get_config(conf.config)
    except ValueError as e:
        raise PixvizError(str(e)) from None
    if conf.iters_3d < 0 or conf.iters_joint < 0 or conf.batch_size < 1:
        raise PixvizError("iteration counts must be >= 0 and the batch size >= 1")
    return net_conf


def _checkpoint_to_resume(out: Path, scene: Scene, net_conf: NetConfig) -> dict[str, Any] | None:
    """``out``'s contents when it exists, checked to be of ``scene`` and ``net_conf``."""
    if not out.is_file():
        return None
    ck = read_checkpoint(out)
    check_scene(ck, scene, out)
    if _net_config_of(ck) != net_conf:
        raise PixvizError(f"checkpoint's network config {ck['net_config'].get('name')!r} differs from "
                          f"{net_conf.name!r}: resume with the config it was trained with", path=out)
    return ck


def _optimizer(model: PixSelectNet, conf: TrainConfig) -> torch.optim.Adam:
    """Adam over two parameter groups, encoder + coordinates and the heatmap branch (each with its learning rate)."""
    heat_ids = {id(p) for p in model.heatmap_branch.parameters()}
    groups = [{"params": [p for p in model.parameters() if id(p) not in heat_ids]},  # encoder + coordinates
              {"params": list(model.heatmap_branch.parameters())}]
    return torch.optim.Adam(groups, lr=conf.lr, betas=(0.9, 0.999), eps=1e-8, weight_decay=conf.weight_decay)


def _resume(ck: dict[str, Any] | None, model: PixSelectNet, optimizer: torch.optim.Optimizer, out: Path, *,
            resume: bool, rank: int) -> tuple[int, list[dict[str, Any]]]:
    """Load ``ck``'s weights and optimizer state; ``(iterations done, curve so far)``, ``(0, [])`` without one."""
    if ck is None:
        if resume:
            _logger.info("--resume: %s does not exist yet, starting from scratch", out)
        elif out.exists() and rank == 0:
            _logger.warning("overwriting %s", out)
        return 0, []
    model.load_state_dict(ck["model"])
    if ck.get("optimizer") is not None:
        if len(ck["optimizer"]["param_groups"]) != len(optimizer.param_groups):
            raise PixvizError("the checkpoint's optimizer state is from an older pixviz (one parameter group): "
                              "it cannot be resumed; train anew", path=out)
        optimizer.load_state_dict(ck["optimizer"])
    start = int(ck["iteration"])
    if rank == 0:
        print(f"pixviz train: resuming {out} at iteration {start}", file=sys.stderr)
    return start, list(ck.get("history", []))


@dataclass
class _Run:
    """One training run: what it trains, and what its checkpoint holds."""

    conf: TrainConfig
    ctx: DistContext
    scene: Scene
    data: TrainingSet
    out: Path
    model: PixSelectNet
    optimizer: torch.optim.Optimizer
    history: list[dict[str, Any]]
    min_depth: float
    fingerprint: str

    def save(self, iteration: int, finished: bool = False) -> None:
        """Rewrite the checkpoint (on rank 0; the others return)."""
        if self.ctx.rank != 0:
            return
        save_checkpoint(self.out, self.model, scene_fingerprint=self.fingerprint, iteration=iteration,
                        stage=stage_of(self.conf, max(iteration, 1)), finished=finished, optimizer=self.optimizer,
                        train_config=dataclasses.asdict(self.conf), history=self.history,
                        scene_root=str(self.scene.root),
                        extra={"num_images": len(self.data), "num_observations": self.data.num_observations,
                               "min_depth": self.min_depth})


# --- the iterations ---------------------------------------------------------------------------------------------
def _train(run: _Run, device: torch.device, start: int, hooks: list[OnStep], tuner: ThreadTuner | None) -> None:
    """Iterations ``start + 1`` to the last, saving as configured; on Ctrl-C saves the last finished step."""
    conf, model, rank, total = run.conf, run.model, run.ctx.rank, run.conf.total_iters
    bf16 = use_bf16(conf, device)
    _logger.info("training in %s", "bf16 autocast" if bf16 else "float32")
    model.train()
    stage: Stage | None = None
    wrapped: torch.nn.Module = model
    bar = progress.bar(total=total, initial=start, desc="train", unit="it") if rank == 0 else None
    window = _LogWindow()
    last_save_t, done = time.perf_counter(), start
    prefetcher = Prefetcher(run.data, conf, rank, total)
    try:
        for it in range(start + 1, total + 1):
            if stage_of(conf, it) != stage:
                stage = stage_of(conf, it)
                wrapped = wrap_for_stage(model, stage, run.ctx, device)
                if bar is not None:
                    bar.set_description(f"train [{'1/2 L_3D' if stage == '3d' else '2/2 joint'}]")
            if tuner is not None and it % tuner.every == 0:
                n = tuner.choose()
                if n != torch.get_num_threads():
                    torch.set_num_threads(n)
            batch = prefetcher.get(it).to(device, channels_last=conf.channels_last)
            values = _optimizer_step(run, wrapped, batch, stage, it, bf16)
            done = it
            window.add(values)
            for h in hooks:
                h(it, stage, values, model)
            if bar is not None:
                bar.update(1)
                if it % 5 == 0 or it == total:
                    bar.set_postfix_str(" ".join(f"{k}={v:.4g}" for k, v in values.items()
                                                   if k not in ("total", "grad_norm")))
            if it % conf.log_every == 0 or it == total or stage_of(conf, it + 1) != stage:
                run.history.append(window.entry(it, stage))
            if it < total and (it % conf.checkpoint_every == 0
                               or time.perf_counter() - last_save_t > conf.checkpoint_seconds):
                run.save(it)
                last_save_t = time.perf_counter()
    except KeyboardInterrupt:
        # Keep every finished step: the weights and optimizer state are those after iteration `done`.
        run.save(done)
        if bar is not None:
            bar.close()
        raise
    finally:
        prefetcher.close()
    if bar is not None:
        bar.close()


def _optimizer_step(run: _Run, wrapped: torch.nn.Module, batch: Any, stage: Stage, it: int,
                    bf16: bool) -> dict[str, float]:
    """Iteration ``it``'s update; its losses as floats, with ``total``, ``lr`` and ``grad_norm``."""
    conf, optimizer = run.conf, run.optimizer
    lr = learning_rate(conf, it)
    optimizer.param_groups[0]["lr"] = lr
    optimizer.param_groups[1]["lr"] = heatmap_learning_rate(conf, it)
    loss, parts = compute_losses(wrapped, batch, conf, stage, stride=run.model.conf.output_stride,
                                 min_depth=run.min_depth, bf16=bf16)
    if not torch.isfinite(loss):
        raise PixvizError(f"the loss became {loss.item()} at iteration {it}; try a lower --lr")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(run.model.parameters(), conf.grad_clip or float("inf"))
    optimizer.step()
    values = {k: float(v.detach()) for k, v in parts.items()}
    values["total"], values["lr"], values["grad_norm"] = float(loss.detach()), lr, float(grad_norm)
    return values


class _LogWindow:
    """The step values since the last curve entry, averaged into the next one with the speed over the window."""

    def __init__(self) -> None:
        self.values: dict[str, list[float]] = {}
        self.t0, self.n = time.perf_counter(), 0

    def add(self, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.values.setdefault(k, []).append(v)
        self.n += 1

    def entry(self, iteration: int, stage: Stage) -> dict[str, Any]:
        """The curve entry of the window that ends at ``iteration`` (logged); starts the next window."""
        now = time.perf_counter()
        entry: dict[str, Any] = {"iteration": iteration, "stage": stage, "it_s": self.n / max(now - self.t0, 1e-9)}
        entry.update({k: float(np.mean(v)) for k, v in self.values.items()})
        _logger.info("it %d %s", iteration, entry)
        self.values, self.t0, self.n = {}, now, 0
        return entry
