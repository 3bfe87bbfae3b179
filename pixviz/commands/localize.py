"""``pixviz localize SCENE CKPT --out RESULTS``: localize the test split and write poses.txt and results.jsonl."""

from __future__ import annotations

import argparse
from pathlib import Path

from pixviz.util.cliargs import add_dataclass_args, dataclass_from_args

SELECT_OPTIONS = ["strategy", "threshold", "nms", "max_kps", "high_threshold", "low_score", "low_band", "dense_count",
                  "guided_threshold", "guided_max_kps", "guided_radius", "guided_ratio", "guided_candidates",
                  "guided_descriptors", "guided_extract", "sift_extractor", "guided_extractor", "sift_max_size", "sift_first_octave"]
PNP_OPTIONS = ["backend", "reproj_threshold", "iterations", "confidence", "refine"]


def add_localization_args(p: argparse.ArgumentParser) -> None:
    """The selection and PnP options shared by localize, compare, record and view."""
    from pixviz.core.pnp import PnPConfig
    from pixviz.core.selection import SelectConfig

    add_dataclass_args(p, SelectConfig, only=SELECT_OPTIONS)
    add_dataclass_args(p, PnPConfig, only=PNP_OPTIONS)
    p.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N (default: auto)")


def localization_config(args: argparse.Namespace):
    """The selection and PnP settings given on the command line, checked (a bad value is a one-line error)."""
    from pixviz.core.pnp import PnPConfig, pnp_problem
    from pixviz.core.selection import SelectConfig, select_problem
    from pixviz.runs.localize_split import LocalizeConfig
    from pixviz.util.errors import PixvizError

    select, pnp = dataclass_from_args(SelectConfig(), args), dataclass_from_args(PnPConfig(), args)
    problem = select_problem(select) or pnp_problem(pnp)
    if problem:
        raise PixvizError(f"invalid setting: {problem}")
    return LocalizeConfig(select=select, pnp=pnp, device=args.device)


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
