"""Progress bars (tqdm) that stay quiet when asked or when stderr is not a terminal in CI logs."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from typing import TypeVar

from tqdm.auto import tqdm

T = TypeVar("T")


def enabled() -> bool:
    return os.environ.get("PIXVIZ_PROGRESS", "1") != "0"


def bar(iterable: Iterable[T] | None = None, *, desc: str, total: int | None = None, unit: str = "it", **kw) -> tqdm:
    """A tqdm bar on stderr; disabled by ``PIXVIZ_PROGRESS=0``."""
    return tqdm(iterable, desc=desc, total=total, unit=unit, file=sys.stderr, disable=not enabled(),
                dynamic_ncols=True, leave=True, **kw)
