"""The interactive debugger (``pixviz view`` / ``python app.py``) on Viser.

- :class:`~pixviz.viewer.debugger.ViewerApp`: the server, 3D scene, 2D panels, live controls, figures; its
  properties (``selected``, ``results``, ``split_results``, ``last_update_ms``...) and methods (``select``,
  ``step``, ``set_settings``, ``wait_split``, ``export``, ``send_to_rerun``, ``stop``) drive it from code.
- :mod:`.compute`: localization on cached network outputs, the result cache and the split-wide runner.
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
