"""The interactive debugger: :class:`ViewerApp` ties the Viser server, the 3D scene, the GUI (:mod:`.gui`), the
update queue (:mod:`.updates`), the selected query's update (:mod:`.query_view`) and the split-wide pass
(:mod:`.split_view`) together.

A settings change updates the selected query at once (re-selection and PnP on the cached network outputs, then
only the handles that changed), and starts a background pass over the test split for the CDF and the test
frustums' colours. Every callback is guarded: an error shows in the GUI and the server keeps running.
"""

from __future__ import annotations

import dataclasses
import functools
import signal
import sys
import threading
import time
from operator import attrgetter
from pathlib import Path

import viser

from pixviz.core.localizer import Localizer
from pixviz.util.errors import PixvizError
from pixviz.viewer.compute import Engine, Settings
from pixviz.viewer.controls import initial_settings
from pixviz.viewer.export import safe_export_dir, write_export
from pixviz.viewer.gui import SceneSummary, ViewerGui, build_gui, guarded
from pixviz.viewer.origin import is_loopback, refusing_foreign_origins
from pixviz.viewer.query_view import QueryView
from pixviz.viewer.rerun_bridge import RerunLink
from pixviz.viewer.scene3d import Scene3D
from pixviz.viewer.split_view import SplitView
from pixviz.viewer.updates import UpdateQueue

_GUI_FIELDS = frozenset(f.name for f in dataclasses.fields(ViewerGui))


class ViewerApp:
    """The viewer of one scene and localizer.

    Args:
        scene: The scene.
        localizer: A :class:`~pixviz.core.localizer.Localizer` (``model=None``: only the ``sift`` strategy).
        host: Bind address; loopback by default. Anything else exposes the viewer to the network (it says so).
        port: HTTP/websocket port (Viser takes the next free one when it is in use: see :attr:`port`).
        settings: Initial settings A.
        settings_b: Initial settings B (compare mode).
        export_dir: Root folder of "Export" (GUI names are folders inside it, never outside).
        rerun: Start a Rerun web viewer on 127.0.0.1 and stream "Send to Rerun" there.
        queries: The queries offered (default: the test split, or every image when there is none).
        allowed_origins: Web origins (``http://host:port``) whose pages may connect besides the viewer's own
            (:mod:`pixviz.viewer.origin`).
    """

    def __init__(self, scene, localizer: Localizer, *, host: str = "127.0.0.1", port: int = 8080,
                 settings: Settings | None = None, settings_b: Settings | None = None,
                 export_dir: str | Path | None = None, rerun: bool = False, queries: list[str] | None = None,
                 allowed_origins: tuple[str, ...] = ()) -> None:
        self.scene = scene
        self.engine = Engine(localizer)
        self.strategies = self.engine.strategies()
        if not self.strategies:
            raise PixvizError("nothing to localize with: no checkpoint, and no mapping database (database.db) for "
                              "the sift strategy: give a CKPT or run `pixviz map` on the scene", path=scene.root)
        self.names = list(queries or scene.test_names or scene.names)
        if not self.names:
            raise PixvizError("the scene has no images to localize", path=scene.root)
        self.extent = scene.extent() or 1.0
        self.host = host
        self.export_root = Path(export_dir if export_dir is not None else Path.cwd() / "pixviz-export").resolve()
        self.errors: list[str] = []
        self.selected: str = self.names[0]
        self.order: list[str] = list(self.names)
        self.updates = UpdateQueue()
        self._lock = self.updates.lock  # also serializes selection, ordering, split results, export and Rerun
        a, b = initial_settings(settings, settings_b, self.strategies)
        with refusing_foreign_origins(bind_host=host, allowed=tuple(allowed_origins)):
            self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = self.server.get_port()
        exposed = None if is_loopback(host) else f"{host}:{self.port}"
        summary = SceneSummary(Path(scene.root).name, len(scene.train_names), len(self.names), scene.num_points3D,
                               self.extent, self.engine.has_network, exposed)
        self.gui = g = build_gui(self.server, summary, self.strategies, a, b, names=self.order,
                                 selected=self.selected, export_root=self.export_root)
        self.rerun = RerunLink(scene, serve=rerun, rrd_path=self.export_root / "rerun" / "view.rrd")
        self._guard = functools.partial(guarded, errors=self.errors, status=g.status)
        self.scene3d = Scene3D(self.server, scene, self.names, on_click_query=self._guard(self.select))
        self.view = QueryView(self.engine, scene, g, self.scene3d, self.server, self.extent)
        self.split = SplitView(self.engine, self.names, server=self.server, scene3d=self.scene3d,
                               progress=g.split_progress, status=g.split_status, fig_cdf=g.fig_cdf,
                               plot_cdf=g.plot_cdf, extent=self.extent, lock=self._lock,
                               after_done=lambda: g.order_by.value != "name" and self._apply_order())
        g.connect(self._guard, select=self.select, step=self.step, reorder=self._apply_order,
                  snap=lambda: self.scene3d.snap_clients(self.selected),
                  layers=self.scene3d.set_layer_visibility, refresh=self.refresh, rerun=self.send_to_rerun,
                  export=self.export)
        if rerun:  # else the link starts on the first "Send to Rerun", into a recording file
            print(f"pixviz view: Rerun web viewer at {self.rerun.start().url}", file=sys.stderr)
            g.header.content += f"\n\nRerun: [{self.rerun.url}]({self.rerun.url})"
        if not is_loopback(host):
            print(f"pixviz view: WARNING: serving on {host}:{self.port}, reachable from the network "
                  f"(--host {host} given deliberately)", file=sys.stderr)
        self.refresh(query_changed=True)

    def __getattr__(self, name: str):
        """The GUI's handles and figures (``app.query``, ``app.compare``, ``app.fig_cdf``...) are :attr:`gui`'s."""
        gui = self.__dict__.get("gui")
        if gui is not None and name in _GUI_FIELDS:
            return getattr(gui, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    # --- selection ----------------------------------------------------------------------------------------------
    def select(self, name: str) -> None:
        """Select a query (as the dropdown, the slider, the buttons or a click on its frustum do)."""
        if name not in self.names:
            raise PixvizError(f"{name!r} is not one of the viewer's queries")
        with self._lock:
            changed = name != self.selected
            self.selected = name
            self.gui.show_selection(name, self.order)
            if changed:
                self.refresh(query_changed=True)
                if self.gui.snap.value:
                    self.scene3d.snap_clients(name)

    def step(self, delta: int) -> None:
        """The previous / next query in the current order (wrapping around). Read and moved under the lock: two
        clients clicking "Next" at once move two steps, not one."""
        with self._lock:
            i = self.order.index(self.selected)
            self.select(self.order[(i + delta) % len(self.order)])

    def _apply_order(self) -> None:
        with self._lock:
            worst = self.gui.order_by.value == "worst error first" and self.split.results.get("A")
            order = self.split.worst_first(self.names) if worst else sorted(self.names)
            if order != self.order:
                self.order = order
                self.gui.show_selection(self.selected, order)

    # --- settings -----------------------------------------------------------------------------------------------
    @property
    def settings(self) -> dict[str, Settings]:
        """The active settings sets: ``{"A": ...}``, plus ``"B"`` in compare mode."""
        return self.gui.settings

    def set_settings(self, label: str = "A", **values) -> None:
        """Change settings through their GUI handles (exactly what a browser change does)."""
        (self.gui.controls_a if label == "A" else self.gui.controls_b).set(**values)

    # --- the per-query update (:class:`~pixviz.viewer.query_view.QueryView`) -----------------------------------
    results = property(attrgetter("view.results"), doc="The selected query's result per set (B: None but in compare).")
    panels = property(attrgetter("view.panels"), doc="The 2D panels drawn last, per set.")
    last_update_ms = property(attrgetter("view.last_update_ms"), doc="The last update's time, all of it.")
    last_localize_ms = property(attrgetter("view.last_localize_ms"), doc="The last update's selection and PnP time.")
    update_ms_history = property(attrgetter("view.update_ms_history"), doc="Every update's time.")

    def refresh(self, *, query_changed: bool = False, settings_changed: bool = False, panels_only: bool = False
                ) -> None:
        """Recompute the selected query with the current settings and update what depends on it (requests that
        pile up while one runs are merged: see :class:`~pixviz.viewer.updates.UpdateQueue`)."""
        self.updates.submit(query_changed=query_changed, panels_only=panels_only, run=self._update)

    def _update(self, query_changed: bool, panels_only: bool) -> None:
        name, settings = self.selected, self.settings
        self.view.update(name, settings, query_changed=query_changed, panels_only=panels_only,
                         position=(self.order.index(name) + 1, len(self.order)))
        self.split.request(settings)

    # --- the split-wide pass (:class:`~pixviz.viewer.split_view.SplitView`) -------------------------------------
    split_results = property(attrgetter("split.results"), doc="Each set's results over the test split.")
    split_summary = property(attrgetter("split.summary"), doc="Each set's CDF summary over the test split.")
    runner = property(attrgetter("split.runner"), doc="The split runner (``last_pass_ms``...).")

    def wait_split(self, timeout: float | None = 60.0) -> bool:
        """Wait for the test-split pass of the current settings; False on timeout."""
        return self.split.wait(timeout)

    # --- Rerun and export ---------------------------------------------------------------------------------------
    def send_to_rerun(self) -> str:
        """Log the selected query (A, and B in compare mode) to Rerun; returns where it went."""
        with self._lock:
            name, results = self.selected, dict(self.results)
            labels = {k: s.label for k, s in self.settings.items()}
        where = self.rerun.send(results, self.engine.prediction(name), rgb=self.view.rgb(name), labels=labels)
        self.gui.action_status.content = f"sent **{name}** to Rerun: `{where}`"
        return where

    def export(self, name: str | None = None) -> Path:
        """Write the current query, panels, figures and split results into ``export_root/NAME``."""
        out = safe_export_dir(self.export_root, name if name is not None else str(self.gui.export_name.value))
        with self._lock:  # results and panels left out (None) are not written
            files = write_export(out, scene=self.scene, query=self.selected, settings=self.settings,
                                 results=self.results, panels={f"panel_{k}": v for k, v in self.panels.items()},
                                 figures=self.gui.figures, split=self.split_results)
        self.gui.action_status.content = f"exported {len(files)} files to `{out}`"
        return out

    def _on_export(self, event) -> None:
        self.gui.export_clicked(event, self.export)

    # --- life cycle ---------------------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        """Stop the updates, the split runner, the Rerun link and the server (idempotent)."""
        if self.updates.stopped:
            return
        self.updates.stop()
        self.split.stop()
        self.rerun.stop()
        self.server.stop()

    def __enter__(self) -> ViewerApp:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Block until Ctrl-C (or :meth:`stop` from another thread), then stop cleanly."""
        try:
            while not self.updates.stopped:
                time.sleep(0.5)
        except KeyboardInterrupt:
            print("pixviz view: stopping", file=sys.stderr)
        finally:
            # A second Ctrl-C must not cut the shutdown short: threads inside OpenCV/COLMAP calls have to finish
            # their query, or the interpreter aborts at exit.
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if threading.current_thread() is \
                threading.main_thread() else None
            try:
                self.stop()
            finally:
                if previous is not None:
                    signal.signal(signal.SIGINT, previous)
