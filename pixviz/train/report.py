"""What ``pixviz train`` prints at the end: the loss curve per stage, the speed, the scene-coordinate error."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pixviz.core.checkpoint import load_checkpoint
from pixviz.core.inference import resolve_device
from pixviz.data.scene import load_scene
from pixviz.train.coord_eval import coord_errors, default_eval_names
from pixviz.util.errors import PixvizError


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
