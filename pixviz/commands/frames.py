"""``pixviz frames VIDEO --out SCENE [--fps F | --every N] [--max-frames M]``: a video's frames as a scene's images,
blurred frames skipped; then ``pixviz map SCENE --sfm incremental --matcher sequential``."""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.util.cliargs import add_dataclass_args, dataclass_from_args

HELP = "frames from a video into SCENE/images (blurred ones skipped)"


def register(sub: argparse._SubParsersAction) -> None:
    from pixviz.data.video import FramesConfig

    p = sub.add_parser("frames", help=HELP,
                       description=__doc__)
    p.add_argument("video", type=Path)
    p.add_argument("--out", type=Path, required=True, help="scene folder (its images/ must be absent or empty)")
    add_dataclass_args(p, FramesConfig)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pixviz.data import video

    video.main(dataclass_from_args(video.FramesConfig(), args), args.video, args.out)
    return 0
