"""A bounded hand-over queue that drops and counts instead of growing or blocking.

Producers are transport threads (socket readers, Zenoh callbacks); the one consumer is a loop
thread. A producer must never block (a blocked Zenoh callback stalls the session) and the queue
must never grow without bound (a stalled consumer would take all memory), so a full queue drops
the new item and counts it: ``dropped``, and ``high_water`` (the most items seen waiting).

Built on ``queue.SimpleQueue`` (C, cheap on both sides); the bound is checked with its
``qsize()`` before the put, so with several producers it may be passed by at most one item per
producer thread. ``essential=True`` puts an item past the bound (rare control markers, e.g. a
rover's presence change).

A blocking ``get`` never calls ``SimpleQueue.get`` with a timeout: in CPython 3.11 that call
blocks FOREVER when a signal handler runs while it waits and its deadline passes meanwhile
(``_queuemodule.c`` recomputes the remaining time after the interruption and passes a negative
value, which ``PyThread_acquire_lock_timed`` takes as "no timeout"; ``threading.Lock`` checks for
exactly this). That is how `gcs run` sometimes ignored SIGTERM: its loop waits on its inbox in 2 ms
slices, a SIGTERM landing in one of them parked it until the next inbox item, which for Zenoh
rovers may never come (tests/test_faults_units.py reproduces it). Here the consumer waits on a
``threading.Event`` instead (``Lock.acquire(timeout)``: interruptible, the deadline kept), which a
producer sets only when the consumer is waiting.
"""

from __future__ import annotations

import queue
import threading
import time

Empty = queue.Empty


class BoundedQueue:
    def __init__(self, maxsize: int, on_drop=None) -> None:
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = int(maxsize)
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.dropped = 0
        self.high_water = 0
        self.on_drop = on_drop  # called with a dropped item (e.g. to finalise a Zenoh query)
        self._ready = threading.Event()
        self._waiting = False

    def put(self, item, essential: bool = False) -> bool:
        """Queue ``item``; False (and counted) when the queue is full."""
        n = self._q.qsize()
        if n >= self.maxsize and not essential:
            self.dropped += 1
            if self.on_drop is not None:
                try:
                    self.on_drop(item)
                except Exception:  # noqa: BLE001 - a producer thread must not die on a finaliser
                    pass
            return False
        self._q.put(item)
        if self._waiting:
            self._ready.set()
        if n >= self.high_water:
            self.high_water = n + 1
        return True

    put_nowait = put

    def get(self, block: bool = True, timeout: float | None = None):
        """Like ``queue.Queue.get``; raises ``Empty`` after ``timeout`` (see the module doc)."""
        q = self._q
        try:
            return q.get_nowait()
        except Empty:
            if not block:
                raise
        if timeout is not None and timeout < 0:
            raise ValueError("'timeout' must be a non-negative number")
        deadline = None if timeout is None else time.monotonic() + timeout
        self._waiting = True
        try:
            while True:
                self._ready.clear()
                try:
                    return q.get_nowait()  # put before the clear: found here
                except Empty:
                    pass
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    raise Empty
                self._ready.wait(left)  # a put after the clear sets the event (we are waiting)
        finally:
            self._waiting = False

    def get_nowait(self):
        return self._q.get_nowait()

    def qsize(self) -> int:
        return self._q.qsize()

    def empty(self) -> bool:
        return self._q.empty()

    def status(self) -> dict:
        return {"max": self.maxsize, "waiting": self._q.qsize(), "high_water": self.high_water,
                "dropped": self.dropped}
