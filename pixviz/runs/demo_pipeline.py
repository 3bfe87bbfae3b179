"""The demo's pipeline up to the viewer: the embedded scene (made once), its checkpoint (shipped or trained once),
the test split localized and evaluated, every strategy compared, and a Rerun recording of the run
(``pixviz demo`` then opens the viewer on it)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from pixviz.core.checkpoint import read_checkpoint
from pixviz.core.strategies import default_comparison
from pixviz.data.scene import load_scene
from pixviz.rerun_log.recording import record_run
from pixviz.runs import comparison, defaults, metrics
from pixviz.runs.localize_split import LocalizeConfig, localize_all, open_localizer, result_rows
from pixviz.runs.results import write_results
from pixviz.util.stopwatch import STARTED, Stopwatch, format_seconds


@dataclass
class DemoRun:
    """What the pipeline made, and where its time went."""

    scene_dir: Path
    ckpt: Path
    runs: Path
    rrd: Path
    clock: Stopwatch
    scene_clock: Stopwatch

    def took(self) -> str:
        """``5 min 2 s: scene 3 min 10 s (render 96 s, SIFT 58 s, ...), checkpoint 2.7 s, ...``: the wall time since
        pixviz was imported, and where it went."""
        parts = [f"{name} {format_seconds(s)}" + (f" ({self.scene_clock.format()})"
                                                  if name == "scene" and self.scene_clock.seconds else "")
                 for name, s in self.clock.seconds.items()]
        return f"{format_seconds(time.perf_counter() - STARTED)}: " + ", ".join(parts)


def main(preset: str, *, retrain: bool = False, device: str = "auto") -> DemoRun:
    """Run the pipeline for ``preset`` (``default`` or ``tiny``), printing the evaluation and the comparison."""
    clock, scene_clock = Stopwatch(), Stopwatch()
    with clock.stage("scene"):
        scene_dir = defaults.ensure_scene(preset, clock=scene_clock)
    with clock.stage("checkpoint"):
        ckpt = defaults.ensure_checkpoint(scene_dir, preset, retrain=retrain)
    runs = defaults.home() / "runs" / f"demo-{preset}"
    conf = LocalizeConfig(device=device)
    with clock.stage("localize"):
        scene = load_scene(scene_dir)
        loc = open_localizer(scene, ckpt, device=conf.device)  # one localizer: the network runs once per image
        results = localize_all(loc, scene.test_names, conf.select, conf.pnp)
        write_results(runs / "results", result_rows(results, scene))
    print(metrics.format_summary(metrics.main(runs / "results")))
    with clock.stage("compare"):
        table = comparison.run_compare(loc, conf, ckpt, out=runs / "compare")
    print(comparison.format_table(table))
    with clock.stage("record"):
        rrd = record_run(runs / "run.rrd", scene, loc, scene.test_names, conf.select, conf.pnp,
                         compare_with=default_comparison(conf.select.strategy), layout="inspect",
                         history=read_checkpoint(ckpt).get("history", []),
                         run_info=f"### pixviz demo\nscene **{scene.root}**, checkpoint **{ckpt}**").path
    print(f"demo: scene {scene_dir}\ndemo: checkpoint {ckpt}\ndemo: results {runs / 'results'}")
    print(f"demo: Rerun recording {rrd} (open it with: .venv/bin/rerun {rrd})")
    return DemoRun(scene_dir, ckpt, runs, Path(rrd), clock, scene_clock)
