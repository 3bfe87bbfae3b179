"""Fitting the heatmap head on a pretrained backbone's cached features (PixSelect's heatmap loss, no encoder pass).

The backbone is frozen, so its feature map of each train view is computed once (``passes`` views of each image:
the first as it is, the others augmented as in :func:`pixviz.train.dataset.make_sample`) and kept in float16,
with the view's reference heatmap (1 at the cells holding a projected SfM point the view observes, 0 elsewhere).
Each step draws ``batch`` cached views at random and minimises the paper's L_sim (cosine similarity of N x N
patches) plus ``lambda_peak`` times R2D2's peakiness (:mod:`pixviz.core.losses`), with AdamW and a cosine decay.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pixviz.core.losses import keypoint_heatmap, peak_loss, sim_loss
from pixviz.core.network import PixSelectNet
from pixviz.train.dataset import AugmentConfig, TrainingSet, make_sample
from pixviz.util import progress


@dataclass(frozen=True)
class HeatFit:
    """Settings of :func:`fit_heatmap` (the ``heat_*`` fields of :class:`pixviz.train.presets.TrainConfig`)."""

    iters: int = 1500
    batch: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-4
    sim_patch: int = 4
    lambda_peak: float = 0.5
    seed: int = 0
    log_every: int = 50


@dataclass
class HeatCache:
    """Frozen features and reference heatmaps of train views: lists of ``(C, h, w)`` float16 and ``(1, h, w)``."""

    feats: list[torch.Tensor]
    refs: list[torch.Tensor]

    def __len__(self) -> int:
        return len(self.feats)


def build_heat_cache(model: PixSelectNet, data: TrainingSet, *, passes: int, aug: AugmentConfig,
                     seed: int = 0) -> HeatCache:
    """``passes`` views of every image of ``data`` through the frozen backbone (see the module doc)."""
    if model.backbone is None:
        raise ValueError("the heatmap head is fitted on a pretrained backbone only")
    rng = np.random.default_rng(seed + 1)
    stride = model.conf.output_stride
    device = next(model.parameters()).device
    feats, refs = [], []
    bar = progress.bar(total=passes * len(data.images), desc="mapping [heatmap features]", unit="view")
    try:
        with torch.no_grad():  # not inference_mode: the cached maps are the head's inputs in autograd
            for p in range(passes):
                for im in data.images:
                    s = make_sample(im, rng, aug if p > 0 else None)
                    image = torch.from_numpy(s.rgb_hw3).permute(2, 0, 1)[None].to(device)
                    f = model.backbone(image)["feats_B64hw"]
                    h, w = f.shape[-2:]
                    uv = torch.from_numpy(s.uv_N2.astype(np.float32))[None].to(device)
                    ref = keypoint_heatmap(uv, torch.ones(uv.shape[:2], dtype=torch.bool, device=device), h, w, stride)
                    feats.append(f[0].to(torch.float16))
                    refs.append(ref[0])
                    bar.update(1)
    finally:
        bar.close()
    return HeatCache(feats, refs)


def fit_heatmap(model: PixSelectNet, cache: HeatCache, fit: HeatFit) -> list[dict[str, Any]]:
    """Train ``model.heat_head`` (only it) on ``cache``; returns the curve (one entry every ``log_every``)."""
    if len(cache) == 0:
        raise ValueError("the heatmap cache is empty")
    head = model.heat_head
    for p in head.parameters():
        p.requires_grad_(True)
    head.train()
    opt = torch.optim.AdamW(head.parameters(), lr=fit.lr, weight_decay=fit.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(fit.iters, 1), eta_min=fit.lr * 0.05)
    gen = torch.Generator().manual_seed(fit.seed)
    history: list[dict[str, Any]] = []
    window: dict[str, list[float]] = {}
    t0 = time.perf_counter()
    bar = progress.bar(total=fit.iters, desc="mapping [heatmap head]", unit="it")
    try:
        for it in range(1, fit.iters + 1):
            idx = torch.randint(len(cache), (min(fit.batch, len(cache)),), generator=gen).tolist()
            l_sim = l_peak = 0.0
            for i in idx:  # views may differ in size (cameras of several sizes): one at a time
                heat = torch.sigmoid(head(cache.feats[i][None]))
                ref = cache.refs[i][None]
                l_sim = l_sim + sim_loss(heat, ref, fit.sim_patch)
                l_peak = l_peak + peak_loss(heat, ref, fit.sim_patch)
            l_sim, l_peak = l_sim / len(idx), l_peak / len(idx)
            loss = l_sim + fit.lambda_peak * l_peak
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            for k, v in {"total": loss, "l_sim": l_sim, "l_peak": l_peak}.items():
                window.setdefault(k, []).append(float(v.detach()))
            bar.update(1)
            if it % fit.log_every == 0 or it == fit.iters:
                entry: dict[str, Any] = {"iteration": it, "stage": "heatmap", "lr": float(opt.param_groups[0]["lr"]),
                                         "minutes": (time.perf_counter() - t0) / 60.0}
                entry.update({k: float(np.mean(v)) for k, v in window.items()})
                history.append(entry)
                window = {}
                bar.set_postfix_str(f"l_sim={entry['l_sim']:.3f} l_peak={entry['l_peak']:.3f}")
    finally:
        bar.close()
    head.eval()
    return history
