"""The viewer's link to Rerun: "Send to Rerun" and ``--rerun`` (a Rerun web viewer beside the Viser one).

Both are thin calls into :mod:`pixviz.rerun_log` (its per-query :class:`~pixviz.rerun_log.QueryLogger` and its
:class:`~pixviz.rerun_log.WebViewer`, bound to 127.0.0.1). Without a web viewer, sent queries go to a recording
file under the export folder, which ``rerun FILE.rrd`` opens.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

from pixviz.rerun_log import APP_ID, QueryLogger, WebViewer, layout, log_compare_query, log_scene

_logger = logging.getLogger(__name__)


class RerunLink:
    """A recording stream that the viewer sends queries to (created on first use).

    Args:
        scene: The scene (logged once, before the first query).
        serve: Start a Rerun web viewer on 127.0.0.1 and stream into it; else write ``rrd_path``.
        rrd_path: The recording file used without a web viewer.
    """

    def __init__(self, scene, *, serve: bool = False, rrd_path: Path | None = None) -> None:
        self.scene = scene
        self.serve = serve
        self.rrd_path = Path(rrd_path) if rrd_path is not None else None
        self.web = None
        self.rec = None
        self.ql = None
        self.index = 0
        self._lock = threading.Lock()

    @property
    def url(self) -> str | None:
        return self.web.url if self.web is not None else None

    def start(self) -> RerunLink:
        """Start the web viewer (``serve``) and open the stream with the scene logged."""
        with self._lock:
            if self.rec is not None:
                return self
            import rerun as rr  # lazy: rerun costs 648 ms at import (measured)

            bp = layout("compare", label_a="A", label_b="B")
            rec = rr.RecordingStream(APP_ID, recording_id=f"pixviz-view-{int(time.time())}")
            if self.serve:
                self.web = WebViewer().start()
                rec.connect_grpc(self.web.grpc_url, default_blueprint=bp)
            else:
                if self.rrd_path is None:
                    raise ValueError("RerunLink needs rrd_path without a web viewer")
                self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
                rec.save(str(self.rrd_path), default_blueprint=bp)
            rec.send_recording_name(f"pixviz view: {Path(self.scene.root).name}")
            info = log_scene(rec, self.scene)
            self.rec = rec
            self.ql = QueryLogger(rec, self.scene, frustum=info.frustum, extent=info.extent)
            return self

    def send(self, results: dict, pred=None, *, rgb=None, labels: dict[str, str] | None = None) -> str:
        """Log one query (slot -> QueryResult) at the next step of the ``query`` timeline; returns where it went."""
        self.start()
        with self._lock:
            results = {k: v for k, v in results.items() if v is not None}
            if labels:
                self.ql.labels.update(labels)
            if set(results) == {"A", "B"}:
                log_compare_query(self.ql, self.index, results["A"], results["B"], pred, rgb=rgb)
            else:
                self.ql.log(self.index, results, pred, rgb=rgb)
            self.index += 1
            self.rec.flush()
            return self.url if self.web is not None else str(self.rrd_path)

    def stop(self) -> None:
        with self._lock:
            if self.rec is not None:
                try:
                    self.rec.flush()
                    self.rec.disconnect()
                except Exception:  # noqa: BLE001 - shutting down
                    _logger.debug("rerun disconnect", exc_info=True)
                self.rec = None
            if self.web is not None:
                self.web.stop()
                self.web = None
