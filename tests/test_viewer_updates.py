"""The viewer's update protocol (:class:`~pixviz.viewer.updates.UpdateQueue`) on its own, with threads, no Viser.

Overlaps are forced with events and a lock that reports its waiters, never with sleeps: a first update blocks
inside its run until the test has queued every other request behind it.
"""

from __future__ import annotations

import threading

from pixviz.viewer.updates import UpdateQueue

TIMEOUT = 30.0


class WatchedLock:
    """A reentrant lock that counts the threads waiting for it, so a test can wait until N requests queued."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._cond = threading.Condition()
        self.waiting = 0

    def __enter__(self) -> WatchedLock:
        with self._cond:
            self.waiting += 1
            self._cond.notify_all()
        self._lock.acquire()
        with self._cond:
            self.waiting -= 1
        return self

    def __exit__(self, *exc) -> None:
        self._lock.release()

    def wait_for_waiters(self, n: int) -> None:
        with self._cond:
            assert self._cond.wait_for(lambda: self.waiting >= n, TIMEOUT), f"{self.waiting} waiters, not {n}"


class Blocked:
    """A first update that holds the queue's lock until released."""

    def __init__(self, queue: UpdateQueue) -> None:
        self.started, self.release = threading.Event(), threading.Event()
        self.flags: list[tuple[bool, bool]] = []

        def run(query_changed: bool, panels_only: bool) -> None:
            self.flags.append((query_changed, panels_only))
            self.started.set()
            assert self.release.wait(TIMEOUT)

        self.thread = threading.Thread(target=queue.submit, kwargs=dict(run=run, query_changed=True))
        self.thread.start()
        assert self.started.wait(TIMEOUT)


def submit_in_thread(queue: UpdateQueue, lock: WatchedLock, n_queued: int, **kwargs) -> threading.Thread:
    """Submit from a new thread and return once that request waits behind the running one."""
    t = threading.Thread(target=queue.submit, kwargs=kwargs)
    t.start()
    lock.wait_for_waiters(n_queued)
    return t


def test_a_single_request_runs_once_with_its_flags():
    q = UpdateQueue()
    calls = []
    assert q.submit(query_changed=True, run=lambda qc, po: calls.append((qc, po)))
    assert calls == [(True, False)]
    assert q.submit(panels_only=True, run=lambda qc, po: calls.append((qc, po)))
    assert calls == [(True, False), (False, True)]  # flags do not leak from one run into the next


def test_concurrent_requests_collapse_and_the_last_one_runs():
    lock = WatchedLock()
    q = UpdateQueue(lock=lock)
    first = Blocked(q)
    settings = {"value": -1}  # what the GUI handles hold; a run reads them, as ViewerApp's update does
    ran: list[tuple[int, int]] = []
    n = 50
    threads = []
    for i in range(n):
        settings["value"] = i  # a browser changes a slider, then its callback submits
        threads.append(submit_in_thread(q, lock, i + 1, run=lambda qc, po, i=i: ran.append((i, settings["value"]))))
    assert settings["value"] == n - 1  # the last request's settings, set before anything is joined
    first.release.set()
    for t in [first.thread, *threads]:
        t.join(TIMEOUT)
        assert not t.is_alive()
    assert len(first.flags) + len(ran) <= 2 < n  # 51 requests, 2 runs
    assert ran == [(n - 1, n - 1)]  # the newest request ran, and saw the newest settings


def test_merged_flags_or_query_changed_and_and_panels_only():
    lock = WatchedLock()
    q = UpdateQueue(lock=lock)
    first = Blocked(q)
    calls = []
    a = submit_in_thread(q, lock, 1, query_changed=True, run=lambda qc, po: calls.append(("query", qc, po)))
    b = submit_in_thread(q, lock, 2, panels_only=True, run=lambda qc, po: calls.append(("panels", qc, po)))
    first.release.set()
    for t in (first.thread, a, b):
        t.join(TIMEOUT)
    assert first.flags == [(True, False)]
    assert calls == [("panels", True, False)]  # the later request ran the merged work: not panels only
    # two panels-only requests merged stay panels-only
    first = Blocked(q)
    c = submit_in_thread(q, lock, 1, panels_only=True, run=lambda qc, po: calls.append(("c", qc, po)))
    d = submit_in_thread(q, lock, 2, panels_only=True, run=lambda qc, po: calls.append(("d", qc, po)))
    first.release.set()
    for t in (first.thread, c, d):
        t.join(TIMEOUT)
    assert calls[1:] == [("d", False, True)]


def test_a_run_can_submit_again_from_its_own_thread():
    q = UpdateQueue()
    calls = []

    def outer(qc, po):
        calls.append(("outer", qc, po))
        assert q.submit(panels_only=True, run=lambda qc2, po2: calls.append(("inner", qc2, po2)))

    assert q.submit(query_changed=True, run=outer)
    assert calls == [("outer", True, False), ("inner", False, True)]


def test_after_stop_nothing_runs():
    lock = WatchedLock()
    q = UpdateQueue(lock=lock)
    first = Blocked(q)
    calls = []
    queued = submit_in_thread(q, lock, 1, run=lambda qc, po: calls.append("queued"))
    q.stop()
    first.release.set()
    first.thread.join(TIMEOUT)
    queued.join(TIMEOUT)
    assert q.stopped and not q.submit(query_changed=True, run=lambda qc, po: calls.append("late"))
    assert calls == []  # the running update finished; the queued and the later request did not run
