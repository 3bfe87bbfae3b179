"""The selected query as the viewer shows it: :class:`QueryView` localizes it with the current settings and draws
the results into the 2D panels, the 3D scene, the figures, the diagnosis and the status line."""

from __future__ import annotations

import time

import numpy as np
import viser

from pixviz.core.result import QueryResult
from pixviz.util.lru import LRUCache
from pixviz.viewer.compute import Engine, Settings
from pixviz.viewer.gui import ViewerGui
from pixviz.viewer.scene3d import Scene3D, small_image


class QueryView:
    """One query's update, and what the last one gave (``results``, ``panels``) and took (``last_update_ms``...).

    Args:
        engine: Localizes (on cached network outputs).
        scene: Decodes the query images (the last 32 are kept).
        gui: The handles drawn into.
        scene3d: The 3D scene.
        server: For atomic GUI updates.
        extent: The scene extent (the diagnosis's error scale).
    """

    def __init__(self, engine: Engine, scene, gui: ViewerGui, scene3d: Scene3D, server: viser.ViserServer,
                 extent: float) -> None:
        self.engine, self.scene, self.gui, self.scene3d, self.server, self.extent = (engine, scene, gui, scene3d,
                                                                                     server, extent)
        self.results: dict[str, QueryResult | None] = {"A": None, "B": None}
        self.panels: dict[str, np.ndarray | None] = {"A": None, "B": None}
        self.last_update_ms = float("nan")
        self.last_localize_ms = float("nan")
        self.update_ms_history: list[float] = []
        self._rgb: LRUCache[str, np.ndarray] = LRUCache(32)

    def rgb(self, name: str) -> np.ndarray:
        return self._rgb.get_or_compute(name, lambda: self.scene.load_rgb(name))

    def update(self, name: str, settings: dict[str, Settings], *, query_changed: bool, panels_only: bool,
               position: tuple[int, int]) -> None:
        """Localize ``name`` with each set of ``settings`` and show the results.

        Args:
            query_changed: A newly selected query (its image goes into the 3D scene).
            panels_only: Only the 2D panels' look changed (heatmap opacity, keypoints): the rest stays.
            position: ``(i, n)``: the query is the i-th of n (the status line says so).
        """
        t0 = time.perf_counter()
        results = {k: self.engine.localize(name, s) for k, s in settings.items()}
        results.setdefault("B", None)
        self.results = results
        t_loc = time.perf_counter()
        pred, rgb = self.engine.prediction(name), self.rgb(name)
        with self.server.atomic():
            self.gui.show_panels(self.panels, rgb, pred, results, settings)
            if not panels_only:
                self.scene3d.update_query(name, results, image_small=small_image(rgb) if query_changed else None,
                                          **self.gui.scene_options())
                self.gui.show_query(name, results, self.extent)
        ms = (time.perf_counter() - t0) * 1e3
        self.last_update_ms = ms
        self.last_localize_ms = (t_loc - t0) * 1e3
        self.update_ms_history.append(ms)
        self.gui.status.content = (f"query **{name}** ({position[0]}/{position[1]}) updated in {ms:.0f} ms "
                                   f"(selection + PnP {self.last_localize_ms:.0f} ms)")
