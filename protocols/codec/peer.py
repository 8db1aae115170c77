"""Who is at the other end of a datagram link: does a datagram carry a real
HEARTBEAT of the rover we expect (CRC good, sysid right, and signed with our
key when signing is on)? Used by a ``udpin://`` link to lock to its rover's
address. Sans-I/O and stateless: it does not touch a codec's replay bookkeeping
(the codec still checks every frame, timestamps included)."""

from __future__ import annotations

import hashlib
import hmac

from protocols.mavlink import fleet_v20 as _d

from .fastpath import crc16
from .signing import IFLAG_SIGNED, SIGNATURE_BLOCK_LEN

_HB_EXTRA = bytes((_d.MAVLink_heartbeat_message.crc_extra,))


def has_heartbeat_of(data: bytes, sysid: int, key: bytes | None = None) -> bool:
    """True when the whole frames at the start of ``data`` include a HEARTBEAT
    from ``sysid`` with a good CRC and, with ``key``, a good signature (MAVLink 2
    only then; without a key a MAVLink 1 HEARTBEAT counts too)."""
    i, n = 0, len(data)
    while key is None and i + 8 <= n and data[i] == 0xFE:  # MAVLink 1: no signing
        end = i + 8 + data[i + 1]
        if end > n:
            return False
        if data[i + 5] == 0 and data[i + 3] == sysid and crc16(data[i + 1 : end - 2] + _HB_EXTRA) == int.from_bytes(
                data[end - 2 : end], "little"):
            return True
        i = end
    while i + 12 <= n and data[i] == 0xFD:
        plen, flags = data[i + 1], data[i + 2]
        end = i + 12 + plen
        frame_end = end + (SIGNATURE_BLOCK_LEN if flags & IFLAG_SIGNED else 0)
        if frame_end > n:
            return False
        mid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        if mid == 0 and data[i + 5] == sysid and crc16(data[i + 1 : end - 2] + _HB_EXTRA) == int.from_bytes(
                data[end - 2 : end], "little"):
            if key is None:
                return True
            if flags & IFLAG_SIGNED and hmac.compare_digest(
                    hashlib.sha256(key + data[i : frame_end - 6]).digest()[:6], data[frame_end - 6 : frame_end]):
                return True
        i = frame_end
    return False


def _target_offsets() -> dict[int, int]:
    """message id -> byte offset of ``target_system`` in its payload (wire order)."""
    import re
    import struct

    out = {}
    for mid, t in _d.mavlink_map.items():
        if "target_system" not in t.ordered_fieldnames:
            continue
        tokens = re.findall(r"(\d*)([a-zA-Z?])", t.unpacker.format.lstrip("<"))
        if len(tokens) != len(t.ordered_fieldnames):
            continue  # not one token per field: leave the message unfiltered
        off = 0
        for name, (count, code) in zip(t.ordered_fieldnames, tokens):
            if name == "target_system":
                out[mid] = off
                break
            off += struct.calcsize("<" + (count or "") + code)
    return out


TARGET_OFFSET = _target_offsets()


def target_system_of(frame: bytes) -> int | None:
    """The ``target_system`` of one whole MAVLink frame (0 = broadcast, also when
    MAVLink 2 cut it off as a trailing zero), or None for a message without one."""
    if frame[0] == 0xFD:
        mid, head, plen = frame[7] | (frame[8] << 8) | (frame[9] << 16), 10, frame[1]
    elif frame[0] == 0xFE:
        mid, head, plen = frame[5], 6, frame[1]
    else:
        return None
    off = TARGET_OFFSET.get(mid)
    if off is None:
        return None
    return frame[head + off] if off < plen else 0
