"""``pixviz localize SCENE CKPT --out RESULTS``: localize the test split and write poses.txt and results.jsonl."""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.commands.options import add_localization_args, localization_config

HELP = "localize the test split with a checkpoint"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("localize", help=HELP, description=__doc__)
    p.add_argument("scene", type=Path)
    p.add_argument("ckpt", type=Path)
    p.add_argument("--out", type=Path, required=True, help="results folder")
    add_localization_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.runs import localize_split

    localize_split.main(localization_config(args), args.scene, args.ckpt, args.out)
    return 0
