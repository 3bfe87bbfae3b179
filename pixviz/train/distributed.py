"""Data-parallel training under ``torchrun`` (``WORLD_SIZE`` > 1): the process group (gloo on CPUs, NCCL on GPUs),
the ranks, and the model wrapped in DistributedDataParallel per stage."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from pixviz.core.network import PixSelectNet
from pixviz.train.schedule import Stage

_logger = logging.getLogger(__name__)


@dataclass
class DistContext:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    local_world: int = 1

    @property
    def active(self) -> bool:
        return self.world > 1


def init_distributed(device: torch.device) -> DistContext:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext()
    ctx = DistContext(int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0")),
                      int(os.environ.get("LOCAL_WORLD_SIZE", str(world))))
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend)
        _logger.info("distributed: rank %d of %d (%s)", ctx.rank, ctx.world, backend)
    return ctx


def wrap_for_stage(model: PixSelectNet, stage: Stage, ctx: DistContext, device: torch.device) -> torch.nn.Module:
    """Freeze the heatmap branch in stage ``3d``; wrap in DDP (which only syncs parameters that need grads)."""
    for p in model.heatmap_branch.parameters():
        p.requires_grad_(stage == "joint")
    if not ctx.active:
        return model
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


def is_main_process() -> bool:
    return not dist.is_initialized() or dist.get_rank() == 0


def shutdown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
