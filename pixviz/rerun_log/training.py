"""Training in Rerun: loss curves per term and stage, and a fixed probe image's heatmap and scene-coordinate
error over the iterations (timeline ``iteration``).

:func:`training_logger` returns the trainer's ``on_step(iteration, stage, losses, model)`` callback;
:func:`training_hook` is what ``pixviz train --rerun`` calls (from :func:`pixviz.train.loop.main`): it records
to ``CKPT.rrd`` beside the checkpoint, with the ``training`` layout, and also streams to a running viewer when
``PIXVIZ_RERUN_URL`` holds its gRPC address (``rerun+http://127.0.0.1:9876/proxy``).
:func:`log_history` logs a checkpoint's saved curve (what ``pixviz record`` adds to a localization recording).
"""

from __future__ import annotations

import atexit
import logging
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from pixviz.data.geometry import unproject
from pixviz.rerun_log.blueprints import training_layout
from pixviz.rerun_log.common import APP_ID, TRAIN_TIMELINE, colormap, jpeg

_logger = logging.getLogger(__name__)

STAGE_COLORS = {"3d": (80, 160, 255), "joint": (255, 140, 40)}
NOT_LOSSES = ("lr", "it_s", "iteration", "stage")
ERR_LOG_RANGE = (-3.0, -0.5)  # log10 of the scene-coordinate error as a fraction of the extent


@dataclass
class Probe:
    """A fixed image whose network outputs are logged every few iterations.

    Attributes:
        name: Image name.
        rgb: The image.
        camera, pose: Its calibration and GT pose (world-to-camera).
        depth: GT depth (synthetic scenes), for a dense scene-coordinate error.
        obs_uv, obs_xyz: Its SfM observations, for a sparse error where there is no depth.
        extent: The scene extent: the error image's colours are ``log10(error / extent)`` from
            :data:`ERR_LOG_RANGE` (0.1% to 30% of the extent), so that early and late iterations both read.
    """

    name: str
    rgb: np.ndarray
    camera: object
    pose: object
    depth: np.ndarray | None = None
    obs_uv: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    obs_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    extent: float = 1.0

    @classmethod
    def from_scene(cls, scene, name: str | None = None) -> Probe:
        """The first test image with GT (depth or SfM observations), else the first train image."""
        if name is None:
            for cand in [*scene.test_names, *scene.train_names]:
                if scene.has_depth or len(scene.observations(cand)[0]):
                    name = cand
                    break
            else:
                name = (scene.test_names or scene.train_names)[0]
        uv, xyz, _ = scene.observations(name)
        return cls(name=name, rgb=scene.load_rgb(name), camera=scene.camera(name), pose=scene.pose(name),
                   depth=scene.depth(name) if scene.has_depth else None, obs_uv=uv, obs_xyz=xyz,
                   extent=scene.extent() or 1.0)

    def coord_error(self, pred) -> np.ndarray:
        """Per output cell ``|predicted - GT|`` scene coordinate (NaN where GT is unknown)."""
        h, w = pred.heatmap_hw.shape
        coords = pred.coords_hw3.reshape(-1, 3).astype(np.float64)
        if self.depth is not None:
            uv = pred.uv_hw2.reshape(-1, 2)
            H, W = self.depth.shape
            cols = np.clip(np.floor(uv[:, 0]).astype(int), 0, W - 1)
            rows = np.clip(np.floor(uv[:, 1]).astype(int), 0, H - 1)
            d = self.depth[rows, cols].astype(np.float64)
            err = np.full(h * w, np.nan)
            ok = np.isfinite(d) & (d > 0)
            if ok.any():
                gt = unproject(self.camera, self.pose, uv[ok], d[ok])
                err[ok] = np.linalg.norm(coords[ok] - gt, axis=1)
            return err.reshape(h, w)
        # sparse: the mean error of the observations falling into each cell
        err_sum, count = np.zeros(h * w), np.zeros(h * w)
        if len(self.obs_uv):
            grid = pred.uv_hw2
            x0, y0 = grid[0, 0]
            dx = (grid[0, 1, 0] - x0) if w > 1 else 2 * x0
            dy = (grid[1, 0, 1] - y0) if h > 1 else 2 * y0
            cols = np.clip(np.round((self.obs_uv[:, 0] - x0) / dx).astype(int), 0, w - 1)
            rows = np.clip(np.round((self.obs_uv[:, 1] - y0) / dy).astype(int), 0, h - 1)
            cell = rows * w + cols
            e = np.linalg.norm(coords[cell] - self.obs_xyz, axis=1)
            np.add.at(err_sum, cell, e)
            np.add.at(count, cell, 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(count > 0, err_sum / np.maximum(count, 1), np.nan).reshape(h, w)


class TrainingLogger:
    """The ``on_step`` callback: losses every ``every`` iterations, the probe every ``probe_every``.

    Args:
        rec: The recording stream.
        probe: The probe image (None: no probe).
        every: Log the losses every this many iterations.
        probe_every: Run and log the probe every this many iterations (and at the first call).
    """

    def __init__(self, rec, probe: Probe | None = None, *, every: int = 1, probe_every: int = 100) -> None:
        import rerun as rr  # lazy: rerun costs 678 ms at import (measured)

        self.rec = rec
        self.probe = probe
        self.every = max(1, int(every))
        self.probe_every = max(1, int(probe_every))
        self._series: set[str] = set()
        self._calls = 0
        self.last_probe: dict[str, float] = {}
        if probe is not None:
            rec.log("train/probe/image", jpeg(probe.rgb), static=True)
            if len(probe.obs_uv):
                rec.log("train/probe/image/sfm", rr.Points2D(probe.obs_uv, colors=[(60, 220, 255)],
                                                             radii=rr.Radius.ui_points(1.5)), static=True)
            rec.log("train/probe/metrics/median", rr.SeriesLines(names=["median coord error"], colors=[(255, 80, 80)]),
                    static=True)
            rec.log("train/probe/metrics/p90", rr.SeriesLines(names=["90th pct coord error"], colors=[(200, 120, 255)]),
                    static=True)
            gt = "GT depth (dense)" if probe.depth is not None else f"{len(probe.obs_uv)} SfM observations (sparse)"
            rec.log("train/info", rr.TextDocument(
                f"### training\nprobe image: **{probe.name}**  \nscene-coordinate error against {gt}; colours on a "
                f"log scale from 0.1% (dark) to 30% (bright) of the scene extent ({probe.extent:.3g}), "
                f"black: no GT.  \n"
                f"heatmap: 0 (dark) to 1 (bright).", media_type=rr.MediaType.MARKDOWN), static=True)

    def __call__(self, iteration: int, stage: str, losses: dict, model=None) -> None:
        import rerun as rr  # lazy: rerun costs 648 ms at import (measured)

        first = self._calls == 0
        self._calls += 1
        do_losses = iteration % self.every == 0 or first
        do_probe = self.probe is not None and model is not None and (iteration % self.probe_every == 0 or first)
        if not (do_losses or do_probe):
            return
        rec = self.rec
        rec.set_time(TRAIN_TIMELINE, sequence=int(iteration))
        if do_losses:
            for key, value in losses.items():
                if value is None or not np.isfinite(float(value)):
                    continue
                path = f"train/other/{key}" if key in NOT_LOSSES else f"train/loss/{key}/{stage}"
                if path not in self._series:
                    self._series.add(path)
                    name = key if key in NOT_LOSSES else f"{key} [{stage}]"
                    color = STAGE_COLORS.get(stage, (200, 200, 200))
                    rec.log(path, rr.SeriesLines(names=[name], colors=[color]), static=True)
                rec.log(path, rr.Scalars(float(value)))
        if do_probe:
            self.log_probe(model)

    def log_probe(self, model) -> None:
        """Run the network on the probe image and log its heatmap and scene-coordinate error."""
        import rerun as rr  # lazy: rerun costs 690 ms at import (measured)

        from pixviz.core.inference import predict  # lazy: pixviz.core.inference costs 2.5 s at import (measured)

        pred = predict(model, self.probe.rgb)  # inference mode, on the model's device; leaves train mode alone
        self.rec.log("train/probe/heatmap", rr.Image(colormap(pred.heatmap_hw)))
        err = self.probe.coord_error(pred)
        with np.errstate(divide="ignore", invalid="ignore"):
            log_rel = np.log10(np.maximum(err, 1e-12) / self.probe.extent)
        self.rec.log("train/probe/coord_err", rr.Image(colormap(log_rel, vmin=ERR_LOG_RANGE[0], vmax=ERR_LOG_RANGE[1],
                                                                 cmap=cv2.COLORMAP_VIRIDIS)))
        finite = err[np.isfinite(err)]
        if len(finite):
            self.last_probe = {"median": float(np.median(finite)), "p90": float(np.percentile(finite, 90))}
            for k, v in self.last_probe.items():
                self.rec.log(f"train/probe/metrics/{k}", rr.Scalars(v))


def log_history(rec, history: list[dict]) -> int:
    """Log a checkpoint's training curve (``{iteration, stage, l_3d, ...}`` entries); returns the entries logged."""
    tl = TrainingLogger(rec)
    n = 0
    for entry in history or []:
        if "iteration" not in entry:
            continue
        losses = {k: v for k, v in entry.items() if k not in ("iteration", "stage") and isinstance(v, (int, float))}
        tl(int(entry["iteration"]), str(entry.get("stage", "")), losses)
        n += 1
    # The stream keeps its time: left set, every query logged next would also land at the last iteration.
    rec.disable_timeline(TRAIN_TIMELINE)
    return n


def training_logger(rec, scene=None, *, probe_name: str | None = None, every: int = 1,
                    probe_every: int = 100) -> TrainingLogger:
    """The ``on_step`` callback for :func:`pixviz.train.loop.main`, logging into ``rec``."""
    probe = Probe.from_scene(scene, probe_name) if scene is not None else None
    return TrainingLogger(rec, probe, every=every, probe_every=probe_every)


def training_hook(scene, training_set=None, out: str | Path | None = None, *, probe_every: int | None = None):
    """What ``pixviz train --rerun`` calls: record to ``OUT.rrd`` (beside the checkpoint) with the training
    layout, and stream to ``$PIXVIZ_RERUN_URL`` too when it is set."""
    import rerun as rr  # lazy: rerun costs 672 ms at import (measured)

    url = os.environ.get("PIXVIZ_RERUN_URL")
    # a few iterations a second: batch rows into chunks for seconds (each chunk carries ~1 KB of metadata)
    rec = rr.RecordingStream(APP_ID, batcher_config=rr.ChunkBatcherConfig(flush_tick=1.0 if url else 10.0,
                                                                          flush_num_bytes=4 * 1024 * 1024))
    sinks = []
    path = Path(out).with_suffix(".rrd") if out is not None else None
    if path is not None:
        sinks.append(rr.FileSink(str(path)))
    if url:
        sinks.append(rr.GrpcSink(url))
    if not sinks:
        raise ValueError("training_hook needs an output path or PIXVIZ_RERUN_URL")
    rec.set_sinks(*sinks, default_blueprint=training_layout())
    rec.send_recording_name(f"train {Path(scene.root).name}")
    every = probe_every or int(os.environ.get("PIXVIZ_RERUN_PROBE_EVERY", "100"))
    logger = training_logger(rec, scene, probe_every=every)
    logger.path = path
    atexit.register(rec.flush)
    print(f"pixviz train: --rerun: recording to {path}" + (f" and streaming to {url}" if url else ""),
          file=sys.stderr, flush=True)
    return logger
