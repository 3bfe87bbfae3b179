"""The two training stages and the learning-rate schedule (warm-up, cosine; the heatmap branch's own restart)."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from pixviz.train.presets import TrainConfig

Stage = Literal["3d", "joint"]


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


def stage_of(conf: TrainConfig, iteration: int) -> Stage:
    return "3d" if iteration <= conf.iters_3d else "joint"
