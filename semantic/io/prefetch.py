"""Read ahead: a sequence's next frames decode on a background thread while the current one
is processed (image decoding releases the GIL, so a second core does it)."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_DONE = object()


def prefetched(items: Iterable[T], depth: int = 4) -> Iterator[T]:
    """Yield ``items`` in order, producing up to ``depth`` ahead on a worker thread.

    An exception raised while producing an item is raised here, at that item. Closing the
    generator early (``break``) stops the worker after the item it is on.
    """
    ahead: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        ahead.put((item, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            ahead.put((_DONE, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, raised there
            ahead.put((_DONE, exc))

    worker = threading.Thread(target=produce, name="prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item, error = ahead.get()
            if item is _DONE:
                if error is not None:
                    raise error
                return
            yield item
    finally:
        stop.set()
        try:
            worker.join(timeout=5.0)
        except KeyboardInterrupt:  # a second Ctrl-C while the first stops it: the worker
            pass  # is a daemon told to stop; raising here is only "Exception ignored"
