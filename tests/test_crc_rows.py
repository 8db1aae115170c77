"""The two forms of the column-wise X.25 CRC (protocols.codec.crc_rows) give pymavlink's CRC on random
rows of every width a MAVLink 2 frame can have, any crc_extra; a power table one step off fails."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.codec import crc_rows as cr
from protocols.mavlink import fleet_v20 as _d


def _pymavlink(row: bytes, extra: int) -> int:
    c = _d.x25crc(row)
    c.accumulate(bytes([extra]))
    return c.crc


@settings(max_examples=30, deadline=None)
@given(n=st.integers(1, 6), width=st.integers(0, 265), extra=st.integers(0, 255), seed=st.integers(0, 2**32 - 1))
def test_both_forms_are_pymavlinks_crc(n, width, extra, seed):
    rows = np.random.default_rng(seed).integers(0, 256, (n, width)).astype(np.uint8)
    want = [_pymavlink(r.tobytes(), extra) for r in rows]
    assert cr._crc16_rows_table(rows, extra).tolist() == want
    assert cr._crc16_rows_columns(rows, extra).tolist() == want
    assert cr.crc16_rows(rows, extra).tolist() == want


def test_a_table_one_step_off_fails(monkeypatch):
    rows = np.random.default_rng(1).integers(0, 256, (8, 37)).astype(np.uint8)
    good = cr._crc16_rows_table(rows, 104).tolist()
    monkeypatch.setattr(cr, "_G_FLAT", np.roll(cr._G, 1, axis=0).reshape(-1))
    assert cr._crc16_rows_table(rows, 104).tolist() != good
