"""``pixviz map SCENE``: build the sparse SfM model of posed images with pycolmap."""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.util.cliargs import add_dataclass_args, dataclass_from_args


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help="build the sparse SfM model of posed images (pycolmap)",
                       description=__doc__)
    p.add_argument("scene", type=Path, help="scene folder")
    p.add_argument("--out", type=Path, default=None,
                   help="write the mapped scene to this folder (images linked) instead of into SCENE")
    from pixviz.data.sfm import MapConfig

    add_dataclass_args(p, MapConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.data import sfm

    conf = dataclass_from_args(sfm.MapConfig(), args)
    sfm.main(conf, args.scene, out_dir=args.out)
    return 0
