"""Dataclass configs on argparse: each field becomes ``--field-name`` (or ``--FLAG`` where its metadata says
``{"flag": FLAG}``: a field renamed without changing the command line), typed and with its default shown."""

from __future__ import annotations

import argparse
import dataclasses
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def add_dataclass_args(parser: argparse.ArgumentParser, cls: type, *, only: list[str] | None = None,
                       prefix: str = "") -> None:
    """Add one option per field of dataclass ``cls`` (``Literal`` fields become choices; a field's ``flag`` and
    ``help`` metadata name the option and explain it)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if only is not None and f.name not in only:
            continue
        typ = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        flag = "--" + prefix + f.metadata.get("flag", f.name).replace("_", "-")
        kw: dict[str, Any] = {"dest": prefix.replace("-", "_") + f.name, "default": argparse.SUPPRESS,
                              "help": (f.metadata["help"] + " " if "help" in f.metadata else "") + f"(default: {default})"}
        origin = typing.get_origin(typ)
        if origin is typing.Literal:
            kw["choices"] = list(typing.get_args(typ))
        elif typ is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif typ in (int, float, str):
            kw["type"] = typ
        else:
            continue
        parser.add_argument(flag, **kw)


def dataclass_from_args(base: T, args: argparse.Namespace, *, prefix: str = "") -> T:
    """``base`` with the fields that were given on the command line replaced."""
    changes = {}
    for f in dataclasses.fields(base):  # type: ignore[arg-type]
        key = prefix.replace("-", "_") + f.name
        if hasattr(args, key):
            changes[f.name] = getattr(args, key)
    return dataclasses.replace(base, **changes)  # type: ignore[type-var]
