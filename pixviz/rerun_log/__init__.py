"""Rerun recordings and live streams of localization and training (entity tree: :mod:`.common`).

- :func:`log_scene`: the static scene (SfM cloud, train cameras, upright view).
- :class:`QueryLogger` / :func:`log_query`: one query on the ``query`` timeline (the viewer's "send to Rerun").
- :func:`log_compare_query`: two strategies on one image.
- :func:`training_logger` / :func:`training_hook`: the trainer's ``on_step`` callback (``pixviz train --rerun``).
- :class:`RunRecorder` / :func:`record_run`: a whole run as one ``.rrd`` (``pixviz record``).
- :mod:`.blueprints`: the layouts; :class:`WebViewer`: the web viewer on 127.0.0.1.

``rerun`` is imported lazily, inside the functions, so that importing this package stays cheap.
"""

from pixviz.rerun_log.blueprints import LAYOUTS, layout, write_layouts
from pixviz.rerun_log.common import APP_ID, QUERY_TIMELINE, TRAIN_TIMELINE
from pixviz.rerun_log.query import QueryLogger, log_query
from pixviz.rerun_log.recording import RecordStats, RunRecorder, record_run
from pixviz.rerun_log.serve import WebViewer
from pixviz.rerun_log.side_by_side import log_compare_query
from pixviz.rerun_log.static_scene import SceneLog, log_scene
from pixviz.rerun_log.training import Probe, TrainingLogger, log_history, training_hook, training_logger

__all__ = [
    "APP_ID", "LAYOUTS", "QUERY_TIMELINE", "TRAIN_TIMELINE", "Probe", "QueryLogger", "RecordStats", "RunRecorder",
    "SceneLog", "TrainingLogger", "WebViewer", "layout", "log_compare_query", "log_history", "log_query", "log_scene",
    "record_run", "training_hook", "training_logger", "write_layouts",
]
