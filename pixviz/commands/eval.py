"""``pixviz eval RESULTS [--json]``: median errors, recalls, keypoints, inlier ratio, timings."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "evaluate a results folder"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help=HELP, description=__doc__)
    p.add_argument("results", type=Path, help="results folder (or its results.jsonl)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.runs import metrics

    s = metrics.main(args.results)
    print(json.dumps(s, indent=2) if args.json else metrics.format_summary(s))
    return 0
