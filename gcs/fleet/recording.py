"""The mission recording: what was commanded, tick by tick, in a bounded ring (pure, no I/O).

One record per mission tick: ``(t_s, x, y, th, v, w, ref_x, ref_y)`` with x .. w arrays (R,)
(the poses the controller used and the commands sent, world units). An unattended `gcs run`
records for hours: the ring keeps the last ``capacity`` ticks in preallocated float64 arrays
(8 * (3 + 5 R) bytes per tick, allocated on the first record), so memory stops growing once it is
full; ``dropped`` counts the oldest records it overwrote. The readers see a sequence of tuples as
before (``len``, iteration oldest first, ``rec[-1]``, ``zip(*rec)``), and :meth:`arrays` gives the
window as arrays without building tuples.
"""

from __future__ import annotations

import numpy as np

DEFAULT_CAPACITY = 1 << 20  # ticks; the service sizes it from [limits] recording_mib


class Recording:
    def __init__(self, capacity: int = DEFAULT_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._t = self._ref = self._cols = None  # allocated on the first append (R known then)
        self._next = 0  # total records appended
        self.dropped = 0

    def __len__(self) -> int:
        return min(self._next, self.capacity)

    def __bool__(self) -> bool:
        return self._next > 0

    def _alloc(self, r: int) -> None:
        # grows by doubling up to capacity, so a short run does not hold the whole ring
        n = min(self.capacity, max(64, 2 * len(self)))
        t, ref, cols = np.empty(n), np.empty((n, 2)), np.empty((5, n, r))
        if self._t is not None:
            k = len(self)
            t[:k], ref[:k], cols[:, :k] = self._t[:k], self._ref[:k], self._cols[:, :k]
        self._t, self._ref, self._cols = t, ref, cols

    def append(self, t_s: float, x, y, th, v, w, ref_x: float, ref_y: float) -> None:
        r = np.shape(x)[0]
        if self._t is None or (self._next < self.capacity and self._next >= len(self._t)):
            self._alloc(r)
        if self._next >= self.capacity:
            self.dropped += 1
        j = self._next % self.capacity
        self._t[j] = t_s
        self._ref[j] = (ref_x, ref_y)
        c = self._cols
        c[0, j], c[1, j], c[2, j], c[3, j], c[4, j] = x, y, th, v, w
        self._next += 1

    def _order(self) -> np.ndarray:
        n = len(self)
        if self._next <= self.capacity:
            return np.arange(n)
        start = self._next % self.capacity
        return (np.arange(n) + start) % self.capacity

    def _row(self, j: int) -> tuple:
        c = self._cols
        return (float(self._t[j]), c[0, j].copy(), c[1, j].copy(), c[2, j].copy(), c[3, j].copy(), c[4, j].copy(),
                float(self._ref[j, 0]), float(self._ref[j, 1]))

    def __getitem__(self, k: int) -> tuple:
        n = len(self)
        if not isinstance(k, (int, np.integer)):
            raise TypeError("Recording indices are integers")
        if k < 0:
            k += n
        if not 0 <= k < n:
            raise IndexError("recording index out of range")
        return self._row(int(self._order()[k]))

    def __iter__(self):
        for j in self._order():
            yield self._row(int(j))

    def arrays(self):
        """The window, oldest first: t (T,), x, y, th, v, w (T, R), ref_x, ref_y (T,)."""
        if not self:
            raise ValueError("nothing recorded: the mission never started")
        o = self._order()
        c = self._cols[:, o]
        return self._t[o], c[0], c[1], c[2], c[3], c[4], self._ref[o, 0], self._ref[o, 1]

    def status(self) -> dict:
        return {"ticks": len(self), "capacity": self.capacity, "dropped": self.dropped,
                "t_first_s": None if not self else round(float(self._t[self._order()[0]]), 3)}
