"""The interactive debugger (``pixviz view`` / ``python app.py``) on Viser.

- :class:`~pixviz.viewer.debugger.ViewerApp`: ties the parts together; its properties (``selected``, ``results``,
  ``split_results``, ``last_update_ms``, the GUI handles...) and methods (``select``, ``step``, ``set_settings``,
  ``wait_split``, ``export``, ``send_to_rerun``, ``stop``) drive it from code.
- :mod:`.gui`: the GUI's handles (:class:`~pixviz.viewer.gui.ViewerGui`), built, wired and drawn into;
  :mod:`.updates`: the update queue that merges piled-up requests; :mod:`.query_view`: the selected query's update;
  :mod:`.split_view`: the split-wide pass as shown.
- :mod:`.compute`: localization on the localizer's cached network outputs and results, and the split-wide runner.
- :mod:`.scene3d`, :mod:`.panel2d`, :mod:`.figures`, :mod:`.diagnosis`, :mod:`.controls`, :mod:`.export`,
  :mod:`.rerun_bridge`: the parts; :mod:`.oracle`: a scene with oracle network outputs (no training needed).
"""

from pixviz.viewer.compute import Engine, Settings, SplitRunner

__all__ = ["Engine", "Settings", "SplitRunner", "ViewerApp"]


def __getattr__(name):
    if name == "ViewerApp":  # viser is imported only when the app is used
        from pixviz.viewer.debugger import ViewerApp

        return ViewerApp
    raise AttributeError(name)
