"""An iterator consumed while a thread produces it ahead (simimap.logio: frames decoded while the localizer works;
PNG decoding and zlib release the GIL)."""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterator
from typing import Any, TypeVar

T = TypeVar("T")


def read_ahead_of(items: Iterator[T], depth: int) -> Iterator[T]:
    """`items` in order, produced by a daemon thread that runs up to `depth` items ahead; its exception is raised
    here in its place. Stopping early (close, garbage collection) stops the thread at its next item."""
    q: queue.Queue[tuple[bool, Any]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(entry: tuple[bool, Any]) -> bool:
        """Queue an entry unless the consumer has stopped (then False)."""
        while not stop.is_set():
            try:
                q.put(entry, timeout=0.5)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put((True, item)):
                    return
            put((False, None))
        except BaseException as err:  # noqa: BLE001 - raised in the consumer, at the failing item
            put((False, err))

    thread = threading.Thread(target=produce, name="read-ahead", daemon=True)
    thread.start()
    try:
        while True:
            ok, item = q.get()
            if not ok:
                if item is not None:
                    raise item
                return
            yield item
    finally:
        stop.set()
