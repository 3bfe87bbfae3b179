"""The ``pixviz`` command line: one sub-command per module in :mod:`pixviz.commands`.

User errors (:class:`PixvizError`) print one line and exit with code 2; no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from pixviz import __version__
from pixviz.util import stopwatch  # noqa: F401  (first: its STARTED is when the command started)
from pixviz.util.errors import PixvizError

# Sub-command name -> module in pixviz.commands exposing `register(subparsers)`; order is the --help order.
COMMANDS = ["synth", "frames", "map", "info", "train", "localize", "eval", "compare", "record", "view", "bench", "demo"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pixviz", description="PixSelect relocalization and its visual debugger.")
    parser.add_argument("--version", action="version", version=f"pixviz {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(f"pixviz.commands.{name}").register(sub)
    return parser




def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except PixvizError as e:
        print(f"pixviz {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pixviz {args.command}: interrupted", file=sys.stderr)
        return 130
