"""Datagrams left where they arrived: a read-only sequence of ``bytes`` whose items lie in a few
buffers (the rover-host samples they came in, protocols.hostwire), as (buffer, starts, lengths).

``Records`` behaves as the list of its datagrams (``len``, indexing, iteration, ``==``) without
making one ``bytes`` object per datagram; ``joined()`` gives the one buffer the columnar walk reads
(protocols.codec.batch_walk: ``joined_of``) with every datagram's start and length, without
slicing the samples into datagrams and joining them again (1000 rovers: ~0.3 ms a tick, docs/scale.md
session 8). ``extend`` takes another Records or a list of bytes. No I/O.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

__all__ = ["Records", "joined_of"]


class Records(Sequence):
    """See the module docstring."""

    __slots__ = ("_segs", "_n")

    def __init__(self) -> None:
        self._segs: list[tuple[bytes, np.ndarray, np.ndarray]] = []  # (buffer, starts, lengths), in order
        self._n = 0

    @classmethod
    def in_buffer(cls, buf: bytes, starts: np.ndarray, lens: np.ndarray) -> Records:
        """The datagrams ``buf[starts[k]:starts[k] + lens[k]]`` (int64 arrays, inside ``buf``)."""
        r = cls()
        if len(lens):
            r._segs.append((buf, starts, lens))
            r._n = len(lens)
        return r

    def extend(self, datas) -> None:
        """Append ``datas`` (a Records, or any sequence of bytes: joined into one buffer of its own)."""
        if isinstance(datas, Records):
            self._segs += datas._segs
            self._n += datas._n
            return
        n = len(datas)
        if n:
            lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
            starts = np.zeros(n, dtype=np.int64)
            np.cumsum(lens[:-1], out=starts[1:])
            self._segs.append((b"".join(datas), starts, lens))
            self._n += n

    def __iadd__(self, datas) -> Records:
        self.extend(datas)
        return self

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k):
        if isinstance(k, slice):
            return list(self)[k]
        if k < 0:
            k += self._n
        if not 0 <= k < self._n:
            raise IndexError("Records index out of range")
        for buf, starts, lens in self._segs:
            if k < len(lens):
                a = int(starts[k])
                return buf[a: a + int(lens[k])]
            k -= len(lens)
        raise AssertionError("unreachable")

    def __iter__(self) -> Iterator[bytes]:
        for buf, starts, lens in self._segs:
            for a, m in zip(starts.tolist(), lens.tolist()):
                yield buf[a: a + m]

    def __eq__(self, other) -> bool:
        if isinstance(other, Sequence) and not isinstance(other, (bytes, bytearray, str)):
            return len(other) == self._n and all(a == b for a, b in zip(self, other))
        return NotImplemented

    __hash__ = None

    def joined(self) -> tuple[bytes, np.ndarray, np.ndarray]:
        """(one buffer, each datagram's start in it, its length): the segments' buffers joined
        (one segment: its buffer as is), the starts shifted by the buffers before them."""
        if not self._segs:
            return b"", np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        if len(self._segs) == 1:
            buf, starts, lens = self._segs[0]
            return buf, starts, lens
        sizes = np.fromiter((len(s[0]) for s in self._segs), dtype=np.int64, count=len(self._segs))
        base = np.zeros(len(sizes), dtype=np.int64)
        np.cumsum(sizes[:-1], out=base[1:])
        starts = np.concatenate([s[1] + b for s, b in zip(self._segs, base.tolist())])
        return b"".join(s[0] for s in self._segs), starts, np.concatenate([s[2] for s in self._segs])

    def __repr__(self) -> str:
        return f"Records({self._n} datagrams in {len(self._segs)} buffers)"


def joined_of(datas: Sequence[bytes]) -> tuple[bytes, np.ndarray, np.ndarray]:
    """``(b"".join(datas), starts, lens)`` of a batch of datagrams: a Records' own buffers
    (``Records.joined``), else joined here."""
    if isinstance(datas, Records):
        return datas.joined()
    n = len(datas)
    lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
    starts = np.zeros(n, dtype=np.int64)
    if n:
        np.cumsum(lens[:-1], out=starts[1:])
    return b"".join(datas), starts, lens
