"""``pixviz demo``: the embedded default end to end: synth, map, train or load, localize, record, view."""

from __future__ import annotations

import argparse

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
    from pixviz.runs import demo_pipeline

    done = demo_pipeline.main(args.preset, retrain=args.retrain, device=args.device)
    if args.no_serve:
        print(f"demo: done after {done.took()}")
        return 0
    from pixviz.viewer.launch import open_app, serve_app

    with done.clock.stage("viewer"):
        app = open_app(done.scene_dir, done.ckpt, host=args.host, port=args.port, device=args.device)
    print(f"demo: the viewer is up after {done.took()}")
    return serve_app(app, rrd=done.rrd)
