"""The tick's setpoint frames from a template kept between ticks: what
``protocols.codec.batch.pack_setpoints`` returns, byte for byte, with the per-tick work cut to the
fields that change.

A station sends the same rovers the same kind of frame every tick; only the sequence number,
time_boot_ms, the forward speed and the turn rate change. ``SetpointPacker`` keeps the rows of the
last selection of codecs and targets (magic, length, flags, ids, type mask, target, frame) and the
X.25 CRC of those rows with the changing fields zero. The CRC with a fixed length is affine over
GF(2): ``crc(a ^ b) = crc(a) ^ crc(b) ^ crc(0)``. So a frame's CRC is the template row's CRC
XOR one table lookup per changing 16-bit word (``_word_table``: the CRC contribution of that word at
that position), not one lookup per two bytes of the frame. tests/test_setpoint_rows.py checks the
frames against ``pack_setpoints`` (itself checked against ``MavCodec.setpoint``) on random
selections, and that a table of the wrong position fails.
"""

from __future__ import annotations

import operator
from collections.abc import Sequence

import numpy as np

from protocols import profile as P

from .batch import _SP, SETPOINT_ROW, checked_setpoints
from .crc_rows import crc16_rows
from .frame_run import FrameRun
from .seq_bank import SeqBank
from .signing_batch import signed_frames

__all__ = ["SetpointPacker"]

_PACKER = operator.attrgetter("_packer")

_SIZE = SETPOINT_ROW.itemsize
_CRC_FROM, _CRC_TO = 1, _SIZE - 2  # the CRC covers the row's bytes 1 .. 62 (then crc_extra)


def _offset(name: str) -> int:
    return SETPOINT_ROW.fields[name][1]


def _byte_table(pos: int) -> np.ndarray:
    """(256,) uint16: the CRC contribution of the byte value ``v`` at row byte ``pos`` (``crc(row with v
    there) ^ crc(row with 0 there)``, the same for any row: the CRC of a fixed length is affine)."""
    rows = np.zeros((256, _CRC_TO - _CRC_FROM), dtype=np.uint8)
    rows[:, pos - _CRC_FROM] = np.arange(256)
    crc = crc16_rows(rows, _SP.crc_extra)
    return crc ^ crc[0]


def _word_table(pos: int) -> np.ndarray:
    """(65536,) uint16: the contribution of the little-endian 16-bit word ``w`` at row bytes pos, pos + 1."""
    w = np.arange(1 << 16, dtype=np.uint32)
    return _byte_table(pos)[w & 0xFF] ^ _byte_table(pos + 1)[w >> 8]


_TABLES: dict[int, np.ndarray] = {}


def _table(pos: int) -> np.ndarray:
    t = _TABLES.get(pos)
    if t is None:
        t = _TABLES[pos] = _word_table(pos)
    return t


class SetpointPacker:
    """``pack(codecs, targets, forward_m_s, yaw_rate_rad_s, time_boot_ms)`` = ``pack_setpoints(...)``
    (same frames, same checks, each codec's sequence number advanced), the rows' constant part
    kept while the same codecs (their packers, compared at C speed unless the caller says ``same``) and
    targets come again."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._rows: np.ndarray | None = None  # the template rows (changing fields 0)
        self._crc0: np.ndarray | None = None  # their CRCs
        self._packers: list = []
        self._bank: SeqBank | None = None  # the packers' sequence numbers in one array (distinct packers)
        self.templates = 0  # templates built (for the tests)
        # seq (byte 4, with sysid: constant per template), time_boot_ms, vx, yaw_rate: 16-bit words
        self._t_seq = _table(_offset("seq"))
        tb = _offset("time_boot_ms")
        self._t_time = (_table(tb), _table(tb + 2))
        vx, yr = _offset("vx"), _offset("yaw_rate")
        self._t_vx = (_table(vx), _table(vx + 2))
        self._t_yr = (_table(yr), _table(yr + 2))

    def _template(self, codecs: Sequence, targets: Sequence[int], target_component: int, signed: bool) -> None:
        n = len(codecs)
        tgt = np.asarray(targets, dtype=np.int64)
        if ((tgt < 0) | (tgt > 255)).any() or not 0 <= int(target_component) <= 255:
            raise ValueError("target_system / target_component must be 0..255")
        if self._bank is not None:
            self._bank.release()
            self._bank = None
        first = codecs[0]
        a = np.zeros(n, dtype=SETPOINT_ROW)
        a["magic"], a["len"], a["incompat"] = 0xFD, _SP.unpacker.size, int(signed)
        a["sysid"], a["compid"] = first.system_id, first.component_id
        a["msgid"], a["msgid_hi"] = _SP.id & 0xFFFF, _SP.id >> 16
        a["type_mask"], a["target_system"], a["target_component"] = P.SPEED_TURN_RATE_TYPE_MASK, tgt, target_component
        a["coordinate_frame"] = P.MAV_FRAME_BODY_NED
        raw = a.view(np.uint8).reshape(n, _SIZE)
        self._crc0 = crc16_rows(raw[:, _CRC_FROM:_CRC_TO], _SP.crc_extra)
        self._rows = a
        self._raw = raw  # (copied as bytes each tick: a structured copy goes field by field, ~10x slower)
        self._packers = [c._packer for c in codecs]
        if SeqBank.distinct(self._packers):  # (a codec twice in one selection: the attributes, as before)
            self._bank = SeqBank(self._packers)
        self.templates += 1

    def pack(self, codecs: Sequence, targets: Sequence[int], forward_m_s: np.ndarray, yaw_rate_rad_s: np.ndarray,
             time_boot_ms: int, target_component: int = P.AUTOPILOT_COMPONENT_ID, same: bool = False) -> Sequence[bytes]:
        """The frames (unsigned: one ``FrameRun`` over one buffer, equal to the list ``pack_setpoints``
        returns). ``same``: the caller passes the very ``codecs`` and ``targets`` lists of the last call, unchanged
        (gcs.fleet.wire.SetpointCache knows): their comparison with the template is skipped."""
        n = len(codecs)
        if n == 0:
            return []
        fwd, yr = checked_setpoints(forward_m_s, yaw_rate_rad_s)
        first = codecs[0]
        sg = first.signing
        signing = sg if sg is not None and sg.sign_outgoing and first.fast_path else None
        key = (n, first.system_id, first.component_id, signing is not None, int(target_component))
        bank = self._bank
        if bank is not None and bank.stale:  # another packer took some of ours: build ours again
            self._key = None
        if same and key == self._key and self._rows is not None:
            pass
        elif key != self._key or self._rows is None or not all(map(operator.is_, map(_PACKER, codecs), self._packers)):
            self._key = None
            self._template(codecs, targets, target_component, signing is not None)
            self._key = key
        elif not np.array_equal(np.asarray(targets, dtype=np.int64), self._rows["target_system"]):
            self._template(codecs, targets, target_component, signing is not None)  # the same codecs, other targets
        packers, bank = self._packers, self._bank
        if bank is not None:
            seq = bank.seq.astype(np.uint16)
        else:
            seq = np.fromiter([m.seq for m in packers], dtype=np.uint16, count=n)
        ms = int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS
        a = self._raw.copy().view(SETPOINT_ROW).reshape(n)
        a["seq"] = seq
        a["time_boot_ms"] = ms
        a["vx"], a["yaw_rate"] = fwd, yr
        v = a["vx"].view(np.uint32)
        w = a["yaw_rate"].view(np.uint32)
        t_lo, t_hi = self._t_time
        c_time = int(t_lo[ms & 0xFFFF]) ^ int(t_hi[ms >> 16])
        vx_lo, vx_hi = self._t_vx
        yr_lo, yr_hi = self._t_yr
        crc = self._crc0 ^ self._t_seq[seq] ^ np.uint16(c_time)
        crc ^= vx_lo[v & 0xFFFF]
        crc ^= vx_hi[v >> 16]
        crc ^= yr_lo[w & 0xFFFF]
        crc ^= yr_hi[w >> 16]
        a["crc"] = crc
        if bank is not None:
            bank.seq += 1
            bank.seq &= 0xFF
        else:
            for m, s in zip(packers, ((seq + 1) & 0xFF).tolist()):
                m.seq = s
        if signing is not None:  # the link ids and timestamps as one block, the hash alone per frame
            return signed_frames(signing, a.view(np.uint8).reshape(n, _SIZE))
        return FrameRun(a.tobytes(), _SIZE)  # (the frames as a list would be, none made until asked for)
