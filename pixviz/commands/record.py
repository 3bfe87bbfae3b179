"""``pixviz record SCENE CKPT -o RUN.rrd``: localize a split and write a Rerun recording of the run.

The recording holds the static scene (SfM cloud, train cameras), one step of the ``query`` timeline per image
(image, heatmap, keypoints, predicted 3D points, GT and estimated cameras, errors, timings, failures) and the
checkpoint's training curve, with ``--layout`` as its default blueprint. ``--compare-with STRATEGY`` adds a second
selection strategy side by side (layout ``compare``). Open it with ``rerun RUN.rrd``, or ``--serve`` it to a
browser from a web viewer on 127.0.0.1.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.commands.options import add_localization_args, localization_config

HELP = "write a Rerun recording of a localization run"


def register(sub: argparse._SubParsersAction) -> None:
    from pixviz.core.strategies import STRATEGIES
    from pixviz.rerun_log.blueprints import LAYOUTS
    from pixviz.rerun_log.static_scene import DEFAULT_MAX_POINTS

    p = sub.add_parser("record", help=HELP, description=__doc__)
    p.add_argument("scene", type=Path)
    p.add_argument("ckpt", type=Path)
    p.add_argument("-o", "--out", type=Path, required=True, help="the .rrd file to write")
    p.add_argument("--layout", choices=LAYOUTS, default=None,
                   help="default blueprint (default: compare with --compare-with, else inspect)")
    p.add_argument("--compare-with", choices=STRATEGIES, default=None, metavar="STRATEGY",
                   help=f"a second selection strategy shown side by side ({', '.join(STRATEGIES)})")
    p.add_argument("--split", choices=["test", "train", "all"], default="test", help="which images (default: test)")
    p.add_argument("--limit", type=int, default=0, help="record at most this many images, evenly spread (0: all)")
    p.add_argument("--max-points", type=int, default=DEFAULT_MAX_POINTS,
                   help=f"cap on the SfM points in the recording (default: {DEFAULT_MAX_POINTS})")
    p.add_argument("--serve", action="store_true",
                   help="then serve the recording from a Rerun web viewer on 127.0.0.1 until Ctrl-C")
    p.add_argument("--rerun-port", type=int, default=0, help="gRPC port of the web viewer (default: a free one)")
    p.add_argument("--web-port", type=int, default=0, help="HTTP port of the web viewer page (default: a free one)")
    add_localization_args(p)
    p.set_defaults(func=run)


def pick(names: list[str], limit: int) -> list[str]:
    if limit <= 0 or limit >= len(names):
        return names
    step = len(names) / limit
    return [names[int(k * step)] for k in range(limit)]


def run(args: argparse.Namespace) -> int:
    from pixviz.core.checkpoint import read_checkpoint
    from pixviz.core.strategies import default_comparison
    from pixviz.data.scene import load_scene
    from pixviz.rerun_log.recording import record_run
    from pixviz.runs.localize_split import open_localizer
    from pixviz.util.errors import PixvizError

    if args.out.suffix != ".rrd":
        raise PixvizError("the output must be a .rrd file", path=args.out)
    if args.max_points < 0 or args.limit < 0:
        raise PixvizError("--max-points and --limit must be >= 0")
    layout = args.layout or ("compare" if args.compare_with else "inspect")
    conf = localization_config(args)
    compare_with = args.compare_with
    if layout == "compare" and not compare_with:
        compare_with = default_comparison(conf.select.strategy)
    scene = load_scene(args.scene)
    names = {"test": scene.test_names, "train": scene.train_names, "all": scene.names}[args.split]
    if not names:
        raise PixvizError(f"the scene has no {args.split} images", path=args.scene)
    names = pick(names, args.limit)
    loc = open_localizer(scene, args.ckpt, device=conf.device)
    history = read_checkpoint(args.ckpt).get("history", [])
    info = (f"### pixviz record\nscene **{scene.root}**, checkpoint **{args.ckpt}**  \n"
            f"{len(names)} {args.split} images; selection `{conf.select}`; PnP `{conf.pnp}`")
    stats = record_run(args.out, scene, loc, names, conf.select, conf.pnp, compare_with=compare_with, layout=layout,
                       max_points=args.max_points, history=history, run_info=info)
    ok = ", ".join(f"{slot}: {n}/{stats.n_queries} localized" for slot, n in stats.n_ok.items())
    print(f"record: {stats.n_queries} queries ({ok}), {stats.n_points} SfM points, layout {layout} -> "
          f"{args.out} ({stats.bytes / 1e6:.1f} MB)")
    if args.serve:
        from pixviz.rerun_log.serve import serve_until_interrupted

        serve_until_interrupted([args.out], grpc_port=args.rerun_port, web_port=args.web_port)
    return 0
