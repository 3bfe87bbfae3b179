"""``pixviz info SCENE [--json]``: images per split, cameras, 3D points, mean track length, scene extent."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "summarize a scene folder"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help=HELP, description=__doc__)
    p.add_argument("scene", type=Path, help="scene folder")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.runs import scene_info

    summary = scene_info.main(args.scene)
    print(json.dumps(summary, indent=2) if args.json else scene_info.format_table(summary))
    return 0
