"""``pixviz bench [--json]``: PnP, network and localization timings, side by side in one run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "measure the performance figures in one run"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help=HELP, description=__doc__)
    p.add_argument("--scene", type=Path, default=None, help="scene for the localization figures")
    p.add_argument("--ckpt", type=Path, default=None, help="checkpoint for the localization figures")
    p.add_argument("--device", default="auto")
    p.add_argument("--repeats", type=int, default=20, help="repetitions per PnP case (default: 20)")
    p.add_argument("--max-queries", type=int, default=20, help="test images for the localization figures")
    p.add_argument("--networks", default=None,
                   help="comma-separated network configs for the forward times (default: all)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.runs import benchmark
    from pixviz.util.errors import PixvizError

    if (args.scene is None) != (args.ckpt is None):
        raise PixvizError("give both --scene and --ckpt, or neither")
    if args.repeats < 1 or args.max_queries < 1:
        raise PixvizError("--repeats and --max-queries must be at least 1")
    networks = None
    if args.networks is not None:
        from pixviz.core.network import CONFIGS

        networks = [n.strip() for n in args.networks.split(",") if n.strip()]
        unknown = [n for n in networks if n not in CONFIGS]
        if unknown or not networks:
            raise PixvizError(f"unknown network config {unknown[0] if unknown else '(none)'}; "
                              f"choose from {', '.join(CONFIGS)}")
    b = benchmark.main(scene=args.scene, ckpt=args.ckpt, device=args.device, repeats=args.repeats,
                       max_queries=args.max_queries, networks=networks)
    print(json.dumps(b, indent=2) if args.json else benchmark.format_report(b))
    return 0
