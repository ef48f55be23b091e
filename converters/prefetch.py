"""An iterator run in a background thread, a bounded number of items ahead of its consumer."""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable, Iterator


class Prefetch:
    """Iterates ``make_iterator()`` in a background thread, at most ``maxsize`` items ahead.

    An exception in the thread is raised in the consumer at the point the item would have come; ``close()``
    stops the thread and closes its iterator (so bag readers are closed in the thread that opened them).
    """

    def __init__(self, make_iterator: Callable[[], Iterator], maxsize: int, name: str):
        self._queue: queue.Queue = queue.Queue(maxsize=maxsize)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(make_iterator,), daemon=True, name=name)
        self.wait_s = 0.0  # time the consumer waited for items

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.2)
                return True
            except queue.Full:
                continue
        return False

    def _run(self, make_iterator) -> None:
        iterator = None
        try:
            iterator = make_iterator()
            for item in iterator:
                if not self._put(("item", item)):
                    return
            self._put(("end", None))
        except BaseException as err:  # handed to the consumer
            self._put(("error", err))
        finally:
            close = getattr(iterator, "close", None)
            if close is not None:
                with contextlib.suppress(Exception):
                    close()

    def start(self) -> None:
        self._thread.start()

    def __iter__(self):
        if self._thread.ident is None:  # not started yet
            self._thread.start()
        while True:
            t = time.perf_counter()
            kind, value = self._queue.get()
            self.wait_s += time.perf_counter() - t
            if kind == "item":
                yield value
            elif kind == "end":
                return
            else:
                raise value

    def close(self) -> None:
        self._stop.set()
        with contextlib.suppress(queue.Empty):
            while True:
                self._queue.get_nowait()
        if self._thread.is_alive():
            self._thread.join()
