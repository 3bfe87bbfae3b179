"""The Rerun layouts (blueprints): ``inspect``, ``compare``, ``training``, ``overview``.

They are defined here, in the package, so that ``pixviz record`` can embed them in a recording as its default
blueprint; ``python layouts/build.py`` writes each one as ``layouts/<name>.rbl`` (open one beside a recording
with ``rerun RUN.rrd layouts/compare.rbl``). The entity paths they show are listed in
:mod:`pixviz.rerun_log.common`.
"""

from __future__ import annotations

from pathlib import Path

from pixviz.rerun_log.common import APP_ID, QUERY_TIMELINE, TRAIN_TIMELINE

LAYOUTS = ("inspect", "compare", "training", "overview")
LOSS_TERMS = ("total", "l_3d", "l_sim", "l_rep")

_NOT_IN_3D = ["- /world/query/gt/heatmap", "- /world/query/gt/overlay"]


def _view3d(rrb, *, name: str, slots=("A",), summary: bool = False):
    contents = ["+ /world/**", *_NOT_IN_3D]
    if not summary:
        contents.append("- /world/summary/**")
    for other in {"A", "B"} - set(slots):
        contents += [f"- /world/query/{other}/**", f"- /world/query/gt/{other}/**"]
    return rrb.Spatial3DView(origin="/", contents=contents, name=name)


def _image_view(rrb, *, slot: str, name: str, heatmap: bool = False):
    other = "B" if slot == "A" else "A"
    if heatmap:
        contents = ["+ $origin/overlay", f"+ $origin/{slot}/**"]
    else:
        contents = ["+ $origin/**", "- $origin/heatmap", "- $origin/overlay", f"- $origin/{other}/**"]
    return rrb.Spatial2DView(origin="/world/query/gt", contents=contents, name=name)


def _metric_views(rrb, *, compare: bool = False):
    return [
        rrb.TimeSeriesView(origin="/metrics/t_err", name="translation error"),
        rrb.TimeSeriesView(origin="/metrics/r_err_deg", name="rotation error (deg)"),
        rrb.TimeSeriesView(origin="/metrics/count", name="keypoints / inliers"),
        rrb.TimeSeriesView(origin="/metrics/ms", name="timings (ms)"),
    ]


def _panels(rrb, timeline: str):
    """Side panels collapsed; the time panel expanded on the layout's timeline: its scrubber, time field and
    streams in view. A served recording is followed to its end (the last query); this is how a user goes back.
    Collapsed, the panel was a thin bar that users of the demo took for no time control at all."""
    return [rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
            rrb.TimePanel(timeline=timeline, state="expanded")]


def inspect_layout(label: str = "run"):
    """One strategy, query by query: 3D scene, image with keypoints, heatmap overlay, curves, details."""
    import rerun.blueprint as rrb  # lazy: rerun.blueprint costs 1.1 s at import (measured)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                _view3d(rrb, name="scene: GT (green) and estimated (red) cameras"),
                rrb.Horizontal(*_metric_views(rrb)),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                _image_view(rrb, slot="A", name=f"image + keypoints [{label}]"),
                _image_view(rrb, slot="A", name="heatmap overlay", heatmap=True),
                rrb.Tabs(rrb.TextDocumentView(origin="/query/info", name="query"),
                         rrb.TextLogView(origin="/log", name="log")),
                row_shares=[2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        *_panels(rrb, QUERY_TIMELINE),
    )


def compare_layout(label_a: str = "strategy A", label_b: str = "strategy B"):
    """Two strategies side by side: both estimated cameras, two image panels, both error curves."""
    import rerun.blueprint as rrb  # lazy: rerun.blueprint costs 682 ms at import (measured)

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                _view3d(rrb, name=f"scene: GT (green), {label_a} (red), {label_b} (orange)", slots=("A", "B")),
                rrb.Vertical(
                    _image_view(rrb, slot="A", name=f"A: {label_a}"),
                    _image_view(rrb, slot="B", name=f"B: {label_b}"),
                ),
                rrb.TextDocumentView(origin="/query/info", name="query"),
                column_shares=[3, 2, 1],
            ),
            rrb.Horizontal(*_metric_views(rrb, compare=True)),
            row_shares=[3, 1],
        ),
        *_panels(rrb, QUERY_TIMELINE),
    )


def training_layout():
    """Loss curves per term (one line per stage) and the probe image's heatmap and scene-coordinate error."""
    import rerun.blueprint as rrb  # lazy: rerun.blueprint costs 676 ms at import (measured)

    losses = [rrb.TimeSeriesView(origin=f"/train/loss/{t}", name=f"loss {t}") for t in LOSS_TERMS]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Grid(*losses, grid_columns=2),
                rrb.Horizontal(rrb.TimeSeriesView(origin="/train/probe/metrics", name="probe: scene-coordinate error"),
                               rrb.TimeSeriesView(origin="/train/other", name="lr, speed")),
                row_shares=[2, 1],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="/train/probe/image", name="probe image"),
                rrb.Spatial2DView(origin="/train/probe/heatmap", name="probe heatmap"),
                rrb.Spatial2DView(origin="/train/probe/coord_err", name="probe scene-coordinate error"),
                rrb.TextDocumentView(origin="/train/info", name="training"),
                row_shares=[2, 2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        *_panels(rrb, TRAIN_TIMELINE),
    )


def overview_layout(label: str = "run"):
    """The whole run at once: every query's GT and estimated centre, the error curves, the log."""
    import rerun.blueprint as rrb  # lazy: rerun.blueprint costs 683 ms at import (measured)

    return rrb.Blueprint(
        rrb.Horizontal(
            _view3d(rrb, name="scene: all queries (GT green, estimate red, failures labelled)", summary=True),
            rrb.Vertical(
                _image_view(rrb, slot="A", name=f"current query [{label}]"),
                rrb.TimeSeriesView(origin="/metrics/t_err", name="translation error"),
                rrb.TimeSeriesView(origin="/metrics/r_err_deg", name="rotation error (deg)"),
                rrb.TextLogView(origin="/log", name="log"),
            ),
            column_shares=[3, 2],
        ),
        *_panels(rrb, QUERY_TIMELINE),
    )


def layout(name: str, **labels):
    """The blueprint called ``name`` (one of :data:`LAYOUTS`); ``labels`` name the strategies in view titles."""
    if name == "inspect":
        return inspect_layout(labels.get("label_a", "run"))
    if name == "compare":
        return compare_layout(labels.get("label_a", "strategy A"), labels.get("label_b", "strategy B"))
    if name == "training":
        return training_layout()
    if name == "overview":
        return overview_layout(labels.get("label_a", "run"))
    raise ValueError(f"unknown layout {name!r} (known: {', '.join(LAYOUTS)})")


def write_layouts(out_dir: str | Path, *, application_id: str = APP_ID) -> list[Path]:
    """Write every layout as ``OUT_DIR/<name>.rbl``; returns the paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in LAYOUTS:
        path = out_dir / f"{name}.rbl"
        layout(name).save(application_id, str(path))
        paths.append(path)
    return paths
