"""One training step's pieces: the batch of an iteration (built ahead in a thread) and the losses of a stage."""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np
import torch

from pixviz.core.losses import coord_loss, keypoint_heatmap, peak_loss, reprojection_loss, sample_at, sim_loss
from pixviz.train.dataset import TrainingSet, collate, make_sample
from pixviz.train.presets import TrainConfig
from pixviz.train.schedule import Stage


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


class Prefetcher:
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
