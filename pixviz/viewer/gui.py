"""The debugger's GUI: :func:`build_gui` lays out the Viser handles and returns them as a :class:`ViewerGui`, whose
methods wire them to the app's callbacks and show a query's results in them; :func:`guarded` keeps callback errors
out of Viser. Nothing here localizes."""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import plotly.graph_objects as go
import viser

from pixviz.core.result import QueryResult
from pixviz.util.errors import PixvizError
from pixviz.viewer import colors, figures
from pixviz.viewer.compute import Settings
from pixviz.viewer.controls import SettingsControls
from pixviz.viewer.diagnosis import diagnosis_markdown
from pixviz.viewer.panel2d import compose

_logger = logging.getLogger(__name__)

ORDERS = ("name", "worst error first")


def guarded(fn: Callable, *, errors: list[str], status: viser.GuiMarkdownHandle) -> Callable:
    """``fn`` wrapped for a Viser callback: an exception is logged, appended to ``errors`` and shown in ``status``,
    never raised into Viser (the server must outlive any callback); the call then returns None."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - the server must outlive any callback
            _logger.exception("viewer callback")
            msg = f"{type(e).__name__}: {e}" if not isinstance(e, PixvizError) else str(e)
            errors.append(msg)
            try:
                status.content = f"**error**: {msg}"
            except Exception:  # noqa: BLE001
                pass
            return None

    return wrapped


def notify(event: viser.GuiEvent | None, title: str, body: str, **kwargs) -> None:
    """A notification in the browser that clicked (none for a call from code)."""
    if event is not None and event.client is not None:
        event.client.add_notification(title, body, **kwargs)


@dataclass(frozen=True)
class SceneSummary:
    """What the header says about the scene; ``exposed``: ``host:port`` when not bound to loopback."""

    name: str
    n_train: int
    n_queries: int
    n_points: int
    extent: float
    has_network: bool
    exposed: str | None = None

    def markdown(self) -> str:
        net = "network outputs" if self.has_network else "no checkpoint: sift only"
        exposed = f"\n\n**Exposed on {self.exposed}**: reachable from other machines." if self.exposed else ""
        return (f"**pixviz** - `{self.name}`: {self.n_train} train, {self.n_queries} queries, "
                f"{self.n_points} points ({net}){exposed}")


@dataclass(eq=False)
class ViewerGui:
    """The GUI's handles, the plotly figures they draw, and the 2D panels' render caches."""

    header: viser.GuiMarkdownHandle
    status: viser.GuiMarkdownHandle
    # Query
    query: viser.GuiDropdownHandle
    index: viser.GuiSliderHandle
    prev_button: viser.GuiButtonHandle
    next_button: viser.GuiButtonHandle
    order_by: viser.GuiDropdownHandle
    snap: viser.GuiCheckboxHandle
    # Image (A | B)
    image_a: viser.GuiImageHandle
    image_b: viser.GuiImageHandle
    opacity: viser.GuiSliderHandle
    show_kps_2d: viser.GuiCheckboxHandle
    # Settings A, Compare A vs B
    controls_a: SettingsControls
    compare: viser.GuiCheckboxHandle
    folder_b: viser.GuiFolderHandle
    controls_b: SettingsControls
    diagnosis: viser.GuiMarkdownHandle
    # Figures
    fig_query: go.Figure
    fig_timings: go.Figure
    fig_cdf: go.Figure
    plot_query: viser.GuiPlotlyHandle
    plot_timings: viser.GuiPlotlyHandle
    split_progress: Any  # viser's progress bar handle
    split_status: viser.GuiMarkdownHandle
    plot_cdf: viser.GuiPlotlyHandle
    legend: viser.GuiHtmlHandle
    # Display
    show_points: viser.GuiCheckboxHandle
    show_train: viser.GuiCheckboxHandle
    show_tests: viser.GuiCheckboxHandle
    show_kps_3d: viser.GuiCheckboxHandle
    show_kps_3d_b: viser.GuiCheckboxHandle
    show_rays: viser.GuiCheckboxHandle
    # Rerun and export
    rerun_button: viser.GuiButtonHandle
    export_name: viser.GuiTextHandle
    export_button: viser.GuiButtonHandle
    action_status: viser.GuiMarkdownHandle
    panel_cache: dict[str, dict] = field(default_factory=lambda: {"A": {}, "B": {}})

    def connect(self, guard: Callable[[Callable], Callable], *, select: Callable[[str], None],
                step: Callable[[int], None], reorder: Callable[[], None], snap: Callable[[], None],
                layers: Callable[..., None], refresh: Callable[..., None], rerun: Callable[[], str],
                export: Callable[[], Path]) -> None:
        """Wire the handles, each callback wrapped by ``guard``: ``select(name)`` (the dropdown, the slider),
        ``step(delta)`` (Prev, Next), ``reorder()`` (the order changed), ``snap()`` (snap was checked),
        ``layers(points=/train=/tests=)``, ``refresh(**flags)`` (as :meth:`ViewerApp.refresh
        <pixviz.viewer.debugger.ViewerApp.refresh>`), ``rerun()`` (returns where it went) and ``export()`` (returns
        the folder). Compare mode's visibility (settings B, image B) is handled here."""
        self.query.on_update(guard(lambda _e: select(str(self.query.value))))
        self.index.on_update(guard(lambda _e: select(self.query_at(int(self.index.value)))))
        self.prev_button.on_click(guard(lambda _e: step(-1)))
        self.next_button.on_click(guard(lambda _e: step(+1)))
        self.order_by.on_update(guard(lambda _e: reorder()))
        self.snap.on_update(guard(lambda _e: self.snap.value and snap()))
        for h in (self.opacity, self.show_kps_2d):
            h.on_update(guard(lambda _e: refresh(panels_only=True)))
        on_settings = guard(lambda _e: refresh(settings_changed=True))
        self.controls_a.on_update(on_settings)
        self.controls_b.on_update(on_settings)

        def on_compare(_e) -> None:
            self.folder_b.visible = self.image_b.visible = bool(self.compare.value)
            refresh(settings_changed=True)

        self.compare.on_update(guard(on_compare))
        self.show_points.on_update(guard(lambda _e: layers(points=self.show_points.value)))
        self.show_train.on_update(guard(lambda _e: layers(train=self.show_train.value)))
        self.show_tests.on_update(guard(lambda _e: layers(tests=self.show_tests.value)))
        for h in (self.show_kps_3d, self.show_kps_3d_b, self.show_rays):
            h.on_update(guard(lambda _e: refresh()))
        self.rerun_button.on_click(guard(lambda e: notify(e, "Sent to Rerun", rerun(), auto_close_seconds=4.0)))
        self.export_button.on_click(guard(lambda e: self.export_clicked(e, export)))

    def export_clicked(self, event: viser.GuiEvent | None, export: Callable[[], Path]) -> None:
        """The Export button: a refused folder name is shown, not raised."""
        try:
            out = export()
        except PixvizError as e:
            self.action_status.content = f"**export refused**: {e}"
            notify(event, "Export refused", str(e), color="red", auto_close_seconds=6.0)
            return
        notify(event, "Exported", str(out), auto_close_seconds=4.0)

    def query_at(self, i: int) -> str:
        """The query at slider position ``i`` (clipped) in the dropdown's order."""
        options = self.query.options
        return options[int(np.clip(i, 0, len(options) - 1))]

    @property
    def settings(self) -> dict[str, Settings]:
        """The settings the controls hold: ``{"A": ...}``, plus ``"B"`` in compare mode."""
        out = {"A": self.controls_a.read()}
        if self.compare.value:
            out["B"] = self.controls_b.read()
        return out

    @property
    def figures(self) -> dict[str, go.Figure]:
        return {"query": self.fig_query, "timings": self.fig_timings, "cdf": self.fig_cdf}

    def show_selection(self, name: str, order: list[str]) -> None:
        """Point the query dropdown (its options in ``order``) and the index slider at ``name``."""
        if list(self.query.options) != order:
            self.query.options = order
        if self.query.value != name:
            self.query.value = name
        i = order.index(name)
        if int(self.index.value) != i:
            self.index.value = i

    def show_panels(self, panels: dict[str, np.ndarray | None], rgb: np.ndarray, pred,
                    results: dict[str, QueryResult | None], settings: dict[str, Settings]) -> None:
        """Draw the 2D panels A and B (a set without a result gets none) and store them in ``panels``."""
        for label, handle in (("A", self.image_a), ("B", self.image_b)):
            r = results.get(label)
            if r is None:
                panels[label] = None
                continue
            title = f"{label}: {settings[label].label.split(' | ')[0]} | {r.n_keypoints} kps, " + (
                f"{r.n_inliers} inl" if r.ok else "FAILED")
            img = compose(rgb, pred, r, opacity=float(self.opacity.value), show_keypoints=bool(self.show_kps_2d.value),
                          title=title, cache=self.panel_cache[label])
            panels[label] = img
            handle.image = img

    def show_query(self, name: str, results: dict[str, QueryResult | None], extent: float) -> None:
        """The per-query figures and the diagnosis."""
        figures.update_query_figure(self.fig_query, results, title=f"{name}")
        self.plot_query.figure = self.fig_query
        figures.update_timings_figure(self.fig_timings, results)
        self.plot_timings.figure = self.fig_timings
        self.diagnosis.content = f"**{name}**\n\n" + diagnosis_markdown(results, extent)

    def scene_options(self) -> dict:
        """The Display toggles of the selected query's 3D layer, as ``Scene3D.update_query`` takes them."""
        return dict(show_rays=bool(self.show_rays.value),
                    show_kps={"A": bool(self.show_kps_3d.value), "B": bool(self.show_kps_3d_b.value)})


def build_gui(server: viser.ViserServer, summary: SceneSummary, strategies: list[str], settings_a: Settings,
              settings_b: Settings, *, names: list[str], selected: str, export_root: Path) -> ViewerGui:
    """Set the theme and add every panel to ``server``'s GUI, in order; nothing is wired yet (see
    :meth:`ViewerGui.connect`).

    Args:
        server: The Viser server.
        summary: What the header says.
        strategies: The strategies offered.
        settings_a: Initial settings A; ``settings_b``: of B (compare mode, hidden at first).
        names: The queries in their initial order; ``selected``: the one selected.
        export_root: Where exports go (the Rerun-and-export folder says so).
    """
    gui, h = server.gui, {}
    gui.configure_theme(control_layout="floating", control_width="large", show_share_button=False, show_logo=False,
                        dark_mode=False)
    h["header"] = gui.add_markdown(summary.markdown())
    h["status"] = gui.add_markdown("starting")
    with gui.add_folder("Query"):
        h["query"] = gui.add_dropdown("query", names, initial_value=selected)
        h["index"] = gui.add_slider("index", 0, max(len(names) - 1, 1), 1, 0, disabled=len(names) < 2)
        h["prev_button"] = gui.add_button("Prev", icon=viser.Icon.ARROW_LEFT)
        h["next_button"] = gui.add_button("Next", icon=viser.Icon.ARROW_RIGHT)
        h["order_by"] = gui.add_dropdown("order", ORDERS, initial_value=ORDERS[0])
        h["snap"] = gui.add_checkbox("snap view to query", False)
    with gui.add_folder("Image (A | B)"):
        blank = np.zeros((8, 8, 3), np.uint8)
        h["image_a"] = gui.add_image(blank, label="A", format="jpeg", jpeg_quality=85)
        h["image_b"] = gui.add_image(blank, label="B", format="jpeg", jpeg_quality=85, visible=False)
        h["opacity"] = gui.add_slider("heatmap opacity", 0.0, 1.0, 0.05, 0.45 if summary.has_network else 0.0,
                                      disabled=not summary.has_network)
        h["show_kps_2d"] = gui.add_checkbox("keypoints in image", True)
    with gui.add_folder("Settings A"):
        h["controls_a"] = SettingsControls(gui, settings_a, strategies, radius_max=summary.extent / 20)
    with gui.add_folder("Compare A vs B", expand_by_default=False):
        h["compare"] = gui.add_checkbox("compare", False)
        with gui.add_folder("Settings B") as h["folder_b"]:
            h["controls_b"] = SettingsControls(gui, settings_b, strategies, radius_max=summary.extent / 20)
        h["folder_b"].visible = False
    with gui.add_folder("Diagnosis"):
        h["diagnosis"] = gui.add_markdown("")
    with gui.add_folder("Figures"):
        h["fig_query"], h["fig_timings"], h["fig_cdf"] = (figures.query_figure(), figures.timings_figure(),
                                                          figures.cdf_figure())
        # Viser 1.1.1 draws a plotly figure at height = width * aspect.
        bare = {"displayModeBar": False}
        h["plot_query"] = gui.add_plotly(h["fig_query"], aspect=0.5, config=bare)
        h["plot_timings"] = gui.add_plotly(h["fig_timings"], aspect=0.32, config=bare)
        h["split_progress"] = gui.add_progress_bar(0.0, animated=True)
        h["split_status"] = gui.add_markdown("test split: waiting")
        h["plot_cdf"] = gui.add_plotly(h["fig_cdf"], aspect=0.6, config=bare)
        h["legend"] = gui.add_html(colors.legend_html(summary.extent))
    with gui.add_folder("Display", expand_by_default=False):
        for key, label, on in (("show_points", "SfM points", True), ("show_train", "train cameras", True),
                               ("show_tests", "test frustums", True), ("show_kps_3d", "3D keypoints (A)", True),
                               ("show_kps_3d_b", "3D keypoints (B)", False), ("show_rays", "rays (A)", False)):
            h[key] = gui.add_checkbox(label, on)
    with gui.add_folder("Rerun and export", expand_by_default=False):
        h["rerun_button"] = gui.add_button("Send to Rerun", icon=viser.Icon.SEND)
        h["export_name"] = gui.add_text("export folder", "export")
        h["export_button"] = gui.add_button("Export", icon=viser.Icon.DOWNLOAD)
        h["action_status"] = gui.add_markdown(f"exports go under `{export_root}`")
    return ViewerGui(**h)
