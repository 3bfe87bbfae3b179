"""``pixviz map SCENE``: build the sparse SfM model of posed images with pycolmap; with ``--sfm``, of images with
no poses (structure from motion: the poses come from the reconstruction, the split after it)."""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.util.cliargs import add_dataclass_args, dataclass_from_args

HELP = "build the sparse SfM model (pycolmap): of posed images, or with --sfm of images without poses"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help=HELP, description=__doc__)
    p.add_argument("scene", type=Path, help="scene folder")
    p.add_argument("--out", type=Path, default=None,
                   help="write the mapped scene to this folder (images linked) instead of into SCENE; posed scenes "
                        "only (refused with --sfm, which writes into SCENE)")
    p.add_argument("--sfm", choices=["incremental", "global"], default=None,
                   help="no poses: map SCENE/images with pycolmap's incremental or global mapper, then split every "
                        "--test-every-th registered image off as a test image (a folder holding only images/ gets "
                        "incremental without the flag)")
    p.add_argument("--test-every", type=int, default=8, help="with --sfm: every N-th registered image is a test "
                                                             "image (default: 8)")
    from pixviz.data.sfm import MapConfig

    add_dataclass_args(p, MapConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.data import reconstruct, sfm
    from pixviz.util.errors import PixvizError

    conf = dataclass_from_args(sfm.MapConfig(), args)
    if args.sfm is None and reconstruct.images_only(args.scene):
        args.sfm = "incremental"
        print(f"map: {args.scene} has images and no poses: structure from motion (--sfm incremental)")
    if args.sfm is None:
        sfm.main(conf, args.scene, out_dir=args.out)
        return 0

    if conf.matcher == "poses":
        raise PixvizError("--matcher poses needs poses; with --sfm use exhaustive (photos) or sequential (frames)")
    if args.out is not None:
        raise PixvizError("--out is not supported with --sfm: the model, database and split are written into SCENE")
    reconstruct.main(reconstruct.SfmConfig(sfm=args.sfm, matcher=conf.matcher, overlap=conf.overlap,
                                           max_image_size=conf.max_image_size, max_num_features=conf.max_num_features,
                                           test_every=args.test_every, num_threads=conf.num_threads, seed=conf.seed),
                     args.scene)
    return 0
