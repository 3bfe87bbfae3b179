"""The viewer's update protocol: :class:`UpdateQueue` runs one update at a time and merges the ones that pile up.

No Viser here: the queue only orders calls of a function.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from contextlib import AbstractContextManager


class UpdateQueue:
    """Runs updates one at a time, merging the requests that arrive while one runs.

    :meth:`submit` records a request, waits for :attr:`lock`, then runs ``run(query_changed, panels_only)`` with
    the merged flags of every request since the last run: ``query_changed`` if any of them had it,
    ``panels_only`` only if all of them had it. A request that finds a newer one queued behind it returns
    without running: the newest does its work too. Why: a dragged slider sends an event per step, and an
    update reads the current settings when it runs, so only the newest request needs to run; the others would
    only delay it.

    Args:
        lock: Held while an update runs (default: a new ``threading.RLock``). It must be reentrant: Viser calls
            update callbacks synchronously, so a run that sets a GUI handle can submit again from its own thread
            (that request runs at once, nested). Whoever shares the lock is serialized with the updates.
    """

    def __init__(self, *, lock: AbstractContextManager | None = None) -> None:
        self.lock = lock if lock is not None else threading.RLock()
        self._pending = threading.Lock()  # guards the fields below; never held while waiting for ``lock``
        self._latest = 0
        self._query_changed = False
        self._full = False
        self._stopped = False

    def submit(self, *, run: Callable[[bool, bool], None], query_changed: bool = False,
               panels_only: bool = False) -> bool:
        """Request an update; True when this call ran ``run`` (with the merged flags), False when a newer
        request took its work over or the queue is stopped. An exception from ``run`` propagates."""
        with self._pending:
            self._latest += 1
            mine = self._latest
            self._query_changed |= query_changed
            self._full |= not panels_only
        with self.lock:
            if self._stopped:
                return False
            with self._pending:
                if mine != self._latest:
                    return False  # a newer request is queued behind this one: it does this one's work too
                query_changed, panels_only = self._query_changed, not self._full
                self._query_changed = self._full = False
            run(query_changed, panels_only)
            return True

    def stop(self) -> None:
        """Run nothing from now on (an update already running finishes)."""
        self._stopped = True

    @property
    def stopped(self) -> bool:
        return self._stopped
