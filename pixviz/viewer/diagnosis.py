"""Failure diagnosis of one query: why it went as it did, from the result and its diagnostics."""

from __future__ import annotations

import numpy as np

from pixviz.core.pnp import MIN_POINTS
from pixviz.core.result import CELL_ALIGN, GUIDED_COUNTS, UNRELIABLE_CLASSES, QueryResult

GOOD_T_REL = 0.01   # a query counts as localized within 1 % of the scene extent
GOOD_R_DEG = 5.0
FEW_INLIERS = 15
BAD_3D_REL = 0.02   # median keypoint 3D error above 2 % of the extent
MANY_UNRELIABLE = 0.3

_HINTS = {
    "too few keypoints": "selection kept almost nothing: lower the threshold or the NMS radius, raise max keypoints",
    "too few inliers": f"RANSAC's best pose kept fewer than {MIN_POINTS} inliers: the correspondences are mostly wrong",
    "too few matches": "SIFT found too few 2D-3D matches (texture-less image, or the map does not see this view)",
    "non-finite output": "the network produced NaN/inf coordinates",
}


def guided_stage(r: QueryResult) -> str | None:
    """For a ``guided`` result, which half lost the correspondences: the heatmap filter, the coordinate prior or
    the ratio test (None when the counts do not point at one, or for other strategies)."""
    g = r.diagnostics.get(GUIDED_COUNTS)
    if not g:
        return None
    s = r.select
    if g["kept"] < MIN_POINTS:
        where = (f"SIFT ran only where it scores >= {s.guided_threshold}" if s.extracts_kept_only
                 else f"of {g.get('keypoints', g.get('sift_keypoints'))}, threshold {s.guided_threshold}")
        return (f"the heatmap kept {g['kept']} {g.get('features', 'sift')} keypoints ({where}): lower the threshold, or the network "
                "finds this view unreliable")
    if g["with_candidates"] < MIN_POINTS:
        return (f"the coordinate prior: {g['with_candidates']} of {g['kept']} kept keypoints have a map point within "
                f"{g.get('radius') or s.guided_radius:.3g} of their predicted coordinate (coordinates off by more than the radius)")
    if g["matches"] < MIN_POINTS:
        return (f"the ratio test ({s.guided_ratio}) among the candidates kept {g['matches']} of "
                f"{g['with_candidates']} keypoints (descriptors do not tell the nearby points apart)")
    return None


def failure_reason(r: QueryResult, extent: float) -> str:
    """One line: the most likely reason the query failed or is inaccurate (or that it is fine)."""
    stage = guided_stage(r)
    if not r.ok and stage is not None:
        return f"{r.status.removeprefix('failed: ')}: {stage}"
    if not r.ok:
        reason = r.status.removeprefix("failed: ")
        for key, hint in _HINTS.items():
            if reason.startswith(key):
                return f"{reason}: {hint}"
        return reason
    d = r.diagnostics
    good = np.isfinite(r.t_err) and r.t_err <= GOOD_T_REL * extent and r.r_err_deg <= GOOD_R_DEG
    if not np.isfinite(r.t_err):
        return "no ground truth to compare with" if r.gt_pose is None else "no estimate"
    if good:
        return f"localized (within {100 * GOOD_T_REL:g}% of the extent and {GOOD_R_DEG:g} deg)"
    reasons = []
    if r.n_inliers < FEW_INLIERS:
        reasons.append(f"only {r.n_inliers} inliers: RANSAC's consensus is weak")
    e3d = d.get("median_3d_err")
    if e3d is not None and e3d > BAD_3D_REL * extent:
        reasons.append(f"predicted 3D coordinates are off (median {e3d:.3g} = {100 * e3d / extent:.1f}% of the extent)")
    share = d.get("share_unreliable")
    if share is not None and share > MANY_UNRELIABLE:
        reasons.append(f"{100 * share:.0f}% of keypoints on sky/trees/people/cars")
    if r.inlier_ratio < 0.2:
        reasons.append(f"inlier ratio {r.inlier_ratio:.2f}: most correspondences are wrong")
    if not reasons:
        reasons.append("consistent inliers but a wrong pose: ambiguous or repetitive structure, or a degenerate "
                       "point layout")
    return "inaccurate: " + "; ".join(reasons)


def _fmt(x, spec: str = ".3g", pct: bool = False) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    return f"{100 * x:.1f}%" if pct else format(x, spec)


def diagnosis_markdown(results: dict[str, QueryResult | None], extent: float) -> str:
    """A markdown table of the query under each set of settings, with the failure reason."""
    labels = [k for k in ("A", "B") if results.get(k) is not None]
    if not labels:
        return "no result"
    rs = [results[k] for k in labels]
    rows: list[tuple[str, list[str]]] = [
        ("status", [("**ok**" if r.ok else f"**{r.status}**") for r in rs]),
        ("t error", [f"{_fmt(r.t_err)} ({_fmt(r.t_err / extent if extent else None, pct=True)} of extent)"
                     if np.isfinite(r.t_err) else "-" for r in rs]),
        ("R error (deg)", [_fmt(r.r_err_deg) for r in rs]),
        ("keypoints / inliers", [f"{r.n_keypoints} / {r.n_inliers} ({r.inlier_ratio:.2f})" for r in rs]),
        ("median 3D err vs GT", [_fmt(r.diagnostics.get("median_3d_err")) for r in rs]),
        ("... of inliers", [_fmt(r.diagnostics.get("median_3d_err_inliers")) for r in rs]),
    ]
    for cls in UNRELIABLE_CLASSES:
        if any(cls in r.diagnostics.get("class_share", {}) for r in rs):
            rows.append((f"on {cls}", [_fmt(r.diagnostics.get("class_share", {}).get(cls), pct=True) for r in rs]))
    if any("share_unreliable" in r.diagnostics for r in rs):
        rows.append(("on sky/tree/person/car", [
            f"{_fmt(r.diagnostics.get('share_unreliable'), pct=True)} (image "
            f"{_fmt(r.diagnostics.get('share_unreliable_image'), pct=True)})" for r in rs]))
    if any("share_dark" in r.diagnostics for r in rs):
        rows.append(("on near-black", [f"{_fmt(r.diagnostics.get('share_dark'), pct=True)} (image "
                                       f"{_fmt(r.diagnostics.get('share_dark_image'), pct=True)})" for r in rs]))
    if any(GUIDED_COUNTS in r.diagnostics for r in rs):
        rows.append(("keypoints / kept / with candidates / matched", [
            " / ".join(str(r.diagnostics[GUIDED_COUNTS][k]) for k in ("keypoints", "kept", "with_candidates", "matches")
                       if k in r.diagnostics[GUIDED_COUNTS])
            if GUIDED_COUNTS in r.diagnostics else "-" for r in rs]))
    if any(CELL_ALIGN in r.diagnostics for r in rs):
        rows.append(("cells aligned / first inliers", [
            f"{r.diagnostics[CELL_ALIGN]['aligned']} / {r.diagnostics[CELL_ALIGN]['first_inliers']}"
            + ("" if r.diagnostics[CELL_ALIGN]["used"] else " (first pose kept)")
            if CELL_ALIGN in r.diagnostics else "-" for r in rs]))
    rows.append(("ms select / PnP", [f"{r.timings.get('select', 0):.1f} / {r.timings.get('pnp', 0):.1f}" for r in rs]))
    head = "| | " + " | ".join(labels) + " |\n|---|" + "---|" * len(labels) + "\n"
    body = "".join(f"| {k} | " + " | ".join(v) + " |\n" for k, v in rows)
    reasons = "".join(f"\n**{lab}**: {failure_reason(r, extent)}  " for lab, r in zip(labels, rs))
    return head + body + reasons
