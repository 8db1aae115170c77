"""Equal-width rows of a byte buffer at many offsets, copied as rows, not byte by byte.

``rows_at(buf, starts, width)`` is ``buf[starts[:, None] + np.arange(width)]`` (the same (m, width)
uint8 array, a fresh copy), read through a strided window view of ``buf`` (row i = bytes i .. i +
width - 1): numpy then copies each row as one block instead of computing and bounds-checking
``m x width`` byte indices. For the columnar walk's header and frame gathers at 1000 rovers
(1000 rows of 10 or 39 bytes) it is ~3-5x faster (bench in docs/scale.md, session 8). Every row
must lie inside ``buf``: a start past ``buf.size - width`` raises IndexError, as the fancy index
would (the window view has no row there; nothing is read out of bounds). No I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import as_strided

__all__ = ["rows_at", "windows"]


def windows(buf: np.ndarray, width: int) -> np.ndarray | None:
    """The read-only view (buf.size - width + 1, width) of every ``width``-byte window of the 1-d
    uint8 ``buf`` (None when ``buf`` is shorter than ``width`` or ``width`` < 1)."""
    if width < 1 or buf.size < width:
        return None
    shape = (buf.size - width + 1, width)
    if buf.flags.c_contiguous:  # (a plain ndarray over the same memory: ~10x cheaper to make than as_strided)
        win = np.ndarray(shape, dtype=np.uint8, buffer=buf, strides=(1, 1))
        win.flags.writeable = False
        return win
    step = buf.strides[0]
    return as_strided(buf, shape=shape, strides=(step, step), writeable=False)


def rows_at(buf: np.ndarray, starts: np.ndarray, width: int, win: np.ndarray | None = None) -> np.ndarray:
    """``buf[starts[:, None] + np.arange(width)]`` for non-negative ``starts`` (see the module
    docstring); ``win``: ``windows(buf, width)`` when the caller already has it."""
    if win is None:
        win = windows(buf, width)
    if win is None:
        return buf[starts[:, None] + np.arange(width)]
    return win[starts]
