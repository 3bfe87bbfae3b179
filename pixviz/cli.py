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


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser, with the arguments of the command in ``argv`` only; the others are listed by their ``HELP``.

    A command's arguments need its settings' defaults, and those modules import what the command needs (torch for
    localize, pycolmap for map): building all twelve took 3.9 s before any command ran, for `pixviz --help` or a
    one-line error too. Built lazily, `pixviz --help` takes 0.2 s."""
    parser = argparse.ArgumentParser(prog="pixviz", description="PixSelect relocalization and its visual debugger.")
    parser.add_argument("--version", action="version", version=f"pixviz {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    chosen = _chosen_command(sys.argv[1:] if argv is None else argv)
    for name in COMMANDS:
        module = importlib.import_module(f"pixviz.commands.{name}")
        if name == chosen:
            module.register(sub)
        else:
            sub.add_parser(name, help=module.HELP)
    return parser


def _chosen_command(argv: list[str]) -> str | None:
    """The command named in ``argv`` (after the global options), if any."""
    for token in argv:
        if not token.startswith("-"):
            return token if token in COMMANDS else None
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(argv)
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
