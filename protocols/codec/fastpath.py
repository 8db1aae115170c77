"""The fast path: HEARTBEAT, GLOBAL_POSITION_INT and SET_POSITION_TARGET_LOCAL_NED
(and the slow status streams ATTITUDE, LOCAL_POSITION_NED, SYS_STATUS) as plain MAVLink 2 frames decoded and packed with struct and pymavlink's own
CRC instead of pymavlink's per-byte parser and message objects. Same events,
same counters, same bytes (tests/test_protocols_codec_fast.py checks it
against pymavlink)."""

from __future__ import annotations

import struct
from collections import namedtuple
from collections.abc import Callable

from protocols.mavlink import fleet_v20 as _d

class _FastMsg:
    """Mixin for the fast path's light message objects (namedtuples with the
    dialect's field names in wire order): what the receiver's ``deliver`` asks of a message."""

    __slots__ = ()
    _type = ""

    def get_type(self) -> str:
        return self._type


def _fast_spec(msgtype):
    nt = namedtuple(msgtype.msgname.title().replace("_", ""), msgtype.ordered_fieldnames)
    cls = type(nt.__name__, (nt, _FastMsg), {"__slots__": (), "_type": msgtype.msgname})
    return cls, msgtype.unpacker.size, bytes((msgtype.crc_extra,))


#: The fast path: message id -> (light message class, payload size, crc_extra)
#: for the frames that make up nearly all traffic at fleet scale (per rover
#: and tick: GLOBAL_POSITION_INT up, the setpoint down; HEARTBEAT at 1 Hz).
#: pymavlink's ``parse_char`` costs ~20 us per frame in pure Python; struct +
#: pymavlink's own CRC ~3 us. Only MAVLink 2 frames (plain, or signed when the
#: codec checks signatures) of messages without arrays or strings; everything else, and any
#: frame whose CRC fails, goes through pymavlink unchanged. Same events, same
#: counters (tests/test_protocols_codec_fast.py checks it against pymavlink).
FAST_TYPES = (_d.MAVLink_heartbeat_message, _d.MAVLink_global_position_int_message,
              _d.MAVLink_set_position_target_local_ned_message,
              # the slow (1 Hz) status streams: at 1000 rovers ~300 frames per tick, ~3x dearer each through
              # pymavlink (parse and pack) than the tick-rate ones here, on both ends
              _d.MAVLink_attitude_message, _d.MAVLink_local_position_ned_message, _d.MAVLink_sys_status_message)
FAST: dict[int, tuple] = {t.id: _fast_spec(t) for t in FAST_TYPES}
UNPACK: dict[int, Callable] = {t.id: t.unpacker.unpack for t in FAST_TYPES}
assert all(sum(t.lengths) == len(t.lengths) for t in FAST_TYPES)  # no arrays: wire tuple = fields


HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bit)
CRC = struct.Struct("<H")


def declared_order(msgtype, wire_values):
    """Wire-order values -> the generated constructor's (declared) order."""
    by_name = dict(zip(msgtype.ordered_fieldnames, wire_values))
    return [by_name[f] for f in msgtype.fieldnames]


def crc16(buf: bytes) -> int:
    """CRC-16/MCRF4XX of ``buf`` (header + payload + crc_extra), pymavlink's own."""
    return _d.x25crc(buf).crc



def decode_fast(data: bytes, deliver: Callable, events: list, drop: Callable | None = None) -> int:
    """Decode the leading run of MAVLink 2 frames of the hot types in ``data``,
    handing each to ``deliver(mid, msg, src, comp, events)``; return the offset
    of the first byte it does not handle (a frame start of another type, a bad
    CRC, a cut frame, junk: pymavlink takes over from there).

    ``drop``: None without signing (then only plain frames, incompat_flags 0,
    are handled here; signed ones go to pymavlink); else the codec's signature
    check ``drop(frame, src, comp, mid) -> bool`` (True: refused and counted),
    and plain and signed frames are both handled."""
    i, end_all = 0, len(data)
    fast, crc, unpack = FAST, crc16, UNPACK
    max_flags = 0 if drop is None else 1
    while i + 12 <= end_all and data[i] == 0xFD and data[i + 2] <= max_flags:  # magic, incompat_flags
        mid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        spec = fast.get(mid)
        if spec is None:
            break
        plen = data[i + 1]
        end = i + 12 + plen
        frame_end = end + (13 if data[i + 2] else 0)
        if frame_end > end_all:
            break
        cls, size, extra = spec
        if crc(data[i + 1 : end - 2] + extra) != data[end - 2] | (data[end - 1] << 8):
            break
        if drop is not None and drop(data[i:frame_end], data[i + 5], data[i + 6], mid):
            i = frame_end
            continue
        payload = data[i + 10 : end - 2]
        if plen < size:
            payload += bytes(size - plen)  # MAVLink 2 trailing-zero truncation
        elif plen > size:
            payload = payload[:size]  # as pymavlink: bytes past the known fields are ignored
        deliver(mid, cls._make(unpack[mid](payload)), data[i + 5], data[i + 6], events)
        i = frame_end
    return i


def pack_fast(mav, msgtype, wire_values, signing=None) -> bytes:
    """The frame pymavlink's ``msg.pack(mav)`` makes for a fast-path type
    (MAVLink 2, trailing zeros of the payload stripped, at least one byte kept,
    CRC with crc_extra), built with struct; advances ``mav.seq``. With
    ``signing`` (a ``signing.Signing``), signed with its key and next timestamp,
    as pymavlink signs with ``mav.signing``."""
    payload = msgtype.unpacker.pack(*wire_values).rstrip(b"\0") or b"\0"
    mid = msgtype.id
    flags = 0 if signing is None else 1
    head = HEADER_V2.pack(0xFD, len(payload), flags, 0, mav.seq, mav.srcSystem, mav.srcComponent, mid & 0xFFFF,
                          mid >> 16)
    mav.seq = (mav.seq + 1) % 256
    body = head + payload
    frame = body + CRC.pack(crc16(body[1:] + FAST[mid][2]))
    if signing is None:
        return frame
    return frame + signing.signature(frame)
