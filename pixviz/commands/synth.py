"""``pixviz synth OUT [--preset tiny|default] [--seed N] [--overwrite]``: generate the embedded synthetic scene.

Renders a procedural outdoor landmark (buildings around a square, sky, trees, pedestrians and cars) with GT poses,
depth and semantic class maps, then maps it with pycolmap (as ``pixviz map`` does). OUT must be empty or absent;
``--overwrite`` replaces it, and only once the new scene is completely written.

The options below --overwrite change single settings of the chosen preset (the defaults shown are the default
preset's).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.util.cliargs import add_dataclass_args, dataclass_from_args

HELP = "generate the embedded synthetic scene (rendered, then mapped)"


def register(sub: argparse._SubParsersAction) -> None:
    from pixviz.synth.config import PRESETS, SynthConfig

    p = sub.add_parser("synth", help=HELP,
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path, help="output scene folder (absent or empty, unless --overwrite)")
    p.add_argument("--preset", choices=list(PRESETS), default="default",
                   help="named configuration: tiny (40+12 images, 320x240) or default (300+100, 640x480)")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists (after the new one is done)")
    add_dataclass_args(p, SynthConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.synth import generate
    from pixviz.synth.config import PRESETS

    conf = dataclass_from_args(PRESETS[args.preset], args)
    out = generate.main(conf, args.out, overwrite=args.overwrite)
    print(f"synth: scene written to {out}")
    return 0
