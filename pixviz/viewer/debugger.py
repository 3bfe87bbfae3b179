"""The interactive debugger: :class:`ViewerApp` ties the Viser server, the 3D scene, the 2D panels, the live
controls, the figures and the split-wide runner together.

A settings change updates the selected query at once (re-selection and PnP on the cached network outputs, then
only the handles that changed), and starts a background pass over the test split for the CDF and the test
frustums' colours. Every callback is guarded: an error shows in the GUI and the server keeps running.
"""

from __future__ import annotations

import functools
import logging
import sys
import threading
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
import viser

from pixviz.core.localizer import Localizer, QueryResult
from pixviz.util.errors import PixvizError
from pixviz.viewer import colors, figures
from pixviz.viewer.compute import Engine, Settings, SplitRunner
from pixviz.viewer.controls import SettingsControls, default_settings_b
from pixviz.viewer.diagnosis import diagnosis_markdown
from pixviz.viewer.export import safe_export_dir, write_export
from pixviz.viewer.panel2d import compose
from pixviz.viewer.scene3d import Scene3D, small_image

_logger = logging.getLogger(__name__)

LOOPBACK = ("127.0.0.1", "localhost", "::1")
ORDERS = ("name", "worst error first")


def is_loopback(host: str) -> bool:
    return host in LOOPBACK or host.startswith("127.")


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
    """

    def __init__(self, scene, localizer: Localizer, *, host: str = "127.0.0.1", port: int = 8080,
                 settings: Settings | None = None, settings_b: Settings | None = None,
                 export_dir: str | Path | None = None, rerun: bool = False, queries: list[str] | None = None) -> None:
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
        self.last_update_ms = float("nan")
        self.last_localize_ms = float("nan")
        self.update_ms_history: list[float] = []
        self.selected: str = self.names[0]
        self.results: dict[str, QueryResult | None] = {"A": None, "B": None}
        self.split_results: dict[str, dict[str, QueryResult]] = {}
        self.split_summary: dict[str, dict[str, float]] = {}
        self.order: list[str] = list(self.names)
        self.panels: dict[str, np.ndarray | None] = {"A": None, "B": None}
        self._lock = threading.RLock()
        self._pending_lock = threading.Lock()
        self._pending_query = self._pending_full = False
        self._req = 0
        self._rgb: OrderedDict[str, np.ndarray] = OrderedDict()
        self._panel_cache: dict[str, dict] = {"A": {}, "B": {}}
        self._last_split_request: dict[str, Settings] | None = None
        self._split_generation = 0
        self._stopped = False
        self.rerun = None

        a = settings or Settings()
        if a.select.strategy not in self.strategies:
            import dataclasses

            a = Settings(dataclasses.replace(a.select, strategy=self.strategies[0]), a.pnp)
        b = settings_b or default_settings_b(a, self.strategies)

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = self.server.get_port()
        self.server.gui.configure_theme(control_layout="floating", control_width="large", show_share_button=False,
                                        show_logo=False, dark_mode=False)
        self.scene3d = Scene3D(self.server, scene, self.names, on_click_query=self._guard(self._on_frustum_click))
        self._build_gui(a, b)
        if rerun:
            self._start_rerun(serve=True)
        if not is_loopback(host):
            print(f"pixviz view: WARNING: serving on {host}:{self.port}, reachable from the network "
                  f"(--host {host} given deliberately)", file=sys.stderr)
        self.runner = SplitRunner(self.engine, self.names, on_progress=self._on_split_progress,
                                  on_done=self._on_split_done)
        self.refresh(query_changed=True)

    # --- GUI construction ---------------------------------------------------------------------------------------
    def _build_gui(self, a: Settings, b: Settings) -> None:
        gui = self.server.gui
        n_train, n_test = len(self.scene.train_names), len(self.names)
        exposed = "" if is_loopback(self.host) else (
            f"\n\n**Exposed on {self.host}:{self.port}**: reachable from other machines.")
        net = "network outputs" if self.engine.has_network else "no checkpoint: sift only"
        self.header = gui.add_markdown(
            f"**pixviz** - `{Path(self.scene.root).name}`: {n_train} train, {n_test} queries, "
            f"{self.scene.num_points3D} points ({net}){exposed}")
        self.status = gui.add_markdown("starting")

        with gui.add_folder("Query"):
            self.query = gui.add_dropdown("query", self.order, initial_value=self.selected)
            self.index = gui.add_slider("index", 0, max(len(self.order) - 1, 1), 1, 0,
                                        disabled=len(self.order) < 2)
            self.prev_button = gui.add_button("Prev", icon=viser.Icon.ARROW_LEFT)
            self.next_button = gui.add_button("Next", icon=viser.Icon.ARROW_RIGHT)
            self.order_by = gui.add_dropdown("order", ORDERS, initial_value=ORDERS[0])
            self.snap = gui.add_checkbox("snap view to query", False)
        self.query.on_update(self._guard(lambda _e: self.select(str(self.query.value))))
        self.index.on_update(self._guard(self._on_index))
        self.prev_button.on_click(self._guard(lambda _e: self.step(-1)))
        self.next_button.on_click(self._guard(lambda _e: self.step(+1)))
        self.order_by.on_update(self._guard(lambda _e: self._apply_order()))
        self.snap.on_update(self._guard(lambda _e: self.snap.value and self.scene3d.snap_clients(self.selected)))

        with gui.add_folder("Image (A | B)"):
            self.image_a = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="A", format="jpeg", jpeg_quality=85)
            self.image_b = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="B", format="jpeg", jpeg_quality=85,
                                         visible=False)
            self.opacity = gui.add_slider("heatmap opacity", 0.0, 1.0, 0.05, 0.45 if self.engine.has_network else 0.0,
                                          disabled=not self.engine.has_network)
            self.show_kps_2d = gui.add_checkbox("keypoints in image", True)
        for h in (self.opacity, self.show_kps_2d):
            h.on_update(self._guard(lambda _e: self.refresh(panels_only=True)))

        on_settings = self._guard(lambda _e: self.refresh(settings_changed=True))
        with gui.add_folder("Settings A"):
            self.controls_a = SettingsControls(gui, a, self.strategies, on_settings)
        with gui.add_folder("Compare A vs B", expand_by_default=False):
            self.compare = gui.add_checkbox("compare", False)
            with gui.add_folder("Settings B") as self.folder_b:
                self.controls_b = SettingsControls(gui, b, self.strategies, on_settings)
            self.folder_b.visible = False
        self.compare.on_update(self._guard(lambda _e: self._on_compare()))

        with gui.add_folder("Diagnosis"):
            self.diagnosis = gui.add_markdown("")
        with gui.add_folder("Figures"):
            self.fig_query = figures.query_figure()
            self.fig_timings = figures.timings_figure()
            self.fig_cdf = figures.cdf_figure()
            # Viser 1.1.1 draws a plotly figure at height = width * aspect.
            self.plot_query = gui.add_plotly(self.fig_query, aspect=0.5, config={"displayModeBar": False})
            self.plot_timings = gui.add_plotly(self.fig_timings, aspect=0.32, config={"displayModeBar": False})
            self.split_progress = gui.add_progress_bar(0.0, animated=True)
            self.split_status = gui.add_markdown("test split: waiting")
            self.plot_cdf = gui.add_plotly(self.fig_cdf, aspect=0.6, config={"displayModeBar": False})
            self.legend = gui.add_html(colors.legend_html(self.extent))
        with gui.add_folder("Display", expand_by_default=False):
            self.show_points = gui.add_checkbox("SfM points", True)
            self.show_train = gui.add_checkbox("train cameras", True)
            self.show_tests = gui.add_checkbox("test frustums", True)
            self.show_kps_3d = gui.add_checkbox("3D keypoints (A)", True)
            self.show_kps_3d_b = gui.add_checkbox("3D keypoints (B)", False)
            self.show_rays = gui.add_checkbox("rays (A)", False)
        self.show_points.on_update(self._guard(lambda _e: self.scene3d.set_layer_visibility(points=self.show_points.value)))
        self.show_train.on_update(self._guard(lambda _e: self.scene3d.set_layer_visibility(train=self.show_train.value)))
        self.show_tests.on_update(self._guard(lambda _e: self.scene3d.set_layer_visibility(tests=self.show_tests.value)))
        for h in (self.show_kps_3d, self.show_kps_3d_b, self.show_rays):
            h.on_update(self._guard(lambda _e: self.refresh()))
        with gui.add_folder("Rerun and export", expand_by_default=False):
            self.rerun_button = gui.add_button("Send to Rerun", icon=viser.Icon.SEND)
            self.export_name = gui.add_text("export folder", "export")
            self.export_button = gui.add_button("Export", icon=viser.Icon.DOWNLOAD)
            self.action_status = gui.add_markdown(f"exports go under `{self.export_root}`")
        self.rerun_button.on_click(self._guard(self._on_send_rerun))
        self.export_button.on_click(self._guard(self._on_export))

    # --- guarded callbacks --------------------------------------------------------------------------------------
    def _guard(self, fn):
        """Wrap a callback: an exception is logged and shown, never raised into Viser."""

        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except Exception as e:  # noqa: BLE001 - the server must outlive any callback
                _logger.exception("viewer callback")
                msg = f"{type(e).__name__}: {e}" if not isinstance(e, PixvizError) else str(e)
                self.errors.append(msg)
                try:
                    self.status.content = f"**error**: {msg}"
                except Exception:  # noqa: BLE001
                    pass
                return None

        return wrapped

    def _on_index(self, _e) -> None:
        i = int(np.clip(int(self.index.value), 0, len(self.order) - 1))
        if self.order[i] != self.selected:
            self.select(self.order[i])

    def _on_frustum_click(self, name: str) -> None:
        self.select(name)

    def _on_compare(self) -> None:
        on = bool(self.compare.value)
        self.folder_b.visible = on
        self.image_b.visible = on
        self.refresh(settings_changed=True)

    # --- selection ----------------------------------------------------------------------------------------------
    def select(self, name: str) -> None:
        """Select a query (as the dropdown, the slider, the buttons or a click on its frustum do)."""
        if name not in self.names:
            raise PixvizError(f"{name!r} is not one of the viewer's queries")
        with self._lock:
            changed = name != self.selected
            self.selected = name
            if self.query.value != name:
                self.query.value = name
            i = self.order.index(name)
            if int(self.index.value) != i:
                self.index.value = i
            if changed:
                self.refresh(query_changed=True)
                if self.snap.value:
                    self.scene3d.snap_clients(name)

    def step(self, delta: int) -> None:
        """The previous / next query in the current order (wrapping around)."""
        i = self.order.index(self.selected)
        self.select(self.order[(i + delta) % len(self.order)])

    def _apply_order(self) -> None:
        with self._lock:
            res = self.split_results.get("A", {})
            if self.order_by.value == "worst error first" and res:
                def key(n):
                    r = res.get(n)
                    t = r.t_err if r is not None else -1.0
                    return (-(t if np.isfinite(t) else np.inf), n)

                order = sorted(self.names, key=key)
            else:
                order = sorted(self.names)
            if order == self.order:
                return
            self.order = order
            self.query.options = order
            i = order.index(self.selected)
            if int(self.index.value) != i:
                self.index.value = i

    # --- settings -----------------------------------------------------------------------------------------------
    @property
    def settings(self) -> dict[str, Settings]:
        """The active settings sets: ``{"A": ...}``, plus ``"B"`` in compare mode."""
        out = {"A": self.controls_a.read()}
        if self.compare.value:
            out["B"] = self.controls_b.read()
        return out

    def set_settings(self, label: str = "A", **values) -> None:
        """Change settings through their GUI handles (exactly what a browser change does)."""
        (self.controls_a if label == "A" else self.controls_b).set(**values)

    # --- the per-query update -----------------------------------------------------------------------------------
    def rgb(self, name: str) -> np.ndarray:
        img = self._rgb.get(name)
        if img is None:
            img = self.scene.load_rgb(name)
            self._rgb[name] = img
            if len(self._rgb) > 32:
                self._rgb.popitem(last=False)
        return img

    def refresh(self, *, query_changed: bool = False, settings_changed: bool = False, panels_only: bool = False
                ) -> None:
        """Recompute the selected query with the current settings and update what depends on it."""
        with self._pending_lock:
            self._req += 1
            my = self._req
            self._pending_query |= query_changed
            self._pending_full |= not panels_only
        with self._lock:
            if self._stopped:
                return
            with self._pending_lock:
                if my != self._req:
                    return  # a newer change is queued behind this one: it does this one's work too
                query_changed, panels_only = self._pending_query, not self._pending_full
                self._pending_query = self._pending_full = False
            t0 = time.perf_counter()
            name = self.selected
            settings = self.settings
            results = {k: self.engine.localize(name, s) for k, s in settings.items()}
            results.setdefault("B", None)
            self.results = results
            t_loc = time.perf_counter()
            pred = self.engine.prediction(name)
            rgb = self.rgb(name)
            with self.server.atomic():
                for label, handle in (("A", self.image_a), ("B", self.image_b)):
                    r = results.get(label)
                    if r is None:
                        self.panels[label] = None
                        continue
                    title = f"{label}: {settings[label].label.split(' | ')[0]} | {r.n_keypoints} kps, " + (
                        f"{r.n_inliers} inl" if r.ok else "FAILED")
                    img = compose(rgb, pred, r, opacity=float(self.opacity.value),
                                  show_keypoints=bool(self.show_kps_2d.value), title=title,
                                  cache=self._panel_cache[label])
                    self.panels[label] = img
                    handle.image = img
                if not panels_only:
                    self.scene3d.update_query(name, results, image_small=small_image(rgb) if query_changed else None,
                                              show_rays=bool(self.show_rays.value),
                                              show_kps={"A": bool(self.show_kps_3d.value),
                                                        "B": bool(self.show_kps_3d_b.value)})
                    figures.update_query_figure(self.fig_query, results, title=f"{name}")
                    self.plot_query.figure = self.fig_query
                    figures.update_timings_figure(self.fig_timings, results)
                    self.plot_timings.figure = self.fig_timings
                    self.diagnosis.content = f"**{name}**\n\n" + diagnosis_markdown(results, self.extent)
            ms = (time.perf_counter() - t0) * 1e3
            self.last_update_ms = ms
            self.last_localize_ms = (t_loc - t0) * 1e3
            self.update_ms_history.append(ms)
            self.status.content = (f"query **{name}** ({self.order.index(name) + 1}/{len(self.order)}) updated in "
                                   f"{ms:.0f} ms (selection + PnP {self.last_localize_ms:.0f} ms)")
            if settings != self._last_split_request:
                self._last_split_request = dict(settings)
                self.split_progress.value = 0.0
                self.split_status.content = "test split: recomputing..."
                self._split_generation = self.runner.request(settings)

    # --- the split-wide pass ------------------------------------------------------------------------------------
    def _on_split_progress(self, done: int, total: int) -> None:
        if self._stopped:
            return
        self.split_progress.value = 100.0 * done / max(total, 1)
        self.split_status.content = f"test split: {done}/{total} localized..."

    def _on_split_done(self, results: dict[str, dict[str, QueryResult]]) -> None:
        if self._stopped:
            return
        with self._lock:
            self.split_results = results
            labels = {k: s.label for k, s in (self._last_split_request or {}).items()}
            with self.server.atomic():
                self.split_summary = figures.update_cdf_figure(self.fig_cdf, results, extent=self.extent,
                                                               labels=labels)
                self.plot_cdf.figure = self.fig_cdf
                if "A" in results:
                    self.scene3d.update_split(results["A"])
                self.split_progress.value = 100.0
                n = sum(len(r) for r in results.values())
                self.split_status.content = (f"test split: {n} localizations in {self.runner.last_pass_ms:.0f} ms "
                                             f"(cached network outputs)")
            if self.order_by.value != "name":
                self._apply_order()

    def wait_split(self, timeout: float | None = 60.0) -> bool:
        """Wait for the test-split pass of the current settings; False on timeout."""
        return self.runner.wait(timeout)

    # --- Rerun and export ---------------------------------------------------------------------------------------
    def _start_rerun(self, *, serve: bool) -> None:
        from pixviz.viewer.rerun_bridge import RerunLink

        self.rerun = RerunLink(self.scene, serve=serve, rrd_path=self.export_root / "rerun" / "view.rrd")
        if serve:
            self.rerun.start()
            print(f"pixviz view: Rerun web viewer at {self.rerun.url}", file=sys.stderr)
            self.header.content += f"\n\nRerun: [{self.rerun.url}]({self.rerun.url})"

    def send_to_rerun(self) -> str:
        """Log the selected query (A, and B in compare mode) to Rerun; returns where it went."""
        if self.rerun is None:
            self._start_rerun(serve=False)
        with self._lock:
            name, results = self.selected, dict(self.results)
            labels = {k: s.label for k, s in self.settings.items()}
        where = self.rerun.send(results, self.engine.prediction(name), rgb=self.rgb(name), labels=labels)
        self.action_status.content = f"sent **{name}** to Rerun: `{where}`"
        return where

    def _on_send_rerun(self, event) -> None:
        where = self.send_to_rerun()
        if event is not None and event.client is not None:
            event.client.add_notification("Sent to Rerun", where, auto_close_seconds=4.0)

    def export(self, name: str | None = None) -> Path:
        """Write the current query, panels, figures and split results into ``export_root/NAME``."""
        out = safe_export_dir(self.export_root, name if name is not None else str(self.export_name.value))
        with self._lock:
            settings = self.settings
            files = write_export(out, scene=self.scene, query=self.selected, settings=settings,
                                 results={k: v for k, v in self.results.items() if v is not None},
                                 panels={f"panel_{k}": v for k, v in self.panels.items() if v is not None},
                                 figures={"query": self.fig_query, "timings": self.fig_timings, "cdf": self.fig_cdf},
                                 split=self.split_results)
        self.action_status.content = f"exported {len(files)} files to `{out}`"
        return out

    def _on_export(self, event) -> None:
        try:
            out = self.export()
        except PixvizError as e:
            self.action_status.content = f"**export refused**: {e}"
            if event is not None and event.client is not None:
                event.client.add_notification("Export refused", str(e), color="red", auto_close_seconds=6.0)
            return
        if event is not None and event.client is not None:
            event.client.add_notification("Exported", str(out), auto_close_seconds=4.0)

    # --- life cycle ---------------------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "::") else self.host
        return f"http://{host}:{self.port}"

    def stop(self) -> None:
        """Stop the split runner, the Rerun link and the server (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self.runner.stop()
        if self.rerun is not None:
            self.rerun.stop()
        self.server.stop()

    def __enter__(self) -> ViewerApp:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Block until Ctrl-C (or :meth:`stop` from another thread), then stop cleanly."""
        import signal

        try:
            while not self._stopped:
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
