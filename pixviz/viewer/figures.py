"""Plotly figures of the viewer: the selected query (errors, keypoints, inliers, inlier ratio), its stage timings,
and the split-wide error CDF, each for settings A and (in compare mode) B.

Each figure is built once; an update replaces the data of its traces (cheaper than building a new figure).
"""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from pixviz.core.result import MATCHING_STAGES, QueryResult

SET_COLORS = {"A": "rgb(230,40,40)", "B": "rgb(30,110,255)"}
# The network, the matching strategies' own stages, then the rest of the selection, and PnP.
STAGES = ("network", *MATCHING_STAGES, "select", "pnp")
STAGE_COLORS = {"network": "#6c8ebf", "extract": "#97c98a", "xfeat": "#5b8c7a", "keypoints": "#a3d9c9",
                "filter": "#c9e4a6", "candidates": "#e3c9a6", "match": "#82b366", "align": "#b5a6e3",
                "select": "#b3b3b3", "pnp": "#d6b656"}
# Heights are Viser's (width * aspect of the GUI handle), not the layout's.
_LAYOUT = dict(margin=dict(l=36, r=8, t=28, b=28), showlegend=False, font=dict(size=10),
               paper_bgcolor="white", plot_bgcolor="#f6f6f6", template="none")
_GRID = dict(showgrid=True, gridcolor="#dddddd", zeroline=False)


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def query_figure() -> go.Figure:
    fig = make_subplots(rows=1, cols=4, subplot_titles=("t error", "R error (deg)", "keypoints | inliers",
                                                         "inlier ratio"), horizontal_spacing=0.09)
    for label in ("A", "B"):
        c = SET_COLORS[label]
        fig.add_trace(go.Bar(name=f"{label} t", x=[label], y=[0], marker_color=c, textposition="auto"), 1, 1)
        fig.add_trace(go.Bar(name=f"{label} R", x=[label], y=[0], marker_color=c, textposition="auto"), 1, 2)
        fig.add_trace(go.Bar(name=f"{label} kps", x=[label], y=[0], marker_color=c, textposition="auto"), 1, 3)
        fig.add_trace(go.Bar(name=f"{label} inl", x=[label], y=[0], marker_color=c, opacity=0.5,
                             marker_pattern_shape="/", textposition="auto"), 1, 3)
        fig.add_trace(go.Bar(name=f"{label} ratio", x=[label], y=[0], marker_color=c, textposition="auto"), 1, 4)
    fig.update_layout(**_LAYOUT, barmode="group", title=dict(text="", font=dict(size=11), x=0.01, y=0.99))
    fig.update_yaxes(rangemode="tozero", **_GRID)
    fig.update_yaxes(range=[0, 1], row=1, col=4)
    fig.update_annotations(font_size=10)
    return fig


def update_query_figure(fig: go.Figure, results: dict[str, QueryResult | None], title: str = "") -> None:
    """Fill the query figure; a set that is absent gets empty bars, a failed estimate the text 'failed'."""
    with fig.batch_update():
        for k, label in enumerate(("A", "B")):
            r = results.get(label)
            t, rr, kps, inl, ratio = fig.data[5 * k: 5 * k + 5]
            if r is None:
                for tr in (t, rr, kps, inl, ratio):
                    tr.y, tr.text, tr.visible = [None], None, False
                continue
            for tr in (t, rr, kps, inl, ratio):
                tr.visible = True
            te, re = _finite(r.t_err), _finite(r.r_err_deg)
            t.y, t.text = [te], ["failed" if te is None else f"{te:.3g}"]
            rr.y, rr.text = [re], ["failed" if re is None else f"{re:.3g}"]
            kps.y, kps.text = [r.n_keypoints], [str(r.n_keypoints)]
            inl.y, inl.text = [r.n_inliers], [str(r.n_inliers)]
            ratio.y, ratio.text = [r.inlier_ratio], [f"{r.inlier_ratio:.2f}"]
        fig.layout.title.text = title


def timings_figure() -> go.Figure:
    fig = go.Figure()
    for stage in STAGES:
        fig.add_trace(go.Bar(name=stage, y=["A", "B"], x=[0, 0], orientation="h", marker_color=STAGE_COLORS[stage],
                             text=None, textposition="inside"))
    fig.update_layout(**{**_LAYOUT, "showlegend": True}, barmode="stack",
                      title=dict(text="stage timings (ms)", font=dict(size=11), x=0.01, y=0.97),
                      legend=dict(orientation="h", y=-0.25, x=0))
    fig.update_xaxes(**_GRID)
    return fig


def stage_times(r: QueryResult) -> dict[str, float]:
    """Each of :data:`STAGES` in ms: the network, the matching strategies' own stages, the rest of the selection
    (all of it for the heatmap strategies), PnP."""
    t = r.timings
    own = {k: float(t.get(k, 0.0)) for k in MATCHING_STAGES}
    return {"network": float(t.get("network", 0.0)), **own,
            "select": max(float(t.get("select", 0.0)) - sum(own.values()), 0.0), "pnp": float(t.get("pnp", 0.0))}


def update_timings_figure(fig: go.Figure, results: dict[str, QueryResult | None]) -> None:
    labels = [label for label in ("A", "B") if results.get(label) is not None]
    with fig.batch_update():
        for k, stage in enumerate(STAGES):
            vals = [stage_times(results[label])[stage] for label in labels]
            fig.data[k].y = labels
            fig.data[k].x = vals
            fig.data[k].text = [f"{v:.1f}" for v in vals]


def cdf_figure() -> go.Figure:
    fig = make_subplots(rows=1, cols=2, subplot_titles=("t error (log)", "R error deg (log)"), horizontal_spacing=0.12)
    for label in ("A", "B"):
        for col in (1, 2):
            fig.add_trace(go.Scatter(name=label, x=[], y=[], mode="lines", line=dict(color=SET_COLORS[label],
                                                                                        width=2, shape="hv")), 1, col)
    fig.update_layout(**{**_LAYOUT, "showlegend": True, "margin": dict(l=36, r=8, t=56, b=28)},
                      title=dict(text="test split: error CDF", font=dict(size=11), x=0.01, y=0.98, yanchor="top"),
                      legend=dict(orientation="h", y=-0.2, x=0))
    fig.update_xaxes(type="log", **_GRID)
    fig.update_yaxes(range=[0, 1.02], **_GRID)
    fig.update_annotations(font_size=10)
    return fig


def cdf_points(errors: np.ndarray) -> tuple[list[float], list[float]]:
    """Step-CDF points of errors; failures (inf) count in the denominator only, so the curve stays below 1."""
    e = np.asarray(errors, dtype=np.float64)
    n = len(e)
    fin = np.sort(e[np.isfinite(e)])
    if not n or not len(fin):
        return [], []
    fin = np.maximum(fin, 1e-9)
    y = np.arange(1, len(fin) + 1) / n
    return [float(fin[0])] + fin.tolist(), [0.0] + y.tolist()


def update_cdf_figure(fig: go.Figure, split: dict[str, dict[str, QueryResult]], *, extent: float,
                      labels: dict[str, str] | None = None) -> dict[str, dict[str, float]]:
    """Fill the CDF; returns a per-set summary (median errors, failures, recall at 1 % of the extent / 5 deg)."""
    summary: dict[str, dict[str, float]] = {}
    with fig.batch_update():
        for k, label in enumerate(("A", "B")):
            res = split.get(label)
            tr_t, tr_r = fig.data[2 * k], fig.data[2 * k + 1]
            if not res:
                tr_t.x, tr_t.y, tr_r.x, tr_r.y = [], [], [], []
                tr_t.visible = tr_r.visible = False
                continue
            te = np.array([r.t_err for r in res.values()], dtype=np.float64)
            re = np.array([r.r_err_deg for r in res.values()], dtype=np.float64)
            tr_t.x, tr_t.y = cdf_points(te)
            tr_r.x, tr_r.y = cdf_points(re)
            tr_t.visible = tr_r.visible = True
            name = (labels or {}).get(label, label)
            tr_t.name = tr_r.name = name[:48]
            tr_r.showlegend = False
            with np.errstate(invalid="ignore"):
                summary[label] = {
                    "n": len(te), "n_failed": int((~np.isfinite(te)).sum()),
                    "median_t_err": float(np.median(te)), "median_r_err_deg": float(np.median(re)),
                    "recall_1pct_5deg": float(np.mean((te <= 0.01 * extent) & (re <= 5.0))),
                }
        parts = [f"{lab}: median t {s['median_t_err']:.3g}, R {s['median_r_err_deg']:.3g} deg, "
                 f"{s['n_failed']} failed" for lab, s in summary.items()]
        fig.layout.title.text = "test split: error CDF" + ("<br><sup>" + " | ".join(parts) + "</sup>" if parts else "")
    return summary
