"""``pixviz eval``: median errors, recalls, keypoints, inlier ratio and timings of a results file.

Failed queries count as failures (infinite error); they are never dropped.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from pixviz.runs.results import read_results

# name -> (metres, degrees): the field's usual thresholds.
RECALLS = {"5cm_5deg": (0.05, 5.0), "10cm_5deg": (0.10, 5.0), "25cm_2deg": (0.25, 2.0), "50cm_5deg": (0.50, 5.0)}
# For scenes of other scale: thresholds as a share of the scene extent.
RELATIVE_RECALLS = {"0.5pct_2deg": (0.005, 2.0), "1pct_5deg": (0.01, 5.0), "2pct_5deg": (0.02, 5.0),
                    "5pct_10deg": (0.05, 10.0)}


def _err(row: dict, key: str) -> float:
    v = row.get(key)
    return float("inf") if row["status"] != "ok" or v is None else float(v)


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The metrics of SPEC.md's ``eval --json`` (and a few more)."""
    t = np.array([_err(r, "t_err") for r in rows])
    rdeg = np.array([_err(r, "r_err_deg") for r in rows])
    ok = np.array([r["status"] == "ok" for r in rows])
    extent = next((r["scene_extent"] for r in rows if r.get("scene_extent")), None)
    stages = sorted({k for r in rows for k in r.get("timings", {})})
    reasons: dict[str, int] = {}
    for r in rows:
        if r["status"] != "ok":
            reasons[r["status"]] = reasons.get(r["status"], 0) + 1
    out: dict[str, Any] = {
        "n_queries": len(rows),
        "n_ok": int(ok.sum()),
        "n_failed": int((~ok).sum()),
        "failures": reasons,
        "median_t_err": float(np.median(t)),
        "median_r_err_deg": float(np.median(rdeg)),
        "recall": {k: float(np.mean((t <= m) & (rdeg <= d))) for k, (m, d) in RECALLS.items()},
        "median_n_keypoints": float(np.median([r.get("n_keypoints", 0) for r in rows])),
        "median_n_inliers": float(np.median([r.get("n_inliers", 0) for r in rows])),
        "median_inlier_ratio": float(np.median([r.get("inlier_ratio", 0.0) for r in rows])),
        "median_ms": {s: float(np.median([r["timings"].get(s, 0.0) for r in rows if "timings" in r])) for s in stages},
    }
    if extent:
        out["scene_extent"] = float(extent)
        out["median_t_err_pct_extent"] = float(100 * np.median(t) / extent)
        out["recall_relative"] = {k: float(np.mean((t <= f * extent) & (rdeg <= d)))
                                  for k, (f, d) in RELATIVE_RECALLS.items()}
    for key in ("median_3d_err", "share_unreliable", "share_unreliable_image", "share_dark", "share_dark_image"):
        vals = [r[key] for r in rows if r.get(key) is not None]
        if vals:
            out[f"median_{key}" if not key.startswith("median") else key] = float(np.median(vals))
    return out


def main(results: Path) -> dict[str, Any]:
    return summarize(read_results(results))


def _fmt_err(v: float, unit: str) -> str:
    return "inf" if not np.isfinite(v) else f"{v:.4g}{unit}"


def format_summary(s: dict[str, Any]) -> str:
    rows = [
        ("queries", f"{s['n_queries']} ({s['n_failed']} failed)" + (f" {s['failures']}" if s["failures"] else "")),
        ("median error", f"{_fmt_err(s['median_t_err'], '')} / {_fmt_err(s['median_r_err_deg'], ' deg')}"),
    ]
    if "median_t_err_pct_extent" in s:
        rows.append(("median t / extent", f"{s['median_t_err_pct_extent']:.3f}% of {s['scene_extent']:.3g}"))
    rows.append(("recall", "  ".join(f"{k} {100 * v:.1f}%" for k, v in s["recall"].items())))
    if "recall_relative" in s:
        rows.append(("recall (extent)", "  ".join(f"{k} {100 * v:.1f}%" for k, v in s["recall_relative"].items())))
    rows += [
        ("keypoints", f"median {s['median_n_keypoints']:.0f}, inliers {s['median_n_inliers']:.0f}, "
                      f"inlier ratio {s['median_inlier_ratio']:.2f}"),
        ("median ms", "  ".join(f"{k} {v:.2f}" for k, v in s["median_ms"].items())),
    ]
    if "median_share_unreliable" in s:
        rows.append(("on sky/tree/person/car", f"{100 * s['median_share_unreliable']:.1f}% of keypoints vs "
                                               f"{100 * s['median_share_unreliable_image']:.1f}% of pixels"))
    if "median_share_dark" in s:
        rows.append(("on near-black pixels", f"{100 * s['median_share_dark']:.1f}% of keypoints vs "
                                             f"{100 * s['median_share_dark_image']:.1f}% of pixels"))
    if "median_3d_err" in s:
        rows.append(("keypoint 3D error", f"median {s['median_3d_err']:.4g} (vs GT depth)"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
