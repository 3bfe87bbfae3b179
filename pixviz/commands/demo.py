"""``pixviz demo``: the embedded default end to end: synth, map, train or load, localize, record, view."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "the embedded default end to end"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help=HELP, description=__doc__)
    p.add_argument("--preset", choices=["default", "tiny"], default="default",
                   help="synthetic scene preset (default: default; tiny is for a quick look)")
    p.add_argument("--no-serve", action="store_true", help="do everything but start the viewer")
    p.add_argument("--retrain", action="store_true", help="train a new checkpoint even if one exists")
    p.add_argument("--host", default="127.0.0.1", help="viewer address (default: 127.0.0.1, this machine only)")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--device", default="auto")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.data.scene import load_scene
    from pixviz.runs import comparison, defaults, metrics
    from pixviz.runs.localize_split import LocalizeConfig, localize_all, open_localizer, result_rows
    from pixviz.runs.results import write_results
    from pixviz.util.stopwatch import Stopwatch

    clock, scene_clock = Stopwatch(), Stopwatch()
    with clock.stage("scene"):
        scene_dir = defaults.ensure_scene(args.preset, clock=scene_clock)
    with clock.stage("checkpoint"):
        ckpt = defaults.ensure_checkpoint(scene_dir, args.preset, retrain=args.retrain)
    runs = defaults.home() / "runs" / f"demo-{args.preset}"
    conf = LocalizeConfig(device=args.device)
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
        rrd = _record(scene, loc, ckpt, runs / "run.rrd", conf)
    print(f"demo: scene {scene_dir}\ndemo: checkpoint {ckpt}\ndemo: results {runs / 'results'}")
    print(f"demo: Rerun recording {rrd} (open it with: .venv/bin/rerun {rrd})")
    if args.no_serve:
        print(f"demo: done after {_took(clock, scene_clock)}")
        return 0
    from pixviz.commands.view import open_app, serve_app

    with clock.stage("viewer"):
        app = open_app(scene_dir, ckpt, host=args.host, port=args.port, device=args.device)
    print(f"demo: the viewer is up after {_took(clock, scene_clock)}")
    return serve_app(app, rrd=rrd)


def _took(clock, scene_clock) -> str:
    """``5 min 2 s: scene 3 min 10 s (render 96 s, SIFT 58 s, ...), checkpoint 2.7 s, ...``: the wall time since
    pixviz was imported, and where it went."""
    import time

    from pixviz.util.stopwatch import STARTED, format_seconds

    parts = [f"{name} {format_seconds(s)}" + (f" ({scene_clock.format()})" if name == "scene" and scene_clock.seconds
                                               else "") for name, s in clock.seconds.items()]
    return f"{format_seconds(time.perf_counter() - STARTED)}: " + ", ".join(parts)


def _record(scene, loc, ckpt: Path, out: Path, conf) -> Path:
    from pixviz.core.checkpoint import read_checkpoint
    from pixviz.core.strategies import default_comparison
    from pixviz.rerun_log.recording import record_run

    record_run(out, scene, loc, scene.test_names, conf.select, conf.pnp,
               compare_with=default_comparison(conf.select.strategy),
               layout="inspect", history=read_checkpoint(ckpt).get("history", []),
               run_info=f"### pixviz demo\nscene **{scene.root}**, checkpoint **{ckpt}**")
    return out
