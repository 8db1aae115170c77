"""CRC-16/MCRF4XX (MAVLink's X.25) of many frames at once, column by column (numpy): the one
implementation protocols.codec.batch (setpoints, positions) and protocols.codec.batch_slow (the
slow streams) check and build frames with."""

from __future__ import annotations

import numpy as np


def _crc_tables() -> tuple[np.ndarray, np.ndarray]:
    """CRC-16/MCRF4XX (reflected, poly 0x8408) lookup tables: one byte at a time
    (``crc = (crc >> 8) ^ T8[(crc ^ b) & 0xFF]``, the same step as pymavlink's
    ``x25crc.accumulate``) and two bytes at a time (``crc = T16[crc ^ (b0 | b1 << 8)]``:
    the 16-bit register is shifted out entirely by two bytes)."""
    x = np.arange(256, dtype=np.uint32)
    t = (x ^ (x << 4)) & 0xFF
    t8 = ((t << 8) ^ (t << 3) ^ (t >> 4)) & 0xFFFF
    v = np.arange(1 << 16, dtype=np.uint32)
    c = (v >> 8) ^ t8[v & 0xFF]
    c = (c >> 8) ^ t8[c & 0xFF]
    return t8.astype(np.uint16), c.astype(np.uint16)


_T8, _T16 = _crc_tables()


def crc16_rows(rows: np.ndarray, extra: int) -> np.ndarray:
    """CRC-16/MCRF4XX (MAVLink's X.25) of every row of the uint8 array ``rows``
    (N, L), followed by the byte ``extra`` (the message's crc_extra): (N,) uint16.
    One table lookup per two columns over all rows."""
    n, width = rows.shape
    crc = np.full(n, 0xFFFF, dtype=np.uint16)
    pairs = width // 2
    if pairs:
        words = np.ascontiguousarray(rows[:, : 2 * pairs]).view("<u2")
        t16 = _T16
        for j in range(pairs):
            crc = t16[crc ^ words[:, j]]
    if width % 2:  # the last column and crc_extra as one more pair
        return _T16[crc ^ (rows[:, -1].astype(np.uint16) | np.uint16(extra << 8))]
    return (crc >> 8) ^ _T8[(crc ^ np.uint16(extra)) & 0xFF]
