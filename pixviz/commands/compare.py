"""``pixviz compare SCENE CKPT [--sets ...] [--json]``: the paper's comparisons on one scene, one table."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pixviz.commands.options import add_localization_args, localization_config

HELP = "compare selection strategies on one scene"


def register(sub: argparse._SubParsersAction) -> None:
    from pixviz.runs.comparison import DEFAULT_SETS

    p = sub.add_parser("compare", help=HELP, description=__doc__)
    p.add_argument("scene", type=Path)
    p.add_argument("ckpt", type=Path)
    p.add_argument("--sets", default=None, help=f"comma-separated strategies (default: {DEFAULT_SETS})")
    p.add_argument("--out", type=Path, default=None, help="also write each strategy's results folder here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_localization_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.core.strategies import STRATEGIES
    from pixviz.runs import comparison
    from pixviz.util.errors import PixvizError

    sets = [s.strip() for s in args.sets.split(",") if s.strip()] if args.sets else None
    unknown = [s for s in sets or [] if s not in STRATEGIES]
    if unknown or sets == []:
        raise PixvizError(f"unknown strategy {unknown[0] if unknown else '(none)'}; choose from {', '.join(STRATEGIES)}")
    result = comparison.main(localization_config(args), args.scene, args.ckpt, sets=sets, out=args.out)
    print(json.dumps(result, indent=2) if args.json else comparison.format_table(result))
    return 0
