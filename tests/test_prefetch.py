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


def test_the_error_keeps_its_traceback_from_the_worker():
    """Raised where the frames are read, with the worker's frames first: a bug in a reader
    shows where it happened, not only where the item was awaited."""
    import traceback

    def decode_frame():
        raise ZeroDivisionError("in the decoder")

    def items():
        yield 1
        decode_frame()

    with pytest.raises(ZeroDivisionError) as info:
        list(prefetched(items()))
    names = [frame.name for frame in traceback.extract_tb(info.value.__traceback__)]
    assert names[-2:] == ["items", "decode_frame"]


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


def test_a_second_interrupt_while_stopping_is_not_an_ignored_exception(monkeypatch) -> None:
    """Ctrl-C twice: the second lands while the generator stops its worker. Closing must end
    quietly (Python prints "Exception ignored in: <generator ...>" otherwise)."""
    started = threading.Event()

    def items():
        for i in range(1000):
            started.set()
            yield i

    gen = prefetched(items(), depth=2)
    assert next(gen) == 0
    started.wait(5)
    real_join = threading.Thread.join

    def interrupted_join(self, timeout=None):
        monkeypatch.setattr(threading.Thread, "join", real_join)
        raise KeyboardInterrupt

    monkeypatch.setattr(threading.Thread, "join", interrupted_join)
    gen.close()  # raised KeyboardInterrupt before
