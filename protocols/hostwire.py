"""The payload of a rover-host sample (``fleet/F/host/H/mavlink/up|down``, protocols.keys),
schema "host-frames/2": the datagrams of several rovers in one Zenoh sample.

A rover host (a sim process with many rovers, a bridge in front of a multi-vehicle radio
network) and the GCS exchange ONE sample per tick and direction instead of one per rover.
Each record is what one sample on the rover's own key (``rover/<sysid>/mavlink/up|down``)
would have carried: whole MAVLink frames, as the sender packed them. The record's tag names
the rover link, as the per-rover key did; the frames inside are checked against it exactly as
on a per-rover key (the GCS fleet counts a frame of another sysid, ``foreign_sysid``; a rover
acts only on frames for itself). A receiver takes only records tagged with one of the host's
configured rovers and counts the others (``demux``). Wire layout, little endian::

    u8   version (2)
    u16  n, the number of records (1..65535; a sysid may repeat: records keep their order)
    n x u8   sysid of each record (1..255)
    n x u16  length of each record
    the n records' bytes, one after the other
    u32  CRC-32 (zlib.crc32) of everything before it

The lengths make splitting a column operation (numpy over the table), not a walk over
frame headers. The CRC-32 (version 2, session 7) is there because a table that does not
describe its own body puts one rover's frames on another rover's link: in the 5000-rover runs
of session 4, records of host samples carried the frames of rovers 3 to 86 places before them
in the table (docs/host-backlog.md: the sender packs table and body from one list, the receiver
splits one bytes object, so by elimination the bytes changed on the way; not reproduced). The
MAVLink CRC of each frame cannot see it (the frames are whole, in the wrong record); the sample's
CRC does: such a sample is dropped whole and counted ``corrupted``. ~10-20 us per 25 kB sample
each way. Both ends must speak the same version (a host-frames/1 sample is ``malformed`` here).
No I/O here.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

from protocols.profile import SYSID_MAX, SYSID_MIN
from protocols.records import Records

SCHEMA = "host-frames/2"
VERSION = 2
_HEAD = 3
_CRC = 4
MAX_RECORDS = 0xFFFF
MAX_RECORD_BYTES = 0xFFFF


def pack(sysids: Sequence[int], datas: Sequence[bytes]) -> bytes:
    """One host sample from per-rover datagrams (``datas[k]`` for rover ``sysids[k]``), in order.
    Bad arguments are our own bug: ValueError."""
    n = len(datas)
    if n != len(sysids) or not 0 < n <= MAX_RECORDS:
        raise ValueError(f"host-frames/2: {len(sysids)} sysids for {n} records (1..{MAX_RECORDS})")
    ids = np.asarray(sysids, dtype=np.int64)
    lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
    if ((ids < SYSID_MIN) | (ids > SYSID_MAX)).any() or (lens > MAX_RECORD_BYTES).any():
        raise ValueError("host-frames/2: sysids must be 1..255 and records at most 65535 bytes")
    head = bytes((VERSION, n & 0xFF, n >> 8))
    body = b"".join((head, ids.astype(np.uint8).tobytes(), lens.astype("<u2").tobytes(), *datas))
    return body + zlib.crc32(body).to_bytes(_CRC, "little")


def pack_parts(sysids: Sequence[int], parts: Sequence) -> bytes:
    """``pack(sysids, [record for part in parts for record in part])``, the same bytes, where a part is
    a sequence of records or a run of equal-length records in one buffer (a ``FrameRun`` of
    protocols.codec.frame_run: ``size`` and ``joined()``), taken whole: its records are neither made
    nor measured one by one (a rover host's share of the tick's setpoints, docs/scale.md session 8)."""
    lens, bodies = [], []
    for part in parts:
        joined = getattr(part, "joined", None)
        if joined is None:
            lens.append(np.fromiter(map(len, part), dtype=np.int64, count=len(part)))
            bodies += part
        else:
            lens.append(np.full(len(part), part.size, dtype=np.int64))
            bodies.append(joined())
    lens_a = np.concatenate(lens) if lens else np.zeros(0, dtype=np.int64)
    n = lens_a.size
    if n != len(sysids) or not 0 < n <= MAX_RECORDS:
        raise ValueError(f"host-frames/2: {len(sysids)} sysids for {n} records (1..{MAX_RECORDS})")
    ids = np.asarray(sysids, dtype=np.int64)
    if ((ids < SYSID_MIN) | (ids > SYSID_MAX)).any() or (lens_a > MAX_RECORD_BYTES).any():
        raise ValueError("host-frames/2: sysids must be 1..255 and records at most 65535 bytes")
    head = bytes((VERSION, n & 0xFF, n >> 8))
    body = b"".join((head, ids.astype(np.uint8).tobytes(), lens_a.astype("<u2").tobytes(), *bodies))
    return body + zlib.crc32(body).to_bytes(_CRC, "little")


class CorruptSample(ValueError):
    """A host sample whose CRC-32 does not match its bytes (changed on the way)."""


def unpack(payload: bytes) -> tuple[np.ndarray, list[bytes]]:
    """``(sysids, datas)`` of a host sample; ValueError naming what is wrong (the peer's junk:
    the caller counts it). The records are ``bytes`` of their own: a payload handed as a view of
    a receive buffer (memoryview, bytearray) is copied first, so a later sample refilling that
    buffer never changes records already taken (tests/test_host_backlog.py)."""
    payload, ids, starts, lens = _table(payload)
    ends = starts + lens
    return ids, [payload[a:b] for a, b in zip(starts.tolist(), ends.tolist())]


def _table(payload: bytes) -> tuple[bytes, np.ndarray, np.ndarray, np.ndarray]:
    """``unpack``'s checks; (payload as bytes, sysids, record starts, record lengths)."""
    if payload.__class__ is not bytes:
        payload = bytes(payload)
    size = len(payload) - _CRC
    if size < _HEAD or payload[0] != VERSION:
        raise ValueError("not a host-frames/2 sample")
    if zlib.crc32(memoryview(payload)[:size]) != int.from_bytes(payload[size:], "little"):
        raise CorruptSample(f"host-frames/2: CRC-32 mismatch over {size} bytes (the sample changed on the way)")
    n = payload[1] | payload[2] << 8
    body = _HEAD + 3 * n
    if n == 0 or size < body:
        raise ValueError(f"host-frames/2: {n} records need a {body}-byte table, sample has {size} bytes")
    ids = np.frombuffer(payload, dtype=np.uint8, count=n, offset=_HEAD).astype(np.int64)
    lens = np.frombuffer(payload, dtype="<u2", count=n, offset=_HEAD + n).astype(np.int64)
    ends = np.cumsum(lens) + body
    if int(ends[-1]) != size:
        raise ValueError(f"host-frames/2: records of {int(ends[-1]) - body} bytes, sample carries {size - body}")
    if (ids < SYSID_MIN).any():
        raise ValueError("host-frames/2: sysid 0 in the record table")
    return payload, ids, ends - lens, lens


def slot_table(slot_of_sysid: dict[int, int]) -> np.ndarray:
    """A lookup array sysid -> slot (-1: not one of the host's rovers) for :func:`demux`."""
    t = np.full(SYSID_MAX + 1, -1, dtype=np.int64)
    for s, i in slot_of_sysid.items():
        t[s] = i
    return t


def demux(payload: bytes, table: np.ndarray, counts: dict[str, int]) -> tuple[list[int], list[bytes]]:
    """The records of a host sample whose sysid is one of the host's (``table``, see
    :func:`slot_table`) as ``(slots, datas)`` in order; the others are dropped and counted in
    ``counts`` by reason: ``malformed`` (the whole sample), ``corrupted`` (the whole sample: its
    CRC-32 does not match), ``foreign_rover`` (a record for a rover that is not on this host),
    ``samples`` and ``records`` taken."""
    try:
        ids, datas = unpack(payload)
    except CorruptSample:
        counts["corrupted"] += 1
        return [], []
    except ValueError:
        counts["malformed"] += 1
        return [], []
    counts["samples"] += 1
    slots = table[ids]
    good = slots >= 0
    n_bad = len(datas) - int(np.count_nonzero(good))
    counts["records"] += len(datas) - n_bad
    if not n_bad:
        return slots.tolist(), datas
    counts["foreign_rover"] += n_bad
    keep = np.flatnonzero(good).tolist()
    return slots[keep].tolist(), [datas[k] for k in keep]


def demux_records(payload: bytes, table: np.ndarray, counts: dict[str, int]) -> tuple[list[int], Records]:
    """:func:`demux` with the records left in the sample: ``(slots, Records)`` (protocols.records),
    the same slots, records, order and counters."""
    try:
        payload, ids, starts, lens = _table(payload)
    except CorruptSample:
        counts["corrupted"] += 1
        return [], Records()
    except ValueError:
        counts["malformed"] += 1
        return [], Records()
    counts["samples"] += 1
    slots = table[ids]
    good = slots >= 0
    n_bad = len(ids) - int(np.count_nonzero(good))
    counts["records"] += len(ids) - n_bad
    if n_bad:
        counts["foreign_rover"] += n_bad
        slots, starts, lens = slots[good], starts[good], lens[good]
    return slots.tolist(), Records.in_buffer(payload, starts, lens)


def new_counts() -> dict[str, int]:
    """The counters :func:`demux` fills."""
    return {"samples": 0, "records": 0, "malformed": 0, "corrupted": 0, "foreign_rover": 0}
