"""Equal-length frames back to back in one ``bytes``: a read-only sequence of the frames.

``FrameRun(buf, size)`` behaves as the list ``[buf[k:k + size] for k in range(0, len(buf), size)]``
(indexing, slicing, iteration, ``len``, ``==`` against any sequence of bytes) without making the n
frame objects until one is asked for. ``joined()`` is ``b"".join`` of the frames, one slice of the
buffer. The tick's setpoint frames (protocols.codec.setpoint_rows, every frame the same length) are
handed out as one: a rover host's sample then takes its part of the buffer whole
(``protocols.hostwire.pack_parts``), instead of 1000 frames made, listed, measured and joined again
every tick (docs/scale.md, session 8). No I/O.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

__all__ = ["FrameRun"]


class FrameRun(Sequence):
    """Frames ``start .. start + n - 1`` of ``buf``, each ``size`` bytes (see the module docstring)."""

    __slots__ = ("buf", "size", "start", "n")

    def __init__(self, buf: bytes, size: int, start: int = 0, n: int | None = None) -> None:
        if size < 1 or len(buf) % size:
            raise ValueError(f"FrameRun: {len(buf)} bytes are not whole frames of {size}")
        total = len(buf) // size
        n = total - start if n is None else n
        if not (0 <= start and 0 <= n and start + n <= total):
            raise ValueError(f"FrameRun: frames {start}..{start + n - 1} of {total}")
        self.buf, self.size, self.start, self.n = buf, size, start, n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, k):
        if isinstance(k, slice):
            a, b, step = k.indices(self.n)
            if step != 1:
                return [self[j] for j in range(a, b, step)]
            return FrameRun(self.buf, self.size, self.start + a, max(b - a, 0))
        if k < 0:
            k += self.n
        if not 0 <= k < self.n:
            raise IndexError("FrameRun index out of range")
        a = (self.start + k) * self.size
        return self.buf[a: a + self.size]

    def __iter__(self) -> Iterator[bytes]:
        buf, size = self.buf, self.size
        a = self.start * size
        for k in range(a, a + self.n * size, size):
            yield buf[k: k + size]

    def joined(self) -> bytes:
        """All the frames as one ``bytes`` (``b"".join(self)``)."""
        if self.start == 0 and self.n * self.size == len(self.buf):
            return self.buf
        a = self.start * self.size
        return self.buf[a: a + self.n * self.size]

    def __eq__(self, other) -> bool:
        if isinstance(other, FrameRun):
            return self.n == other.n and (self.n == 0 or (self.size == other.size and self.joined() == other.joined()))
        if isinstance(other, Sequence) and not isinstance(other, (bytes, bytearray, str)):
            return len(other) == self.n and all(a == b for a, b in zip(self, other))
        return NotImplemented

    __hash__ = None  # (a sequence that compares equal to lists: not hashable, as a list)

    def __repr__(self) -> str:
        return f"FrameRun({self.n} frames of {self.size} bytes)"
