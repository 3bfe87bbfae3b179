"""PixSelect's training losses: L_sim (heatmap), L_3D (scene coordinates), L_rep (reprojection), and an optional
peakiness term for the heatmap's scale (:func:`peak_loss`).

Keypoints come padded to ``K`` per image with a mask; every mean is over the valid keypoints of the whole batch.
Pixel coordinates follow the COLMAP convention in network-input pixels; the prediction at a keypoint is read from
the coordinate map bilinearly (:func:`sample_at`), with output cell ``(i, j)`` standing for the pixel
``((j + 0.5) * stride, (i + 0.5) * stride)`` -- the same reading inference uses.
"""

from __future__ import annotations

import logging
from typing import Literal

import torch
import torch.nn.functional as F

_logger = logging.getLogger(__name__)

EPS = 1e-6


def sample_at(map_BChw: torch.Tensor, uv_BK2: torch.Tensor, stride: int) -> torch.Tensor:
    """Bilinear read of a map at input-pixel positions: ``(B, K, C)``; border values outside."""
    h, w = map_BChw.shape[-2:]
    # Map coordinate x_m = u / stride (cell centres at j + 0.5); align_corners=False normalizes x_m / w.
    grid = torch.stack([2.0 * uv_BK2[..., 0] / (stride * w) - 1.0,
                        2.0 * uv_BK2[..., 1] / (stride * h) - 1.0], dim=-1)
    out = F.grid_sample(map_BChw, grid.unsqueeze(1).to(map_BChw.dtype), mode="bilinear",
                        padding_mode="border", align_corners=False)  # B, C, 1, K
    return out[:, :, 0].transpose(1, 2)


def _masked_mean(values_BK: torch.Tensor, mask_BK: torch.Tensor) -> torch.Tensor:
    m = mask_BK.to(values_BK.dtype)
    return (values_BK * m).sum() / m.sum().clamp_min(1.0)


def _norm(x: torch.Tensor, eps: float) -> torch.Tensor:
    """Euclidean norm over the last axis, smooth at 0 (gradient-safe)."""
    return torch.sqrt((x * x).sum(-1) + eps * eps)


def coord_loss(pred_xyz_BK3: torch.Tensor, gt_xyz_BK3: torch.Tensor, mask_BK: torch.Tensor) -> torch.Tensor:
    """L_3D: mean Euclidean distance (scene units) between predicted and SfM coordinates at the keypoints."""
    return _masked_mean(_norm(pred_xyz_BK3 - gt_xyz_BK3, EPS), mask_BK)


def project_points(xyz_BK3: torch.Tensor, K_B33: torch.Tensor, pose_B44: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """World points to pixels with a world-to-camera pose: ``(uv_BK2, depth_BK)`` (no clamping)."""
    R, t = pose_B44[:, :3, :3], pose_B44[:, :3, 3]
    cam_BK3 = torch.einsum("bij,bkj->bki", R, xyz_BK3) + t[:, None]
    depth_BK = cam_BK3[..., 2]
    img_BK3 = torch.einsum("bij,bkj->bki", K_B33, cam_BK3)
    return img_BK3[..., :2] / depth_BK[..., None], depth_BK


def reprojection_loss(pred_xyz_BK3: torch.Tensor, uv_BK2: torch.Tensor, K_B33: torch.Tensor,
                      pose_B44: torch.Tensor, mask_BK: torch.Tensor, *, gt_xyz_BK3: torch.Tensor | None = None,
                      min_depth: float = 0.1, max_reproj: float = 1000.0,
                      soft_clamp: float | None = None) -> torch.Tensor:
    """L_rep: mean reprojection distance in pixels under the GT pose and intrinsics.

    Robust as in DSAC*: where a prediction lies closer than ``min_depth`` to the camera (or behind it), or
    reprojects more than ``max_reproj`` pixels off, its term is the 3D distance to ``gt_xyz_BK3`` instead (when
    given; else the depth is clamped to ``min_depth`` and the pixel error capped at ``max_reproj``). The switch
    makes the loss finite everywhere and still pulls such points in front of the camera. With ``soft_clamp``
    ``c``, errors ``e > c`` count as ``sqrt(c * e)`` (DSAC*'s soft clamp: large errors pull less).
    """
    R, t = pose_B44[:, :3, :3], pose_B44[:, :3, 3]
    cam_BK3 = torch.einsum("bij,bkj->bki", R, pred_xyz_BK3) + t[:, None]
    depth_BK = cam_BK3[..., 2]
    safe_depth_BK = depth_BK.clamp_min(min_depth)
    img_BK3 = torch.einsum("bij,bkj->bki", K_B33, torch.cat([cam_BK3[..., :2], safe_depth_BK[..., None]], dim=-1))
    uv_pred_BK2 = img_BK3[..., :2] / safe_depth_BK[..., None]
    err_BK = _norm(uv_pred_BK2 - uv_BK2, EPS)
    valid_BK = (depth_BK >= min_depth) & (err_BK <= max_reproj)
    if soft_clamp is not None and soft_clamp > 0:
        err_BK = torch.where(err_BK > soft_clamp, torch.sqrt(soft_clamp * err_BK.clamp_min(soft_clamp)), err_BK)
    if gt_xyz_BK3 is not None:
        fallback_BK = _norm(pred_xyz_BK3 - gt_xyz_BK3, EPS)
    else:
        fallback_BK = err_BK.clamp_max(max_reproj)
    return _masked_mean(torch.where(valid_BK, err_BK, fallback_BK), mask_BK)


def sim_loss(heat_B1hw: torch.Tensor, ref_B1hw: torch.Tensor, patch: int = 4,
             empty: Literal["zero", "ignore"] = "zero") -> torch.Tensor:
    """L_sim: 1 - mean cosine similarity of predicted and reference heatmaps over non-overlapping N x N patches.

    Partial patches at the right and bottom border count with the cells they have. A reference patch with no
    keypoint has no direction to compare with: with ``empty="zero"`` its similarity is ``1 - mean(pred)`` (1 for
    an all-zero prediction, falling with the predicted mass: it teaches the heatmap to be low where nothing is
    reliable, e.g. sky); with ``empty="ignore"`` such patches are left out of the mean. Never NaN.
    """
    pool = lambda x: F.avg_pool2d(x, patch, stride=patch, ceil_mode=True)  # noqa: E731
    pr, pp, rr = pool(heat_B1hw * ref_B1hw), pool(heat_B1hw * heat_B1hw), pool(ref_B1hw * ref_B1hw)
    cos = pr / (torch.sqrt(pp * rr + EPS * EPS))
    nonempty = rr > 0
    if empty == "zero":
        sim = torch.where(nonempty, cos, 1.0 - pool(heat_B1hw))
        return 1.0 - sim.mean()
    if empty == "ignore":
        n = nonempty.sum()
        if n == 0:
            return heat_B1hw.sum() * 0.0
        return 1.0 - (cos * nonempty).sum() / n
    raise ValueError(f"empty must be 'zero' or 'ignore', not {empty!r}")


def peak_loss(heat_B1hw: torch.Tensor, ref_B1hw: torch.Tensor, patch: int = 4) -> torch.Tensor:
    """1 - mean over the N x N patches that hold keypoints of ``max(pred) - mean(pred)`` (R2D2's peakiness).

    Cosine similarity is blind to the heatmap's scale; this term lifts each keypoint patch's peak towards 1, so
    that scores are comparable across images (thresholds like 0.7 mean something). Empty reference patches are
    left to :func:`sim_loss`. 1.0 (no gradient) when no patch holds a keypoint.
    """
    mx = F.max_pool2d(heat_B1hw, patch, stride=patch, ceil_mode=True)
    mean = F.avg_pool2d(heat_B1hw, patch, stride=patch, ceil_mode=True)
    nonempty = (F.max_pool2d(ref_B1hw, patch, stride=patch, ceil_mode=True) > 0).to(heat_B1hw.dtype)
    n = nonempty.sum()
    if n == 0:
        return heat_B1hw.sum() * 0.0 + 1.0
    return 1.0 - ((mx - mean) * nonempty).sum() / n


def keypoint_heatmap(uv_BK2: torch.Tensor, mask_BK: torch.Tensor, h: int, w: int, stride: int) -> torch.Tensor:
    """Reference heatmap ``(B, 1, h, w)``: 1 at the output cells holding a keypoint, 0 elsewhere."""
    B = uv_BK2.shape[0]
    ref = torch.zeros(B, h * w, dtype=torch.float32, device=uv_BK2.device)
    j = torch.floor(uv_BK2[..., 0] / stride).long()
    i = torch.floor(uv_BK2[..., 1] / stride).long()
    ok = mask_BK & (i >= 0) & (i < h) & (j >= 0) & (j < w)
    idx = (i * w + j).clamp(0, h * w - 1)
    ref.scatter_reduce_(1, idx, ok.float(), reduce="amax")  # amax: a masked keypoint never clears a cell
    return ref.view(B, 1, h, w)
