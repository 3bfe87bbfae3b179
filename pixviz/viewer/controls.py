"""GUI controls for one set of live settings (strategy, threshold, NMS radius, max keypoints, PnP backend,
reprojection threshold, RANSAC iterations), read back as a :class:`~pixviz.viewer.compute.Settings`."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import viser

from pixviz.core.guided import AUTO_FACTOR
from pixviz.core.pnp import BACKENDS, OWN_THRESHOLD, PnPConfig
from pixviz.core.strategies import TABLE, default_comparison
from pixviz.viewer.compute import Settings

# The selection settings that have a control and that a strategy may or may not read (TABLE[...].reads).
_SELECTION_FIELDS = ("threshold", "nms", "max_kps", "guided_threshold", "guided_max_kps", "guided_radius",
                     "guided_ratio", "guided_candidates", "guided_extract", "guided_features", "xfeat_align",
                     "cell_align")



class SettingsControls:
    """The handles of one settings set; ``on_change`` (or one given to :meth:`on_update`) is called after any of
    them changes.

    Args:
        gui: ``server.gui`` (the controls go into the current container).
        initial: Initial values.
        strategies: The strategies offered (the localizer decides which can run).
        radius_max: The guided radius slider's end (scene units; the viewer gives a twentieth of the extent).
    """

    def __init__(self, gui: viser.GuiApi, initial: Settings, strategies: list[str],
                 on_change: Callable[[viser.GuiEvent | None], None] | None = None, *,
                 radius_max: float = 20.0) -> None:
        s, p = initial.select, initial.pnp
        self._base = initial
        strategy = s.strategy if s.strategy in strategies else strategies[0]
        self.strategy = gui.add_dropdown("strategy", strategies, initial_value=strategy,
                                         hint="; ".join(f"{k}: {TABLE[k].hint}" for k in strategies))
        self.threshold = gui.add_slider("threshold", 0.0, 1.0, 0.01, float(s.threshold),
                                        hint="pixselect: minimum heatmap score of a keypoint")
        self.nms = gui.add_slider("NMS radius", 0, 10, 1, int(s.nms), hint="non-maximum suppression radius (cells)")
        self.max_kps = gui.add_slider("max keypoints", 10, 5000, 10, int(min(max(s.max_kps, 10), 5000)),
                                      hint="K: at most this many keypoints (pixselect, high, low, random)")
        self.pnp = gui.add_dropdown("PnP backend", list(BACKENDS), initial_value=p.backend)
        self.reproj = gui.add_slider("reproj. threshold px", 0.0, 30.0, 0.5, float(p.reproj_threshold),
                                     hint=f"RANSAC inlier threshold (pixels; {OWN_THRESHOLD})")
        self.iterations = gui.add_number("RANSAC iterations", int(p.iterations), min=1, max=100000, step=1)
        self.guided_threshold = gui.add_slider("guided: heat >=", 0.0, 1.0, 0.01, float(s.guided_threshold),
                                               hint="guided: keep keypoints where the heatmap scores this much")
        self.guided_max_kps = gui.add_slider("guided: max keypoints", 10, 8000, 10,
                                             int(min(max(s.guided_max_kps, 10), 8000)),
                                             hint="guided: at most this many kept keypoints, best scores first")
        radius_max = max(float(radius_max), float(s.guided_radius), 1e-6)
        self.guided_radius = gui.add_slider("guided: radius", 0.0, radius_max, radius_max / 1000,
                                            float(s.guided_radius),
                                            hint="guided: map points within this distance (scene units) of the "
                                                 "predicted coordinate are a keypoint's candidates; 0: automatic "
                                                 f"({AUTO_FACTOR:g}x the prior's median error on the map's train images)")
        self.guided_ratio = gui.add_slider("guided: ratio", 0.5, 1.0, 0.01, float(s.guided_ratio),
                                           hint="guided: ratio test between the two nearest candidate points")
        self.guided_candidates = gui.add_slider("guided: candidates", 0, 512, 1,
                                                int(min(max(s.guided_candidates, 0), 512)),
                                                hint="guided: at most this many candidate points per keypoint, the "
                                                     "nearest to its predicted coordinate (0: all within the radius)")
        self.guided_extract = gui.add_dropdown("guided: extract", ("kept", "all"), initial_value=s.guided_extract,
                                               hint="guided: SIFT only where the heatmap keeps (faster), or "
                                                    "everywhere (the image then shows the dropped keypoints, grey)")
        self.guided_features = gui.add_dropdown("guided: features", ("sift", "xfeat"),
                                                initial_value=s.guided_features,
                                                hint="guided: SIFT's keypoints matched to the SIFT map, or XFeat's "
                                                     "matched to the scene's XFeat map (built on first use)")
        self.xfeat_align = gui.add_checkbox("xfeat: align", initial_value=bool(s.xfeat_align),
                                            hint="XFeat's matches moved onto their map points' nearest observations "
                                                 "(patches warped by a first pose), then PnP again")
        self.cell_align = gui.add_checkbox("cells: align", initial_value=bool(s.cell_align),
                                           hint="the cells that fit a first pose found in the nearest train views "
                                                "(patches warped by that pose), their points triangulated there, "
                                                "then PnP again")
        self.handles = [self.strategy, self.threshold, self.nms, self.max_kps, self.pnp, self.reproj, self.iterations,
                        self.guided_threshold, self.guided_max_kps, self.guided_radius, self.guided_ratio,
                        self.guided_candidates, self.guided_extract, self.guided_features, self.xfeat_align,
                        self.cell_align]
        if on_change is not None:
            self.on_update(on_change)
        self.strategy.on_update(lambda _e: self._enable())
        self._enable()

    def on_update(self, callback: Callable[[viser.GuiEvent | None], None]) -> None:
        """Call ``callback`` after any of the handles changes."""
        for h in self.handles:
            h.on_update(callback)

    def _by_field(self) -> dict[str, viser.GuiInputHandle]:
        """Setting field name -> the handle that sets it."""
        return {"strategy": self.strategy, "threshold": self.threshold, "nms": self.nms, "max_kps": self.max_kps,
                "pnp": self.pnp, "reproj_threshold": self.reproj, "iterations": self.iterations,
                "guided_threshold": self.guided_threshold, "guided_max_kps": self.guided_max_kps,
                "guided_radius": self.guided_radius, "guided_ratio": self.guided_ratio,
                "guided_candidates": self.guided_candidates, "guided_extract": self.guided_extract,
                "guided_features": self.guided_features, "xfeat_align": self.xfeat_align,
                "cell_align": self.cell_align}

    def _enable(self) -> None:
        reads = TABLE[self.strategy.value].reads
        for field_name, handle in self._by_field().items():
            if field_name in _SELECTION_FIELDS:
                handle.disabled = field_name not in reads

    def read(self) -> Settings:
        """The settings as the handles hold them now (unvalidated: bad values give a failed result)."""
        sel = dataclasses.replace(self._base.select, strategy=str(self.strategy.value),
                                  threshold=float(self.threshold.value), nms=int(self.nms.value),
                                  max_kps=int(self.max_kps.value),
                                  guided_threshold=float(self.guided_threshold.value),
                                  guided_max_kps=int(self.guided_max_kps.value),
                                  guided_radius=float(self.guided_radius.value),
                                  guided_ratio=float(self.guided_ratio.value),
                                  guided_candidates=int(self.guided_candidates.value),
                                  guided_extract=str(self.guided_extract.value),
                                  guided_features=str(self.guided_features.value),
                                  xfeat_align=bool(self.xfeat_align.value),
                                  cell_align=bool(self.cell_align.value))
        pnp = dataclasses.replace(self._base.pnp, backend=str(self.pnp.value), reproj_threshold=float(self.reproj.value),
                                  iterations=int(self.iterations.value))
        return Settings(sel, pnp)

    def set(self, **values) -> None:
        """Set handles by field name (``select``/``strategy``, ``threshold``, ``nms``, ``max_kps``, ``pnp``,
        ``reproj_threshold``, ``iterations``, ``guided_*``); each runs the callbacks like a change in the browser."""
        names = {"select": self.strategy, **self._by_field()}
        for k, v in values.items():
            if k not in names:
                raise KeyError(f"unknown setting {k!r}")
            names[k].value = v


def initial_settings(a: Settings | None, b: Settings | None, strategies: list[str]) -> tuple[Settings, Settings]:
    """Settings A (default ones; a strategy not offered becomes the first offered) and B (default:
    :func:`default_settings_b`)."""
    a = a or Settings()
    if a.select.strategy not in strategies:
        a = Settings(dataclasses.replace(a.select, strategy=strategies[0]), a.pnp)
    return a, b or default_settings_b(a, strategies)


def default_settings_b(a: Settings, strategies: list[str]) -> Settings:
    """The comparison set's start: :func:`~pixviz.core.strategies.default_comparison`, or another PnP backend when
    no other strategy is offered (sift only)."""
    other = default_comparison(a.select.strategy, strategies)
    if other is not None:
        return Settings(dataclasses.replace(a.select, strategy=other), a.pnp)
    return Settings(a.select, PnPConfig(backend="pycolmap", reproj_threshold=a.pnp.reproj_threshold))

