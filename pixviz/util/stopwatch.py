"""Wall time per named stage: what ``pixviz demo`` and ``pixviz map`` report, so a user sees where time goes."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext

# When this module was first imported; `pixviz.cli` imports it first, so for a command this is its start.
STARTED = time.perf_counter()


class Stopwatch:
    """Seconds per stage, in the order the stages first ran; a stage run twice adds up."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0

    def total(self) -> float:
        return sum(self.seconds.values())

    def format(self) -> str:
        """``render 1 min 54 s, SIFT 67 s, ...``."""
        return ", ".join(f"{name} {format_seconds(s)}" for name, s in self.seconds.items())


def format_seconds(seconds: float) -> str:
    """``4.2 s``, ``67 s``, ``7 min 33 s``."""
    if seconds < 10:
        return f"{seconds:.1f} s"
    if seconds < 100:
        return f"{seconds:.0f} s"
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest} s"


def stage(clock: Stopwatch | None, name: str):
    """``clock.stage(name)``, or a no-op without a clock (library code times itself only when asked)."""
    return clock.stage(name) if clock is not None else nullcontext()
