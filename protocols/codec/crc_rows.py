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


def _byte_powers(dmax: int) -> tuple[np.ndarray, list[int]]:
    """``G[d][b]``: what byte ``b`` contributes to the register when ``d`` more bytes follow it; ``C[m]``:
    the register after ``m`` zero bytes from 0xFFFF. The step ``s -> (s >> 8) ^ T8[(s ^ b) & 0xFF]`` is
    linear over GF(2) in (s, b), so the CRC of bytes b_0 .. b_M-1 is ``C[M] ^ XOR_j G[M-1-j][b_j]``."""
    g = np.empty((dmax + 1, 256), dtype=np.uint16)
    g[0] = _T8
    for d in range(dmax):
        g[d + 1] = (g[d] >> 8) ^ _T8[g[d] & 0xFF]
    c = [0xFFFF]
    for _ in range(dmax + 1):
        c.append((c[-1] >> 8) ^ int(_T8[c[-1] & 0xFF]))
    return g, c


_DMAX = 300  # a MAVLink 2 frame's CRC covers at most 9 + 255 bytes (+ crc_extra)
_G, _C = _byte_powers(_DMAX)
_G_FLAT = _G.reshape(-1)
_OFFSETS: dict[int, np.ndarray] = {}
#: fewer rows than this: one table lookup per byte, all bytes in one call (``_crc16_rows_table``);
#: more: the column steps (the lookups of a big group cost more than the calls they save)
TABLE_ROWS = 512


def _crc16_rows_table(rows: np.ndarray, extra: int) -> np.ndarray:
    """``crc16_rows`` in four numpy calls whatever the width (``_byte_powers``)."""
    n, width = rows.shape
    off = _OFFSETS.get(width)
    if off is None:
        off = _OFFSETS[width] = (width - np.arange(width, dtype=np.intp)) * 256
    const = np.uint16(_C[width + 1] ^ int(_G[0][extra]))
    if width == 0:
        return np.full(n, const, dtype=np.uint16)
    return np.bitwise_xor.reduce(_G_FLAT[rows + off], axis=1) ^ const


def crc16_rows(rows: np.ndarray, extra: int) -> np.ndarray:
    """CRC-16/MCRF4XX (MAVLink's X.25) of every row of the uint8 array ``rows``
    (N, L), followed by the byte ``extra`` (the message's crc_extra): (N,) uint16.
    Few rows: one lookup per byte in one call (``_crc16_rows_table``); many: one table
    lookup per two columns over all rows (``_crc16_rows_columns``). Same values."""
    n, width = rows.shape
    if n < TABLE_ROWS and width <= _DMAX:
        return _crc16_rows_table(rows, extra)
    return _crc16_rows_columns(rows, extra)


def _crc16_rows_columns(rows: np.ndarray, extra: int) -> np.ndarray:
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
