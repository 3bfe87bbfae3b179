"""The viewer's computing side: localization on cached network outputs and results, the split-wide runner.

Everything here runs without Viser: :class:`Engine` wraps a :class:`~pixviz.core.localizer.Localizer` (which keeps the
network outputs per image and the results per ``(query, selection, PnP)``), checks the settings first and turns every
error into a failed result; :class:`SplitRunner` re-localizes the whole test split in a background thread whenever the settings
change, dropping stale work as soon as newer settings arrive.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pixviz.core import strategies
from pixviz.core.localizer import Localizer
from pixviz.core.pnp import PnPConfig, pnp_problem
from pixviz.core.result import QueryResult, failed_result
from pixviz.core.selection import SelectConfig, select_problem

_logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class Settings:
    """One set of live settings (the viewer has two: A, and B for compare mode)."""

    select: SelectConfig = field(default_factory=SelectConfig)
    pnp: PnPConfig = field(default_factory=PnPConfig)

    @property
    def label(self) -> str:
        p = strategies.pnp_for(self.select.strategy, self.pnp)
        return f"{strategies.label(self.select)} | {p.backend} {p.reproj_threshold:g}px {p.iterations}it"


def validate(settings: Settings) -> str | None:
    """Why these settings cannot run (a failed result says so), or None."""
    return select_problem(settings.select) or pnp_problem(settings.pnp)


def failed_under(loc: Localizer, name: str, settings: Settings, reason: str) -> QueryResult:
    """A failed result carrying ``reason`` (for invalid settings or errors outside the localizer)."""
    try:
        gt = loc.scene.pose(name)
    except Exception:  # noqa: BLE001 - an unknown name is itself the reason
        gt = None
    return failed_result(name, settings.select, settings.pnp, reason, gt_pose=gt)


class Engine:
    """Thread-safe localization; the localizer keeps the results (:meth:`Localizer.localize`).

    Args:
        localizer: Keeps the network outputs and the results; ``localizer.model`` may be None (then only ``sift``
            runs).
    """

    def __init__(self, localizer: Localizer) -> None:
        self.loc = localizer
        self.scene = localizer.scene
        self.lock = threading.RLock()

    @property
    def has_network(self) -> bool:
        return self.loc.has_network

    def strategies(self) -> list[str]:
        return self.loc.strategies()

    def cached(self, name: str, settings: Settings) -> QueryResult | None:
        return self.loc.cached(name, settings.select, settings.pnp)

    def localize(self, name: str, settings: Settings) -> QueryResult:
        """The result of ``name`` under ``settings`` (kept by the localizer); never raises."""
        with self.lock:
            reason = validate(settings)
            if reason is None and strategies.TABLE[settings.select.strategy].needs_network and not self.has_network:
                reason = f"strategy {settings.select.strategy!r} needs a checkpoint (only sift runs without one)"
            if reason is not None:
                res = failed_under(self.loc, name, settings, f"invalid setting: {reason}")
            else:
                try:
                    res = self.loc.localize(name, settings.select, settings.pnp)
                except Exception as e:  # noqa: BLE001 - user errors (no database) too: a failed result, not a crash
                    _logger.warning("query %s: %s", name, e)
                    res = failed_under(self.loc, name, settings, str(e) or type(e).__name__)
            return res

    def prediction(self, name: str):
        """The cached network outputs of ``name``, or None without a network."""
        if not self.has_network:
            return None
        with self.lock:
            try:
                return self.loc.prediction(name)
            except Exception as e:  # noqa: BLE001
                _logger.warning("prediction %s: %s", name, e)
                return None

    def timed_localize(self, name: str, settings: Settings) -> tuple[QueryResult, float]:
        """Like :meth:`localize`, bypassing the result cache; returns the result and its wall time in ms."""
        with self.lock:
            self.loc.forget(name, settings.select, settings.pnp)
            t0 = time.perf_counter()
            r = self.localize(name, settings)
            return r, (time.perf_counter() - t0) * 1e3


class SplitRunner:
    """Localizes every test query with the current settings in a background thread.

    ``request(settings_by_label)`` starts a new pass ``debounce_s`` after the last request (dropping the previous
    pass at its next query);
    ``on_progress(done, total)`` and ``on_done(results_by_label)`` are called from the runner's thread.
    """

    def __init__(self, engine: Engine, names: list[str], *, on_progress: Callable[[int, int], None] | None = None,
                 on_done: Callable[[dict[str, dict[str, QueryResult]]], None] | None = None,
                 debounce_s: float = 0.15) -> None:
        self.engine = engine
        self.debounce_s = debounce_s
        self.names = list(names)
        self.on_progress = on_progress
        self.on_done = on_done
        self._cond = threading.Condition()
        self._want: dict[str, Settings] | None = None
        self._requested_at = 0.0
        self._gen = 0
        self._done_gen = 0
        self._stop = False
        self.results: dict[str, dict[str, QueryResult]] = {}
        self.last_pass_ms = float("nan")
        self._thread = threading.Thread(target=self._run, name="pixviz-split", daemon=True)
        self._thread.start()

    def request(self, settings_by_label: dict[str, Settings]) -> int:
        with self._cond:
            self._gen += 1
            self._want = dict(settings_by_label)
            self._requested_at = time.monotonic()
            self._cond.notify_all()
            return self._gen

    @property
    def busy(self) -> bool:
        with self._cond:
            return self._done_gen != self._gen

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the latest request is done; False on timeout."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._done_gen != self._gen and not self._stop:
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(left)
            return self._done_gen == self._gen

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        # The current query finishes first (a SIFT extraction takes up to a few seconds): a thread killed inside
        # OpenCV or COLMAP at interpreter exit aborts the process.
        self._thread.join(timeout=120)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stop and (self._want is None or self._done_gen == self._gen):
                    self._cond.wait()
                # Debounce: while requests keep coming (a slider being dragged), let the foreground have the CPU.
                while not self._stop and time.monotonic() - self._requested_at < self.debounce_s:
                    self._cond.wait(self.debounce_s - (time.monotonic() - self._requested_at))
                if self._stop:
                    return
                gen, want = self._gen, dict(self._want)
            t0 = time.perf_counter()
            out: dict[str, dict[str, QueryResult]] = {label: {} for label in want}
            total = len(self.names) * len(want)
            done, stale = 0, False
            last_report = 0.0
            for name in self.names:
                for label, settings in want.items():
                    with self._cond:
                        if self._stop:
                            return
                        stale = gen != self._gen
                    if stale:
                        break
                    try:
                        out[label][name] = self.engine.localize(name, settings)
                    except Exception as e:  # noqa: BLE001 - Engine.localize does not raise; a wrapper might
                        _logger.exception("split pass: %s", name)
                        out[label][name] = failed_under(self.engine.loc, name, settings, str(e) or type(e).__name__)
                    done += 1
                    now = time.perf_counter()
                    if self.on_progress is not None and (now - last_report > 0.2 or done == total):
                        last_report = now
                        self._safe(self.on_progress, done, total)
                if stale:
                    break
            if stale:
                continue
            self.last_pass_ms = (time.perf_counter() - t0) * 1e3
            self.results = out
            if self.on_done is not None:
                self._safe(self.on_done, out)
            with self._cond:
                self._done_gen = gen
                self._cond.notify_all()

    @staticmethod
    def _safe(fn, *args) -> None:
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - the runner must survive a broken callback
            _logger.exception("split runner callback")
