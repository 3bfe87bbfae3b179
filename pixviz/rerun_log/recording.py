"""A whole localization run as one ``.rrd`` file, with its default blueprint (what ``pixviz record`` writes).

:func:`record_run` streams: each query is localized and logged before the next, so memory stays flat however
long the split is. :class:`RunRecorder` is the same thing for callers that already have results.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pixviz.rerun_log.blueprints import layout as make_layout
from pixviz.rerun_log.common import APP_ID
from pixviz.rerun_log.query import QueryLogger
from pixviz.rerun_log.side_by_side import compare_summary, log_compare_query
from pixviz.rerun_log.static_scene import DEFAULT_MAX_POINTS, log_scene
from pixviz.rerun_log.training import log_history
from pixviz.util import progress

_logger = logging.getLogger(__name__)

FILE_FLUSH_SECONDS = 10.0
FILE_FLUSH_BYTES = 4 * 1024 * 1024


@dataclass
class RecordStats:
    path: Path
    layout: str
    n_queries: int = 0
    n_ok: dict[str, int] = field(default_factory=dict)
    n_points: int = 0
    n_train_cameras: int = 0
    n_history: int = 0
    bytes: int = 0


class RunRecorder:
    """Write a recording: the static scene first, then one :meth:`add` per query, then :meth:`close`.

    Args:
        path: The ``.rrd`` file to write.
        scene: The scene.
        layout: Default blueprint: ``inspect``, ``compare``, ``training`` or ``overview``.
        labels: Slot -> strategy label (``{"A": "pixselect", "B": "dense"}``).
        max_points: Cap on the SfM points logged.
        jpeg_quality: Quality of the logged images.
        recording_name: Shown in the viewer's recording list.
    """

    def __init__(self, path: str | Path, scene, *, layout: str = "inspect", labels: dict[str, str] | None = None,
                 max_points: int = DEFAULT_MAX_POINTS, jpeg_quality: int = 85, recording_name: str | None = None
                 ) -> None:
        import rerun as rr  # lazy: rerun costs 711 ms at import (measured)

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.labels = dict(labels or {})
        bp = make_layout(layout, label_a=self.labels.get("A", "run"), label_b=self.labels.get("B", "strategy B"))
        # Batch rows into larger chunks than the streaming default (200 ms): one chunk per entity and query
        # costs ~1 KB of metadata each, a third of the file for a long run.
        self.rec = rr.RecordingStream(APP_ID, batcher_config=rr.ChunkBatcherConfig(
            flush_tick=FILE_FLUSH_SECONDS, flush_num_bytes=FILE_FLUSH_BYTES))
        self.rec.save(str(self.path), default_blueprint=bp)
        self.rec.send_recording_name(recording_name or f"{Path(scene.root).name} {' vs '.join(self.labels.values())}")
        self.scene = scene
        info = log_scene(self.rec, scene, max_points=max_points)
        self.ql = QueryLogger(self.rec, scene, frustum=info.frustum, extent=info.extent, labels=self.labels,
                              jpeg_quality=jpeg_quality)
        self.stats = RecordStats(self.path, layout, n_points=info.n_points, n_train_cameras=info.n_train_cameras)
        self._index = 0

    def add(self, results: dict, pred=None) -> None:
        """One query: slot -> :class:`QueryResult` (all of the same image), and its prediction."""
        if set(results) == {"A", "B"}:
            log_compare_query(self.ql, self._index, results["A"], results["B"], pred)
        else:
            self.ql.log(self._index, results, pred)
        self._index += 1
        self.stats.n_queries += 1
        for slot, r in results.items():
            self.stats.n_ok[slot] = self.stats.n_ok.get(slot, 0) + int(r.ok)

    def add_history(self, history: list[dict]) -> None:
        """A checkpoint's training curve, on the ``iteration`` timeline."""
        self.stats.n_history = log_history(self.rec, history)

    def log_run_info(self, text: str) -> None:
        import rerun as rr  # lazy: rerun costs 690 ms at import (measured)

        self.rec.log("run", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    def close(self) -> RecordStats:
        """Log the summary (all queries at once), flush and close the file."""
        import rerun as rr  # lazy: rerun costs 493 ms at import (measured)

        self.ql.log_summary()
        res = self.ql.summary
        if res:
            lines = [f"### {Path(self.scene.root).name}: {self.stats.n_queries} queries", ""]
            if set(res) == {"A", "B"}:
                labels = (self.labels.get("A", "A"), self.labels.get("B", "B"))
                lines.append(compare_summary(res["A"], res["B"], labels))
            else:
                for slot, rs in res.items():
                    t = [r.t_err if r.ok else np.inf for r in rs]
                    lines.append(f"**{self.labels.get(slot, slot)}**: {sum(r.ok for r in rs)}/{len(rs)} localized, "
                                 f"median t error {np.median(t):.4g}, median R error "
                                 f"{np.median([r.r_err_deg if r.ok else np.inf for r in rs]):.3g} deg  ")
            self.rec.log("run/summary", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
                         static=True)
        self.rec.flush()
        self.rec.disconnect()
        self.stats.bytes = self.path.stat().st_size if self.path.exists() else 0
        return self.stats

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc) -> None:
        if self.rec is not None:
            self.close()
            self.rec = None


def record_run(out: str | Path, scene, localizer, names: list[str], sel, pnp, *, compare_with: str | None = None,
               layout: str = "inspect", max_points: int = DEFAULT_MAX_POINTS, history: list[dict] | None = None,
               run_info: str = "", progress_desc: str = "record") -> RecordStats:
    """Localize ``names`` with ``localizer`` and record each query as it is done.

    Args:
        out: The ``.rrd`` file.
        scene: The scene.
        localizer: A :class:`pixviz.core.localizer.Localizer` (anything with ``prediction(name)`` and
            ``localize(name, sel, pnp)``).
        names: The queries, in timeline order.
        sel, pnp: Selection and PnP settings (slot A).
        compare_with: A second strategy (slot B), with the same settings otherwise.
        layout: The default blueprint.
        history: A training curve to add (from the checkpoint).
        run_info: Markdown shown in the run panel.
    """
    labels = {"A": sel.strategy}
    sel_b = None
    if compare_with:
        sel_b = dataclasses.replace(sel, strategy=compare_with)
        labels["B"] = compare_with if compare_with != sel.strategy else f"{compare_with} (B)"
    rr_out = RunRecorder(out, scene, layout=layout, labels=labels, max_points=max_points)
    try:
        if run_info:
            rr_out.log_run_info(run_info)
        if history:
            rr_out.add_history(history)
        with progress.bar(names, desc=progress_desc, unit="img") as bar:
            for name in bar:
                pred = localizer.prediction(name)
                results = {"A": localizer.localize(name, sel, pnp)}
                if sel_b is not None:
                    results["B"] = localizer.localize(name, sel_b, pnp)
                rr_out.add(results, pred)
                bar.set_postfix_str(f"{results['A'].status[:20]} t={results['A'].t_err:.3g}")
    finally:
        stats = rr_out.close()
        rr_out.rec = None
    return stats
