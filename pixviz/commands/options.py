"""The options that several commands share (localize, compare, record, view): one place, imported by each.

Not a command itself (:data:`pixviz.cli.COMMANDS` lists those)."""

from __future__ import annotations

import argparse
import dataclasses

from pixviz.util.cliargs import add_dataclass_args, dataclass_from_args

# Every selection and PnP field is a flag but the seeds (fixed, so that runs compare).
_NOT_FLAGS = ("seed",)


def add_localization_args(p: argparse.ArgumentParser) -> None:
    """The selection and PnP options shared by localize, compare, record and view."""
    from pixviz.core.pnp import PnPConfig
    from pixviz.core.selection import SelectConfig

    for cls in (SelectConfig, PnPConfig):
        add_dataclass_args(p, cls, only=[f.name for f in dataclasses.fields(cls) if f.name not in _NOT_FLAGS])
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
