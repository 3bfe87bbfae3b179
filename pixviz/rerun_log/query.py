"""Per-query logging on the ``query`` timeline: image, heatmap, keypoints, 3D points, GT and estimated cameras,
scalars, and a visible failure.

:func:`log_query` is also the viewer's "send to Rerun": it logs one :class:`~pixviz.core.localizer.QueryResult`
(and optionally its network :class:`~pixviz.core.localizer.Prediction`) at one step of the timeline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pixviz.core import strategies
from pixviz.rerun_log.common import (
    GREEN,
    QUERY_TIMELINE,
    RED,
    SLOT_COLORS,
    SLOT_LINE_COLORS,
    YELLOW,
    camera_transform,
    fmt,
    heatmap_at_image_size,
    jpeg,
    keypoint_colors,
    overlay,
    pinhole,
)

# Scalars logged per slot: entity path under /metrics -> (series name, how to read it from a result).
ERROR_SERIES = {"t_err": "t error", "r_err_deg": "R error (deg)"}
COUNT_SERIES = {"keypoints": "keypoints", "inliers": "inliers"}
TIMING_SERIES = ("network", "select", "pnp", "total")


def slot_label(result) -> str:
    """A short description of the settings a result was made with, e.g. ``pixselect T=0.5 nms=1 K=400 / opencv``."""
    return f"{strategies.label(result.select)} / {result.pnp.backend}"


@dataclass
class QueryLogger:
    """Logs queries into one recording, remembering what the overview needs.

    Args:
        rec: The recording stream.
        scene: The scene (cameras and GT poses).
        frustum: Image-plane distance of the query frustums (scene units); see :class:`SceneLog`.
        extent: Scene extent, for relative errors in the text panel.
        labels: Slot -> a label for the plots (defaults to the strategy's name).
        jpeg_quality: Quality of the logged images.
        log_heatmap: Also log the colour-mapped heatmap and its overlay (needs the prediction).
    """

    rec: object
    scene: object
    frustum: float = 0.1
    extent: float = 1.0
    labels: dict[str, str] = field(default_factory=dict)
    jpeg_quality: int = 85
    log_heatmap: bool = True
    _series_done: set = field(default_factory=set, repr=False)
    summary: dict[str, list] = field(default_factory=dict, repr=False)

    # --- one step ---------------------------------------------------------------------------------------------
    def log(self, index: int, results: dict, pred=None, *, rgb=None) -> None:
        """Log one query at ``index`` on the timeline.

        Args:
            index: Position on the ``query`` timeline.
            results: Slot (``"A"``, ``"B"``) -> :class:`QueryResult` of the same image.
            pred: The network outputs the results came from (for the heatmap); optional.
            rgb: The image (read from the scene when omitted).
        """
        import rerun as rr  # lazy: rerun costs 691 ms at import (measured)

        first = next(iter(results.values()))
        name = first.name
        self.rec.set_time(QUERY_TIMELINE, sequence=int(index))
        self.log_frame(name, pred, rgb=rgb, gt_pose=first.gt_pose)
        for slot, res in results.items():
            self.log_result(slot, res)
        failed = [self.labels.get(s, s) for s, r in results.items() if not r.ok]
        if failed and first.gt_pose is not None:  # the name turns red in 3D
            label = f"{name}: FAILED ({', '.join(failed)})"
            self.rec.log("world/query/label", rr.Points3D([first.gt_pose.center], labels=[label], colors=[RED],
                                                          radii=rr.Radius.ui_points(6.0), show_labels=True))
        self.rec.log("query/info", rr.TextDocument(self._info_markdown(index, results),
                                                   media_type=rr.MediaType.MARKDOWN))

    def log_frame(self, name: str, pred=None, *, rgb=None, gt_pose=None) -> None:
        """The query's GT camera with its image, heatmap and overlay, and its name in 3D."""
        import rerun as rr  # lazy: rerun costs 552 ms at import (measured)

        cam = self.scene.camera(name)
        pose = gt_pose if gt_pose is not None else self.scene.pose(name)
        rgb = self.scene.load_rgb(name) if rgb is None else rgb
        self.rec.log("world/query/gt", camera_transform(pose))
        self.rec.log("world/query/gt", pinhole(cam, color=GREEN, plane_distance=self.frustum))
        self.rec.log("world/query/gt/image", jpeg(rgb, self.jpeg_quality, draw_order=0.0))
        if pred is not None and self.log_heatmap:
            heat = heatmap_at_image_size(pred.heatmap_hw, rgb.shape[1], rgb.shape[0])
            self.rec.log("world/query/gt/heatmap", jpeg(heat, self.jpeg_quality, draw_order=1.0))
            self.rec.log("world/query/gt/overlay", jpeg(overlay(rgb, heat), self.jpeg_quality, draw_order=2.0))
        else:  # no network output for this query (e.g. SIFT): don't leave the previous query's heatmap up
            self.rec.log("world/query/gt/heatmap", rr.Clear(recursive=False))
            self.rec.log("world/query/gt/overlay", rr.Clear(recursive=False))
        self.rec.log("world/query/label", rr.Points3D([pose.center], labels=[name], colors=[GREEN],
                                                      radii=rr.Radius.ui_points(4.0), show_labels=True))

    def log_result(self, slot: str, res) -> None:
        """One slot's estimate: keypoints, 3D points, estimated camera, error line, scalars, status."""
        import rerun as rr  # lazy: rerun costs 700 ms at import (measured)

        rec = self.rec
        self._series(slot, res)
        n = res.n_keypoints
        mask = np.asarray(res.inlier_mask_N, dtype=bool)
        if len(mask) != n:  # a failure before PnP: nothing is an inlier
            mask = np.zeros(n, dtype=bool)
        colors = keypoint_colors(mask)
        scores = np.asarray(res.scores_N, dtype=np.float64).reshape(-1)
        extras = rr.AnyValues(score=scores, inlier=mask)
        rec.log(f"world/query/gt/{slot}/keypoints",
                rr.Points2D(np.asarray(res.uv_N2, dtype=np.float64).reshape(-1, 2), colors=colors,
                            radii=rr.Radius.ui_points(3.0), draw_order=10.0), extras)
        rec.log(f"world/query/{slot}/points",
                rr.Points3D(np.asarray(res.xyz_N3, dtype=np.float64).reshape(-1, 3), colors=colors,
                            radii=rr.Radius.ui_points(2.5)), extras)

        cam = self.scene.camera(res.name)
        if res.ok and res.pose is not None and res.pose.is_finite():
            rec.log(f"world/query/{slot}/est", camera_transform(res.pose))
            rec.log(f"world/query/{slot}/est",
                    pinhole(cam, color=SLOT_COLORS.get(slot, RED), plane_distance=self.frustum))
            if res.gt_pose is not None:
                rec.log(f"world/query/{slot}/error",
                        rr.LineStrips3D([[res.gt_pose.center, res.pose.center]], colors=[YELLOW],
                                        radii=rr.Radius.ui_points(1.5)))
            else:
                rec.log(f"world/query/{slot}/error", rr.Clear(recursive=False))
            rec.log(f"world/query/gt/{slot}/status", rr.Clear(recursive=False))
        else:
            reason = res.status.removeprefix("failed: ")
            rec.log(f"world/query/{slot}/est", rr.Clear(recursive=False))  # one entity: a flat clear hides it
            rec.log(f"world/query/{slot}/error", rr.Clear(recursive=False))
            rec.log(f"world/query/gt/{slot}/status",
                    rr.Boxes2D(mins=[[2, 2]], sizes=[[cam.width - 4, cam.height - 4]], colors=[RED],
                               labels=[f"{self.labels.get(slot, slot)}: FAILED ({reason})"],
                               show_labels=True,
                               radii=rr.Radius.ui_points(3.0), draw_order=20.0))

        # scalars
        if res.ok and np.isfinite(res.t_err):
            rec.log(f"metrics/t_err/{slot}", rr.Scalars(float(res.t_err)))
            rec.log(f"metrics/r_err_deg/{slot}", rr.Scalars(float(res.r_err_deg)))
        if not res.ok:
            rec.log(f"metrics/t_err/{slot}_failed", rr.Scalars(0.0))
            rec.log(f"metrics/r_err_deg/{slot}_failed", rr.Scalars(0.0))
        rec.log(f"metrics/count/{slot}/keypoints", rr.Scalars(float(n)))
        rec.log(f"metrics/count/{slot}/inliers", rr.Scalars(float(mask.sum())))
        rec.log(f"metrics/inlier_ratio/{slot}", rr.Scalars(float(mask.sum() / n) if n else 0.0))
        for k in TIMING_SERIES:
            if k in res.timings:
                rec.log(f"metrics/ms/{slot}/{k}", rr.Scalars(float(res.timings[k])))
        level = rr.TextLogLevel.INFO if res.ok else rr.TextLogLevel.ERROR
        rec.log("log", rr.TextLog(f"{res.name} [{self.labels.get(slot, slot)}] {res.status}: t={fmt(res.t_err)} "
                                  f"R={fmt(res.r_err_deg)} deg, {n} kps, {int(mask.sum())} inliers", level=level))
        self.summary.setdefault(slot, []).append(res)

    # --- static parts -----------------------------------------------------------------------------------------
    def _series(self, slot: str, res) -> None:
        """Static series styles (names, colours) for a slot's scalars, once."""
        import rerun as rr  # lazy: rerun costs 793 ms at import (measured)

        if slot in self._series_done:
            return
        self._series_done.add(slot)
        label = self.labels.setdefault(slot, res.select.strategy)
        color = SLOT_LINE_COLORS.get(slot, (200, 200, 200))
        for key, title in ERROR_SERIES.items():
            self.rec.log(f"metrics/{key}/{slot}", rr.SeriesLines(colors=[color], names=[f"{title} [{label}]"]),
                         static=True)
            self.rec.log(f"metrics/{key}/{slot}_failed",
                         rr.SeriesPoints(colors=[RED], names=[f"failed [{label}]"], markers=["cross"],
                                         marker_sizes=[6.0]), static=True)
        shade = {"keypoints": color, "inliers": tuple(int(0.55 * c) for c in color)}
        for key, title in COUNT_SERIES.items():
            self.rec.log(f"metrics/count/{slot}/{key}",
                         rr.SeriesLines(colors=[shade[key]], names=[f"{title} [{label}]"]), static=True)
        self.rec.log(f"metrics/inlier_ratio/{slot}", rr.SeriesLines(colors=[color], names=[f"inlier ratio [{label}]"]),
                     static=True)
        for k in TIMING_SERIES:
            self.rec.log(f"metrics/ms/{slot}/{k}", rr.SeriesLines(names=[f"{k} ms [{label}]"]), static=True)

    def _info_markdown(self, index: int, results: dict) -> str:
        first = next(iter(results.values()))
        lines = [f"### {first.name}", f"query #{index}", ""]
        for slot, r in results.items():
            head = "ok" if r.ok else f"**FAILED** ({r.status})"
            finite = r.ok and np.isfinite(r.t_err) and self.extent
            rel = f" ({100 * r.t_err / self.extent:.2f}% of extent)" if finite else ""
            lines += [f"**{slot}: {self.labels.get(slot, slot)}**: {head}  ",
                      f"{slot_label(r)}  ",
                      f"t error {fmt(r.t_err)}{rel}, R error {fmt(r.r_err_deg)} deg  ",
                      f"{r.n_keypoints} keypoints, {r.n_inliers} inliers ({100 * r.inlier_ratio:.0f}%)  ",
                      "ms: " + ", ".join(f"{k} {v:.1f}" for k, v in r.timings.items()) + "  "]
            d = r.diagnostics or {}
            extra = [f"{k} {fmt(d[k])}" for k in ("median_3d_err", "median_3d_err_inliers", "share_unreliable",
                                                 "share_dark") if k in d]
            if extra:
                lines.append("diagnostics: " + ", ".join(extra) + "  ")
            lines.append("")
        return "\n".join(lines)

    def log_summary(self) -> None:
        """All queries at once (static), for the overview: GT centres, estimated centres, error lines."""
        import rerun as rr  # lazy: rerun costs 718 ms at import (measured)

        for slot, results in self.summary.items():
            gt = [r for r in results if r.gt_pose is not None]
            if slot == next(iter(self.summary)) and gt:
                self.rec.log("world/summary/gt", rr.Points3D([r.gt_pose.center for r in gt], colors=[GREEN],
                                                             radii=rr.Radius.ui_points(3.0),
                                                             labels=[r.name for r in gt], show_labels=False),
                             static=True)
            ok = [r for r in results if r.ok and r.pose is not None and r.pose.is_finite()]
            color = SLOT_COLORS.get(slot, RED)
            if ok:
                self.rec.log(f"world/summary/{slot}/est",
                             rr.Points3D([r.pose.center for r in ok], colors=[color], radii=rr.Radius.ui_points(3.0),
                                         labels=[f"{r.name} t={fmt(r.t_err)}" for r in ok], show_labels=False),
                             static=True)
                pairs = [[r.gt_pose.center, r.pose.center] for r in ok if r.gt_pose is not None]
                if pairs:
                    self.rec.log(f"world/summary/{slot}/error", rr.LineStrips3D(pairs, colors=[YELLOW],
                                                                                radii=rr.Radius.ui_points(1.0)),
                                 static=True)
            failed = [r for r in results if not r.ok and r.gt_pose is not None]
            if failed:
                self.rec.log(f"world/summary/{slot}/failed",
                             rr.Points3D([r.gt_pose.center for r in failed], colors=[RED],
                                         radii=rr.Radius.ui_points(6.0),
                                         labels=[f"{r.name}: {r.status}" for r in failed],
                                         show_labels=True), static=True)


def log_query(rec, scene, index: int, result, pred=None, *, slot: str = "A", frustum: float | None = None,
              rgb=None) -> None:
    """Log one result at ``index`` on the ``query`` timeline (a one-off :class:`QueryLogger`)."""
    ql = QueryLogger(rec, scene, frustum=frustum if frustum is not None else 0.05 * (scene.extent() or 1.0),
                     extent=scene.extent() or 1.0)
    ql.log(index, {slot: result}, pred, rgb=rgb)
