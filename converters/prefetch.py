"""An iterator run in a background thread, a bounded number of items ahead of its consumer."""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator

logger = logging.getLogger(__name__)

_POLL_S = 0.2  # how often a blocked put or get looks at the stop flag


class Prefetch:
    """Iterates ``make_iterator()`` in a background thread, at most ``maxsize`` items ahead.

    An exception in the thread is raised in the consumer at the point the item would have come; ``close()``
    stops the thread and closes its iterator (so bag readers are closed in the thread that opened them).
    Stages chain: the iterator of one Prefetch may consume another (the conversion's reader, then its row
    stage), and a consumer of a closed Prefetch stops instead of waiting for items that never come.
    """

    def __init__(self, make_iterator: Callable[[], Iterator], maxsize: int, name: str):
        self._queue: queue.Queue = queue.Queue(maxsize=maxsize)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(make_iterator,), daemon=True, name=name)
        self.wait_s = 0.0  # time the consumer waited for items

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=_POLL_S)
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
            try:
                kind, value = self._queue.get(timeout=_POLL_S)
            except queue.Empty:
                if self._stop.is_set():  # closed: nothing more will come
                    return
                continue
            finally:
                self.wait_s += time.perf_counter() - t
            if kind == "item":
                yield value
            elif kind == "end":
                return
            else:
                raise value

    def close(self, join_timeout_s: float | None = None) -> None:
        """Stop the thread and wait for it; with ``join_timeout_s``, wait at most that long.

        A thread still inside a long call (a planner batch) when the timeout passes is left to finish that
        call on its own: it is a daemon, it stops at its next item, and nothing it computes is used.
        """
        self._stop.set()
        with contextlib.suppress(queue.Empty):
            while True:
                self._queue.get_nowait()
        if self._thread.is_alive():
            self._thread.join(join_timeout_s)
            if self._thread.is_alive():
                logger.debug(
                    "%s still busy after %.1f s; left to stop on its own", self._thread.name, join_timeout_s
                )
