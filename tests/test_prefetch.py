"""Read-ahead keeps order, raises a producer's error at its item, and stops when abandoned."""

from __future__ import annotations

import threading
import time

import pytest

from semantic.io.prefetch import prefetched


def test_order_and_completeness():
    assert list(prefetched(range(100), depth=3)) == list(range(100))


def test_an_error_arrives_at_its_item():
    def items():
        yield 1
        yield 2
        raise ValueError("frame 3 is corrupt")

    got = []
    with pytest.raises(ValueError, match="frame 3"):
        for x in prefetched(items()):
            got.append(x)
    assert got == [1, 2]


def test_breaking_early_stops_the_worker():
    produced = []

    def items():
        for k in range(10_000):
            produced.append(k)
            yield k

    for x in prefetched(items(), depth=2):
        if x == 5:
            break
    time.sleep(0.3)
    assert len(produced) < 20
    assert not any(t.name == "prefetch" and t.is_alive() for t in threading.enumerate())
