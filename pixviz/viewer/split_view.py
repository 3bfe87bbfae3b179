"""The test-split pass as the viewer shows it: :class:`SplitView` runs a :class:`~pixviz.viewer.compute.SplitRunner`
and puts its progress, the error CDF and the test frustums' colours into the handles it is given."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager

import numpy as np
import viser

from pixviz.core.result import QueryResult
from pixviz.viewer import figures
from pixviz.viewer.compute import Engine, Settings, SplitRunner
from pixviz.viewer.scene3d import Scene3D


class SplitView:
    """Re-localizes the test split when the settings change and shows the results.

    Args:
        engine: Localizes.
        names: The test queries.
        server: For atomic GUI updates.
        scene3d: Colours the test frustums by error (settings A).
        progress: Progress bar handle; ``status``: markdown handle; ``fig_cdf`` and ``plot_cdf``: the CDF figure
            and its plotly handle.
        extent: The scene extent (the CDF's error scale).
        lock: Held while a pass's results are stored and shown (the viewer's update lock).
        after_done: Called under ``lock`` once a pass's results are shown.
    """

    def __init__(self, engine: Engine, names: list[str], *, server: viser.ViserServer, scene3d: Scene3D, progress,
                 status: viser.GuiMarkdownHandle, fig_cdf, plot_cdf: viser.GuiPlotlyHandle, extent: float,
                 lock: AbstractContextManager, after_done: Callable[[], None] | None = None) -> None:
        self.server, self.scene3d, self.extent, self.lock, self.after_done = server, scene3d, extent, lock, after_done
        self.progress, self.status, self.fig_cdf, self.plot_cdf = progress, status, fig_cdf, plot_cdf
        self.results: dict[str, dict[str, QueryResult]] = {}
        self.summary: dict[str, dict[str, float]] = {}
        self.last_request: dict[str, Settings] | None = None
        self._stopped = False
        self.runner = SplitRunner(engine, names, on_progress=self._on_progress, on_done=self._on_done)

    def request(self, settings: dict[str, Settings]) -> None:
        """Start a pass for these settings, unless the last pass requested was for the same ones."""
        if settings == self.last_request:
            return
        self.last_request = dict(settings)
        self.progress.value = 0.0
        self.status.content = "test split: recomputing..."
        self.runner.request(settings)

    def wait(self, timeout: float | None = 60.0) -> bool:
        """Wait for the pass of the latest request; False on timeout."""
        return self.runner.wait(timeout)

    def worst_first(self, names: list[str]) -> list[str]:
        """``names`` by settings A's translation error, worst (and failed) first, the unlocalized last."""
        res = self.results.get("A", {})

        def key(n: str) -> tuple[float, str]:
            r = res.get(n)
            t = r.t_err if r is not None else -1.0
            return (-(t if np.isfinite(t) else np.inf), n)

        return sorted(names, key=key)

    def stop(self) -> None:
        self._stopped = True
        self.runner.stop()

    def _on_progress(self, done: int, total: int) -> None:
        if self._stopped:
            return
        self.progress.value = 100.0 * done / max(total, 1)
        self.status.content = f"test split: {done}/{total} localized..."

    def _on_done(self, results: dict[str, dict[str, QueryResult]]) -> None:
        if self._stopped:
            return
        with self.lock:
            self.results = results
            labels = {k: s.label for k, s in (self.last_request or {}).items()}
            with self.server.atomic():
                self.summary = figures.update_cdf_figure(self.fig_cdf, results, extent=self.extent, labels=labels)
                self.plot_cdf.figure = self.fig_cdf
                if "A" in results:
                    self.scene3d.update_split(results["A"])
                self.progress.value = 100.0
                n = sum(len(r) for r in results.values())
                self.status.content = (f"test split: {n} localizations in {self.runner.last_pass_ms:.0f} ms "
                                       f"(cached network outputs)")
            if self.after_done is not None:
                self.after_done()
