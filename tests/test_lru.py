"""The one LRU cache behind every pixviz cache."""

import threading

import pytest

from pixviz.util.lru import LRUCache


def test_evicts_the_least_recently_used_entry():
    c: LRUCache[str, int] = LRUCache(2)
    c.put("a", 1)
    c.put("b", 2)
    assert c.get("a") == 1  # a is now the most recent
    c.put("c", 3)
    assert c.keys() == ["a", "c"] and "b" not in c and len(c) == 2
    assert c.get("b", -1) == -1


def test_get_or_compute_computes_once_per_key_while_cached():
    c: LRUCache[int, int] = LRUCache(3)
    calls = []

    def f(k):
        calls.append(k)
        return k * 10

    assert [c.get_or_compute(k, lambda k=k: f(k)) for k in (1, 2, 1, 1, 2)] == [10, 20, 10, 10, 20]
    assert calls == [1, 2]
    for k in (3, 4, 5):
        c.get_or_compute(k, lambda k=k: f(k))
    c.get_or_compute(1, lambda: f(1))  # evicted by 3, 4, 5: computed again
    assert calls == [1, 2, 3, 4, 5, 1]


def test_bounded_under_concurrent_writers():
    c: LRUCache[int, int] = LRUCache(16)

    def writer(base):
        for i in range(500):
            c.put(base + i, i)
            c.get(base + i // 2)

    threads = [threading.Thread(target=writer, args=(k * 1000,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(c) == 16 and len(set(c.keys())) == 16


def test_refuses_a_size_below_one():
    with pytest.raises(ValueError):
        LRUCache(0)
