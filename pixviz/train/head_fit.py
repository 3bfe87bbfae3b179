"""Fitting the coordinate head on a :class:`~pixviz.train.pixel_buffer.PixelBuffer` (ACE's recipe, re-derived).

Each step draws ``batch`` rows at random from the whole buffer (pixels of hundreds of views at once: the
gradients are decorrelated, unlike an image batch) and minimises, per row:

- the reprojection error under the GT pose, in original-image pixels, through a tanh clamp whose threshold
  shrinks from ``rep_max_px`` to ``rep_min_px`` over training (``tau(p) = min + (max - min) sqrt(1 - p^2)``: wide
  while the coordinates are far off, sharp at the end);
- for predictions no reprojection can correct (behind or too near the camera, too far, or more than
  ``rep_valid_px`` off), the distance to the point at the buffer's median depth on the pixel's ray;
- where the pixel observes an SfM point, ``lambda_3d`` times the distance to it.

``lambda_rep`` weighs the first two terms (0: the 3D distance alone).

Distances in 3D are turned into pixels at the median depth (``focal / depth_ref`` pixels per scene unit), so
the terms share one unit and ``lambda_3d = 1`` weighs a metre as the pixels it spans at a typical depth.
AdamW with a one-cycle learning rate (peak ``lr``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from pixviz.core.network import PixSelectNet
from pixviz.train.pixel_buffer import PixelBuffer
from pixviz.util import progress

_logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class HeadFit:
    """Settings of :func:`fit_head` (the ``head_*`` fields of :class:`pixviz.train.presets.TrainConfig`)."""

    iters: int = 4000
    batch: int = 4096
    lr: float = 2e-3
    weight_decay: float = 0.01
    rep_max_px: float = 50.0
    rep_min_px: float = 1.0
    rep_valid_px: float = 1000.0
    min_depth: float = 0.1  # scene units
    max_depth: float = 1000.0
    lambda_3d: float = 1.0
    lambda_rep: float = 1.0  # the reprojection (and pull) term; 0: L_3D alone, on the rows with an SfM point
    seed: int = 0
    log_every: int = 50


def clamp_px(fit: HeadFit, progress_01: float) -> float:
    """The tanh clamp's threshold at a point of training (0: start, 1: end)."""
    p = min(max(progress_01, 0.0), 1.0)
    return fit.rep_min_px + (fit.rep_max_px - fit.rep_min_px) * math.sqrt(1.0 - p * p)


def mapping_loss(xyz_N3: torch.Tensor, rows: dict[str, torch.Tensor], fit: HeadFit, *, tau_px: float,
                 depth_ref: float) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The head's loss on a batch of predicted coordinates (see the module doc) and its parts."""
    R, t, ray, focal = rows["R_N33"], rows["t_N3"], rows["ray_N2"], rows["focal_N"]
    cam_N3 = torch.einsum("nij,nj->ni", R, xyz_N3) + t
    z = cam_N3[:, 2]
    proj_N2 = cam_N3[:, :2] / z.clamp_min(1e-6)[:, None]
    err_px = focal * torch.linalg.vector_norm(proj_N2 - ray, dim=1)
    valid = (z > fit.min_depth) & (z < fit.max_depth) & (err_px < fit.rep_valid_px)
    px_per_unit = focal / depth_ref
    target_N3 = torch.cat([ray, torch.ones_like(ray[:, :1])], dim=1) * depth_ref
    pull = px_per_unit * torch.linalg.vector_norm(cam_N3 - target_N3, dim=1)
    rep = tau_px * torch.tanh(err_px / tau_px)
    l_pix = torch.where(valid, rep, pull).mean()
    has = torch.isfinite(rows["xyz_N3"]).all(dim=1)
    zero = xyz_N3.sum() * 0.0
    l_3d = (torch.linalg.vector_norm(xyz_N3[has] - rows["xyz_N3"][has], dim=1)).mean() if has.any() else zero
    l3d_px = (px_per_unit[has].mean() * l_3d) if has.any() else zero
    total = fit.lambda_rep * l_pix + fit.lambda_3d * l3d_px
    parts = {"l_pix": l_pix.detach(), "l_3d": l_3d.detach(), "valid": valid.float().mean(),
             "rep_med_px": err_px.detach().median(), "under_10px": (err_px < 10).float().mean()}
    return total, parts


OnHeadStep = Callable[[int, dict[str, float]], None]


def fit_head(model: PixSelectNet, buf: PixelBuffer, fit: HeadFit, *, on_log: OnHeadStep | None = None
             ) -> list[dict[str, Any]]:
    """Train ``model.coord_head`` (only it) on ``buf``; returns the curve (one entry every ``log_every``)."""
    head = model.coord_head
    if head is None:
        raise ValueError("the model has no coordinate head (head_width 0)")
    if len(buf) == 0:
        raise ValueError("the buffer is empty")
    if head.standardize:  # statistics of (up to) 200k rows
        sample = buf.feat_ND[torch.randperm(len(buf), generator=torch.Generator().manual_seed(fit.seed))[:200_000]]
        sample = sample.float()
        head.in_mean.copy_(sample.mean(0))
        head.in_std.copy_(sample.std(0).clamp_min(1e-3))
    head.train()
    opt = torch.optim.AdamW(head.parameters(), lr=fit.lr, weight_decay=fit.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=fit.lr, total_steps=max(fit.iters, 1),
                                                pct_start=0.1, div_factor=10.0, final_div_factor=20.0)
    gen = torch.Generator().manual_seed(fit.seed)
    history: list[dict[str, Any]] = []
    window: dict[str, list[float]] = {}
    t0, t_probe = time.perf_counter(), 0.0  # minutes count the fit, not the caller's probes
    bar = progress.bar(total=fit.iters, desc="mapping [2/2 head]", unit="it")
    try:
        for it in range(1, fit.iters + 1):
            idx = torch.randint(len(buf), (min(fit.batch, len(buf)),), generator=gen)  # drawn on the CPU: one seed, one batch order on any device
            rows = buf.rows(idx.to(buf.feat_ND.device))
            xyz = model.head_coords(rows["feat_ND"])
            tau = clamp_px(fit, (it - 1) / max(fit.iters - 1, 1))
            loss, parts = mapping_loss(xyz, rows, fit, tau_px=tau, depth_ref=buf.depth_ref)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"the head's loss became {loss.item()} at step {it}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            for k, v in {"total": loss.detach(), **parts}.items():
                window.setdefault(k, []).append(float(v))
            bar.update(1)
            if it % fit.log_every == 0 or it == fit.iters:
                entry: dict[str, Any] = {"iteration": it, "stage": "head", "tau_px": tau,
                                         "lr": float(opt.param_groups[0]["lr"]),
                                         "minutes": (time.perf_counter() - t0 - t_probe) / 60.0}
                entry.update({k: float(np.mean(v)) for k, v in window.items()})
                history.append(entry)
                window = {}
                bar.set_postfix_str(f"rep={entry['rep_med_px']:.3g}px <10px={entry['under_10px']:.2f} "
                                    f"l_3d={entry['l_3d']:.3g}")
                if on_log is not None:
                    tp = time.perf_counter()
                    on_log(it, entry)
                    t_probe += time.perf_counter() - tp
    finally:
        bar.close()
    head.eval()
    return history
