"""Whole-fleet codec operations with numpy: the per-tick setpoints of every
rover as frames built from one array, and the CRC of many frames at once.

At 1000 rovers the tick's setpoints cost ~10 us each built one by one
(``GcsEncoder.setpoint``: checks, struct, CRC, header, per call). Here the
fleet's setpoints are one structured array (header + payload per row), the CRC
is computed column by column over all rows (O(frame bytes) numpy calls, not
O(rovers) Python calls), and the rows are cut into bytes. Same bytes as
``MavCodec.setpoint`` (tests/test_protocols_codec_fast.py checks it), each
codec's sequence number advanced, signed with the shared ``Signing`` when the
codecs sign.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from protocols import profile as P
from protocols.mavlink import fleet_v20 as _d

_SP = _d.MAVLink_set_position_target_local_ned_message

#: header (magic .. msgid) + payload of SET_POSITION_TARGET_LOCAL_NED, wire order, little endian
SETPOINT_ROW = np.dtype([
    ("magic", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"), ("seq", "u1"), ("sysid", "u1"),
    ("compid", "u1"), ("msgid", "<u2"), ("msgid_hi", "u1"),
    ("time_boot_ms", "<u4"), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("vx", "<f4"), ("vy", "<f4"), ("vz", "<f4"),
    ("afx", "<f4"), ("afy", "<f4"), ("afz", "<f4"), ("yaw", "<f4"), ("yaw_rate", "<f4"), ("type_mask", "<u2"),
    ("target_system", "u1"), ("target_component", "u1"), ("coordinate_frame", "u1"),
    ("crc", "<u2"),
])
assert SETPOINT_ROW.itemsize == 10 + _SP.unpacker.size + 2 == 65
# the payload's last byte (coordinate_frame, BODY_NED = 8) is never zero: no trailing-zero truncation,
# every setpoint frame has the full 53-byte payload
assert P.MAV_FRAME_BODY_NED != 0


from .crc_rows import _T8, _T16, crc16_rows  # noqa: E402,F401  (the column-wise CRC, shared with batch_slow)


def checked_setpoints(forward_m_s, yaw_rate_rad_s) -> tuple[np.ndarray, np.ndarray]:
    """The setpoint columns as float arrays; ValueError (our own bug) for a value not finite or beyond the
    profile's limits, naming it."""
    fwd = np.asarray(forward_m_s, dtype=float)
    yr = np.asarray(yaw_rate_rad_s, dtype=float)
    if not (np.isfinite(fwd).all() and np.isfinite(yr).all()):
        raise ValueError("forward_m_s and yaw_rate_rad_s must be finite")
    if (np.abs(fwd) > P.SETPOINT_MAX_SPEED_M_S).any():
        raise ValueError(f"forward_m_s {fwd[np.abs(fwd) > P.SETPOINT_MAX_SPEED_M_S][0]} beyond "
                         f"+-{P.SETPOINT_MAX_SPEED_M_S}")
    if (np.abs(yr) > P.SETPOINT_MAX_YAW_RATE_RAD_S).any():
        raise ValueError(f"yaw_rate_rad_s {yr[np.abs(yr) > P.SETPOINT_MAX_YAW_RATE_RAD_S][0]} beyond "
                         f"+-{P.SETPOINT_MAX_YAW_RATE_RAD_S}")
    return fwd, yr


def pack_setpoints(codecs: Sequence, targets: Sequence[int], forward_m_s: np.ndarray, yaw_rate_rad_s: np.ndarray,
                   time_boot_ms: int, target_component: int = P.AUTOPILOT_COMPONENT_ID) -> list[bytes]:
    """One speed + turn-rate setpoint per codec (``codecs[k]`` to ``targets[k]``),
    the frames ``codecs[k].setpoint(target_system=targets[k], forward_m_s=forward_m_s[k],
    yaw_rate_rad_s=yaw_rate_rad_s[k], time_boot_ms=time_boot_ms)`` would return, in
    order, each codec's sequence number advanced. The codecs share their source
    identity's signing (one ``Signing`` or none, as a station's do). A value out of
    range is a bug on our side: ValueError, nothing advanced."""
    n = len(codecs)
    if n == 0:
        return []
    fwd, yr = checked_setpoints(forward_m_s, yaw_rate_rad_s)
    tgt = np.asarray(targets, dtype=np.int64)
    if ((tgt < 0) | (tgt > 255)).any() or not 0 <= int(target_component) <= 255:
        raise ValueError("target_system / target_component must be 0..255")
    first = codecs[0]
    sg = first.signing
    signing = sg if sg is not None and sg.sign_outgoing and first.fast_path else None
    packers = [c._packer for c in codecs]
    a = np.zeros(n, dtype=SETPOINT_ROW)
    a["magic"], a["len"], a["incompat"] = 0xFD, _SP.unpacker.size, 0 if signing is None else 1
    a["seq"] = [m.seq for m in packers]
    a["sysid"], a["compid"] = first.system_id, first.component_id
    a["msgid"], a["msgid_hi"] = _SP.id & 0xFFFF, _SP.id >> 16
    a["time_boot_ms"] = int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS
    a["vx"], a["yaw_rate"] = fwd, yr
    a["type_mask"], a["target_system"], a["target_component"] = P.SPEED_TURN_RATE_TYPE_MASK, tgt, target_component
    a["coordinate_frame"] = P.MAV_FRAME_BODY_NED
    raw = a.view(np.uint8).reshape(n, SETPOINT_ROW.itemsize)
    a["crc"] = crc16_rows(raw[:, 1:63], _SP.crc_extra)
    for m in packers:
        m.seq = (m.seq + 1) % 256
    buf = a.tobytes()
    size = SETPOINT_ROW.itemsize
    frames = [buf[k : k + size] for k in range(0, n * size, size)]
    if signing is not None:
        sign = signing.signature
        frames = [f + sign(f) for f in frames]
    return frames


# ------------------------------------------------------------------ receiving

_GP = _d.MAVLink_global_position_int_message
_GP_ROW = np.dtype([("time_boot_ms", "<u4"), ("lat", "<i4"), ("lon", "<i4"), ("alt", "<i4"), ("relative_alt", "<i4"),
                    ("vx", "<i2"), ("vy", "<i2"), ("vz", "<i2"), ("hdg", "<u2")])
assert _GP_ROW.itemsize == _GP.unpacker.size == 28


def _positions(datas: Sequence[bytes], skip: np.ndarray | None = None):
    """The samples of ``datas`` that begin (after their first ``skip`` bytes, if given) with one
    MAVLink 2 GLOBAL_POSITION_INT frame
    (plain, or signed: the signature is checked later, frame by frame) with a good CRC
    and a position in range: (mask, signed, decoded columns, length of that first frame;
    what follows it is the caller's to feed). Anything else
    (other types, several frames, junk, bad CRC, values the decoder refuses) is left to
    the codec's own path, which counts it."""
    n = len(datas)
    lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
    buf = np.frombuffer(b"".join(datas), dtype=np.uint8)
    if buf.size == 0:
        return np.zeros(n, bool), None, None, None
    starts = np.zeros(n, dtype=np.int64)
    np.cumsum(lens[:-1], out=starts[1:])
    if skip is not None:
        starts, lens = starts + skip, lens - skip
    last = buf.size - 1

    def at(off):
        return buf[np.minimum(starts + off, last)].astype(np.uint32)

    plen, inc = at(1), at(2)
    signed = inc == 1
    ok = ((lens >= 12) & (at(0) == 0xFD) & (inc <= 1) & (at(7) == _GP.id) & (at(8) == 0) & (at(9) == 0)
          & (plen >= 1) & (plen <= _GP_ROW.itemsize) & (lens >= 12 + plen + 13 * signed))
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return ok, None, None, None
    s, pl = starts[idx], plen[idx].astype(np.int64)
    width = 9 + _GP_ROW.itemsize
    # header bytes 1..9 and the payload of every frame, one row each, zero past each frame's payload
    cols = np.arange(width)
    m = buf[np.minimum(s[:, None] + 1 + cols, last)]
    m[cols >= 9 + pl[:, None]] = 0
    # the CRC over each frame's own length: one crc16_rows per payload length present (nearly always one)
    if bool((pl == pl[0]).all()):
        crc = crc16_rows(m[:, : 9 + int(pl[0])], _GP.crc_extra)
    else:
        crc = np.empty(idx.size, dtype=np.uint16)
        for length in np.unique(pl).tolist():
            sel = pl == length
            crc[sel] = crc16_rows(m[sel, : 9 + length], _GP.crc_extra)
    got = buf[s + 10 + pl].astype(np.uint16) | (buf[s + 11 + pl].astype(np.uint16) << 8)
    v = np.ascontiguousarray(m[:, 9:]).view(_GP_ROW).reshape(-1)
    good = (crc == got) & (v["lat"] >= -900_000_000) & (v["lat"] <= 900_000_000) \
        & (v["lon"] >= -1_800_000_000) & (v["lon"] <= 1_800_000_000)
    ok[idx[~good]] = False
    cols_out = position_columns(buf, s[good], v[good])
    flen = np.zeros(n, dtype=np.int64)  # each fast sample's first frame (the position): its length
    flen[ok] = 12 + plen[ok].astype(np.int64) + 13 * signed[ok]
    return ok, signed, cols_out, flen


def position_columns(buf: np.ndarray, s: np.ndarray, v: np.ndarray) -> tuple:
    """The PositionBlock columns (sysid .. heading_rad) of the GLOBAL_POSITION_INT frames starting at
    ``s`` in ``buf`` with payloads ``v`` (``_GP_ROW``), as ``decode._global_position`` converts them."""
    hdg = v["hdg"]
    heading = np.radians(hdg / 100.0) % (2 * np.pi)
    heading[(hdg == 65535) | (hdg > 36000)] = np.nan  # unknown: None in the event
    return (buf[s + 5].astype(np.int64), buf[s + 6].astype(np.int64), v["time_boot_ms"].astype(np.int64),
            v["lat"] / 1e7, v["lon"] / 1e7, v["alt"] / 1000.0, v["relative_alt"] / 1000.0,
            v["vx"] / 100.0, v["vy"] / 100.0, v["vz"] / 100.0, heading)


#: fewer samples than this: one by one (the numpy pass costs about as much as ~10 frames)
BATCH_MIN = 16
#: fewer samples than this: the slow streams one by one (their numpy passes, ~0.2 ms a batch, pay off
#: from a few hundred samples: offline at 1000 rovers, 1 batch a tick: inputs 0.6x; 10: 1.2x)
SLOW_MIN = 256


@dataclass(frozen=True)
class PositionBlock:
    """The GLOBAL_POSITION_INT events of a batch as columns, in arrival order: what
    ``GlobalPosition(sysid[k], compid[k], ...)`` events would hold (``heading_rad``
    NaN for None), ``links[k]`` the link each came in on, ``order[k]`` its sample's
    index in the batch. ``events()`` gives the event objects back."""

    order: np.ndarray
    links: np.ndarray
    sysid: np.ndarray
    compid: np.ndarray
    time_boot_ms: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray
    relative_alt_m: np.ndarray
    vn_m_s: np.ndarray
    ve_m_s: np.ndarray
    vd_m_s: np.ndarray
    heading_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.order)

    def rows(self, start: int, stop: int) -> "PositionBlock":
        """The block's rows ``start:stop`` (arrival order kept)."""
        return PositionBlock(*(getattr(self, f)[start:stop] for f in ("order", "links", *_BLOCK_FIELDS)))

    def events(self) -> list:
        from .events import GlobalPosition

        cols = [getattr(self, f).tolist() for f in _BLOCK_FIELDS]
        hdg = cols[-1]
        cols[-1] = [None if h != h else h for h in hdg]  # NaN: unknown
        return [GlobalPosition(*row) for row in zip(*cols)]


_EMPTY: tuple = ()
_BLOCK_FIELDS = ("sysid", "compid", "time_boot_ms", "lat_deg", "lon_deg", "alt_m", "relative_alt_m", "vn_m_s", "ve_m_s",
                 "vd_m_s", "heading_rad")


def feed_columns(codecs: Sequence, links: Sequence[int], datas: Sequence[bytes],
                 min_batch: int = BATCH_MIN) -> tuple[list[list], PositionBlock | None]:
    """``[codecs[link].feed(data) for link, data in zip(links, datas)]`` for a whole inbox
    at once, with the same counters, the GLOBAL_POSITION_INT samples (nearly all of a big
    fleet's traffic) left out of the per-sample lists and returned as one ``PositionBlock``
    (columns, arrival order; None if there are none): they are checked and decoded with numpy
    over the concatenated bytes (CRC column-wise, fields from one structured view); signed
    ones checked frame by frame in arrival order; every other sample goes through the
    codec's ``feed``. Fewer than ``min_batch`` samples: all one by one (no block).
    (``feed_streams`` with the slow streams as events in their places.)"""
    out, block, _ = feed_streams(codecs, links, datas, min_batch, slow=False)
    return out, block


def _slow_into(out: list, slow, block: PositionBlock | None = None) -> None:
    """A SlowBlock's events (and a PositionBlock's) into the per-sample lists in sample order: the
    slow rows before the sample's position, the position, the rows after it, what the codec decoded."""
    valid = slow.valid
    evs = slow.events()
    by_sample: dict[int, tuple[list, list]] = {}
    for k, lead, ev in zip(slow.order[valid].tolist(), slow.lead[valid].tolist(), evs):
        by_sample.setdefault(k, ([], []))[0 if lead else 1].append(ev)
    pos = {} if block is None else dict(zip(block.order.tolist(), block.events()))
    for k in by_sample.keys() | pos.keys():
        pre, post = by_sample.get(k, ((), ()))
        p = pos.get(k)
        out[k] = [*pre, *(() if p is None else (p,)), *post, *out[k]]


def feed_streams(codecs: Sequence, links: Sequence[int], datas: Sequence[bytes], min_batch: int = BATCH_MIN,
                 slow: bool = True) -> tuple[list, PositionBlock | None, object]:
    """``feed_columns`` with, on plain datagram codecs, the slow streams (HEARTBEAT, ATTITUDE,
    LOCAL_POSITION_NED, SYS_STATUS) that lead a sample or follow its position also as columns
    (``protocols.codec.batch_slow.SlowBlock``, arrival order; None if none; ``slow`` False: not
    taken): returns (per-sample events the codecs decoded, PositionBlock or None, SlowBlock or None).
    A sample's events come in this order: its position, its SlowBlock rows, its list."""
    if len(datas) < min_batch:
        return [codecs[link].feed(data) for link, data in zip(links, datas)], None, None
    slow = slow and len(datas) >= SLOW_MIN
    pre, lead_block = _lead_slow(codecs, links, datas) if slow else (None, None)
    ok, signed, cols, flen = _positions(datas, pre)
    if cols is None:
        if lead_block is not None:  # (a batch without positions: the rare case, one by one)
            _uncount(codecs, lead_block)
        return [codecs[link].feed(data) for link, data in zip(links, datas)], None, None
    if pre is not None:
        flen = flen + pre  # each fast sample's position frame: where it ends in the sample
    out: list = [_EMPTY] * len(datas)  # a block's samples and refused ones: no events (one shared empty tuple)
    tail = np.fromiter(map(len, datas), dtype=np.int64, count=len(datas)) > flen  # frames after the position
    fast = np.flatnonzero(ok)
    link_a = np.asarray(links, dtype=np.int64)
    fl = link_a[fast].tolist()
    # a plain position on a plain datagram link: counted in bulk below; anything else in arrival order
    plain = np.fromiter(((c := codecs[link]).signing is None and c.datagrams and c.fast_path for link in fl),
                        dtype=bool, count=len(fl)) & ~signed[fast] & ~tail[fast]
    keep = plain.copy()
    mid = _GP.id
    rest = np.ones(len(datas), dtype=bool)
    rest[fast[plain]] = False
    row_of = np.full(len(datas), -1, dtype=np.int64)
    row_of[fast] = np.arange(len(fast))
    src, comp = cols[0], cols[1]
    skip, block_slow = (_slow_parts(codecs, links, datas, np.flatnonzero(rest), row_of, signed, flen) if slow
                        else ({}, None))
    if lead_block is not None:
        block_slow = lead_block if block_slow is None else _joined(lead_block, block_slow)
    for k in np.flatnonzero(rest).tolist():
        codec = codecs[links[k]]
        r = int(row_of[k])
        at = skip.get(k, 0)  # bytes of the sample taken as slow-stream columns (after its position)
        lead = 0 if pre is None else int(pre[k])  # and before it
        if r < 0:
            if lead < len(datas[k]):
                out[k] = codec.feed(datas[k][lead:] if lead else datas[k])
            continue
        sg = codec.signing
        # (a datagram codec never holds bytes between two feeds: Receiver.feed drops a cut frame's rest)
        if not (codec.datagrams and codec.fast_path) or (signed[k] and sg is None) or (sg is not None and not signed[k]):
            out[k] = codec.feed(datas[k][lead:] if lead else datas[k])  # the codec's own path (pymavlink checks
            continue  # signed frames without a key)
        data, end = datas[k], int(flen[k]) + at
        if sg is not None and codec._signature_drop(data[lead:end], int(src[r]), int(comp[r]), mid):
            if end < len(data):
                out[k] = codec.feed(data[end:])
            continue
        n = codec._n
        n["frames"] += 1
        n["events"] += 1
        keep[r] = True
        if end < len(data):  # the frames after the position: the codec's own path (their events after it)
            out[k] = codec.feed(data[end:])
    rows = np.flatnonzero(keep)
    if rows.size == 0:
        return out, None, block_slow
    uniq, counts = np.unique(link_a[fast[rows[plain[rows]]]], return_counts=True)
    for link, c in zip(uniq.tolist(), counts.tolist()):
        n = codecs[link]._n
        n["frames"] += c
        n["events"] += c
    block = PositionBlock(fast[rows], link_a[fast[rows]], *(c[rows] for c in cols))
    return out, block, block_slow


SLOW_MSGIDS = np.array([_d.MAVLINK_MSG_ID_HEARTBEAT, _d.MAVLINK_MSG_ID_SYS_STATUS, _d.MAVLINK_MSG_ID_ATTITUDE,
                        _d.MAVLINK_MSG_ID_LOCAL_POSITION_NED], dtype=np.uint8)  # (all < 256)


def _plain(codec) -> bool:
    """A codec whose slow streams the columns may take: plain datagrams, the fast path, nothing held."""
    return codec.signing is None and codec.datagrams and codec.fast_path and not codec._parser.buf_len()


def _lead_slow(codecs, links, datas):
    """The slow-stream frames that begin the samples of plain codecs (e.g. a heartbeat before the
    position): (bytes taken per sample, SlowBlock of those rows with ``lead`` set, counted) or (None, None)."""
    from .batch_slow import count_frames, decode_groups, leading_frames

    n = len(datas)
    lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
    buf = np.frombuffer(b"".join(datas), dtype=np.uint8)
    if buf.size == 0:
        return None, None
    starts = np.zeros(n, dtype=np.int64)
    np.cumsum(lens[:-1], out=starts[1:])
    head = buf[np.minimum(starts[:, None] + np.array([0, 7, 8, 9]), buf.size - 1)]
    cand = ((lens >= 12) & (head[:, 0] == 0xFD) & np.isin(head[:, 1], SLOW_MSGIDS) & (head[:, 2] == 0)
            & (head[:, 3] == 0))  # a slow-stream frame first: the only samples worth a look
    ks = [k for k in np.flatnonzero(cand).tolist() if _plain(codecs[links[k]])]
    if not ks:
        return None, None
    groups, used = leading_frames([datas[k] for k in ks])
    ks_a = np.asarray(ks, dtype=np.int64)
    block = decode_groups(groups, ks_a, np.asarray(links, dtype=np.int64)[ks_a], lead=True)
    if block is None:
        return None, None
    count_frames(codecs, block)
    pre = np.zeros(len(datas), dtype=np.int64)
    pre[ks_a] = used
    return pre, block


def _uncount(codecs, block) -> None:
    from .batch_slow import count_frames

    count_frames(codecs, block, -1)


def _joined(a, b):
    """Two SlowBlocks as one, arrival order (a sample's leading rows before its later ones)."""
    from .batch_slow import joined

    return joined(a, b)


def _slow_parts(codecs, links, datas, rest, row_of, signed, flen):
    """The slow-stream frames that lead the samples ``rest`` of plain datagram codecs (after the
    sample's position, if it has one the columns take): (sample -> bytes taken after the position
    or from the start, SlowBlock or None), the codecs' counters of those frames counted."""
    from .batch_slow import count_frames, decode_groups, leading_frames

    ks, parts = [], []
    for k in rest.tolist():
        r = int(row_of[k])
        if r < 0 or signed[k] or not _plain(codecs[links[k]]):
            continue  # (no position: its leading frames were taken already; a signed one: pymavlink's path)
        part = datas[k][int(flen[k]):]
        if len(part) >= 12:
            ks.append(k)
            parts.append(part)
    if not parts:
        return {}, None
    groups, used = leading_frames(parts)
    ks_a = np.asarray(ks, dtype=np.int64)
    block = decode_groups(groups, ks_a, np.asarray(links, dtype=np.int64)[ks_a])
    if block is None:
        return {}, None
    count_frames(codecs, block)
    return {k: u for k, u in zip(ks, used.tolist()) if u}, block


def feed_many(codecs: Sequence, links: Sequence[int], datas: Sequence[bytes], min_batch: int = BATCH_MIN,
              slow: bool = True) -> list[list]:
    """``[codecs[link].feed(data) for link, data in zip(links, datas)]`` with the same
    events and the same counters, for a whole inbox of datagrams at once (``feed_columns``
    with the positions as events in their places)."""
    out, block, slow = feed_streams(codecs, links, datas, min_batch, slow)
    out = [list(evs) if evs is _EMPTY else evs for evs in out]
    if slow is not None:
        _slow_into(out, slow, block)
    elif block is not None:
        for k, ev in zip(block.order.tolist(), block.events()):
            out[k] = [ev, *out[k]]  # the position first, then what followed it in the sample
    return out


# ------------------------------------------------------------------ setpoints received (the rover's side)

_SP_ROW_SIGNED = 13  # bytes of a MAVLink 2 signature after the CRC


def setpoint_frames(datas: Sequence[bytes]):
    """The samples of ``datas`` that are exactly one MAVLink 2 SET_POSITION_TARGET_LOCAL_NED
    frame as ``pack_setpoints`` makes them (the full 53-byte payload, plain or signed: the
    signature is the caller's to check, frame by frame), with a good CRC and the canonical
    speed + turn-rate shape the decoder passes unchanged: type_mask SPEED_TURN_RATE_TYPE_MASK,
    an accepted frame, vy = vz = 0, vx and yaw_rate finite and within the profile's bounds.
    Returns ``(mask, signed, cols)``: cols = (sysid, compid, target_system, time_boot_ms,
    vx_m_s, yaw_rate_rad_s) of the masked samples as arrays (float64 for the speeds, the
    float32 wire values exactly). Anything else is left to the codec's own path, which counts it."""
    n = len(datas)
    size = SETPOINT_ROW.itemsize
    lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
    cand = (lens == size) | (lens == size + _SP_ROW_SIGNED)
    if not cand.any():
        return cand, None, None
    buf = np.frombuffer(b"".join(datas), dtype=np.uint8)
    starts = np.zeros(n, dtype=np.int64)
    np.cumsum(lens[:-1], out=starts[1:])
    idx = np.flatnonzero(cand)
    rows = buf[starts[idx][:, None] + np.arange(size)]
    a = rows.view(SETPOINT_ROW).reshape(-1)
    signed = a["incompat"] == 1
    ok = ((a["magic"] == 0xFD) & (a["len"] == _SP.unpacker.size) & (a["msgid"] == _SP.id) & (a["msgid_hi"] == 0)
          & (signed == (lens[idx] == size + _SP_ROW_SIGNED)) & ((a["incompat"] == 0) | signed))
    ok &= crc16_rows(rows[:, 1:63], _SP.crc_extra) == a["crc"]
    vx, yr = a["vx"].astype(np.float64), a["yaw_rate"].astype(np.float64)
    with np.errstate(invalid="ignore"):
        ok &= ((a["type_mask"] == P.SPEED_TURN_RATE_TYPE_MASK)
               & np.isin(a["coordinate_frame"], sorted(P.SETPOINT_ACCEPTED_FRAMES))
               & (a["vy"] == 0) & (a["vz"] == 0)
               & (np.abs(vx) <= P.SETPOINT_MAX_SPEED_M_S) & (np.abs(yr) <= P.SETPOINT_MAX_YAW_RATE_RAD_S))
    mask = np.zeros(n, dtype=bool)
    mask[idx[ok]] = True
    sig = np.zeros(n, dtype=bool)
    sig[idx] = signed
    a = a[ok]
    cols = (a["sysid"].astype(np.int64), a["compid"].astype(np.int64), a["target_system"].astype(np.int64),
            a["time_boot_ms"].astype(np.int64), vx[ok], yr[ok])
    return mask, sig, cols


# ------------------------------------------------------------------ positions sent (the rover's side)

_GP_FRAME = np.dtype([("magic", "u1"), ("len", "u1"), ("incompat", "u1"), ("compat", "u1"), ("seq", "u1"),
                      ("sysid", "u1"), ("compid", "u1"), ("msgid", "<u2"), ("msgid_hi", "u1"),
                      *_GP_ROW.descr, ("crc", "<u2")])
assert _GP_FRAME.itemsize == 12 + _GP_ROW.itemsize


def pack_positions(system_ids, component_id: int, seqs, time_boot_ms: int, lat_deg, lon_deg, alt_m: float,
                   vn_m_s, ve_m_s, heading_rad, signed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Unsigned GLOBAL_POSITION_INT frames, one per row, as ``RoverEncoder.global_position_int``
    packs them (relative_alt and vd 0) with sequence numbers ``seqs``, from arrays. Only rows
    whose frame keeps the full 28-byte payload (heading >= 2.56 deg: its last byte nonzero)
    and whose values are finite and in range are packed here: returns (mask of those rows,
    their frames as (rows, 39) uint8); the caller packs the others one by one (which also raises
    on bad values). ``signed``: incompat_flags IFLAG_SIGNED (the CRC covers it), for
    ``signing_batch.sign_rows`` to append the signature blocks to."""
    lat, lon = np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float)
    vn, ve, yaw = (np.asarray(a, dtype=float) for a in (vn_m_s, ve_m_s, heading_rad))
    with np.errstate(invalid="ignore"):
        ok = (np.isfinite(lat) & np.isfinite(lon) & np.isfinite(vn) & np.isfinite(ve) & np.isfinite(yaw)
              & (np.abs(lat) <= 90.0) & (np.abs(lon) <= 180.0) & bool(np.isfinite(alt_m)))
        hdg = np.where(ok, np.round(np.degrees(np.mod(yaw, 2 * np.pi)) * 100), 0.0) % 36000
    ok &= hdg >= 256
    k = np.flatnonzero(ok)
    a = np.zeros(len(k), dtype=_GP_FRAME)
    a["magic"], a["len"], a["incompat"] = 0xFD, _GP_ROW.itemsize, 1 if signed else 0
    a["seq"] = np.asarray(seqs, dtype=np.int64)[k] % 256
    a["sysid"], a["compid"] = np.asarray(system_ids, dtype=np.int64)[k], component_id
    a["msgid"], a["msgid_hi"] = _GP.id & 0xFFFF, _GP.id >> 16
    a["time_boot_ms"] = int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS
    a["lat"], a["lon"] = np.round(lat[k] * 1e7), np.round(lon[k] * 1e7)
    a["alt"] = round(alt_m * 1000)
    a["vx"] = np.clip(np.round(vn[k] * 100), -32768, 32767)
    a["vy"] = np.clip(np.round(ve[k] * 100), -32768, 32767)
    a["hdg"] = hdg[k]
    size = _GP_FRAME.itemsize
    raw = a.view(np.uint8).reshape(len(k), size)
    a["crc"] = crc16_rows(raw[:, 1:size - 2], _GP.crc_extra)
    return ok, raw


# ------------------------------------------------------------------ the GCS's heartbeat to every link

_HB_TABLES: dict[tuple, list[bytes]] = {}  # (sysid, compid, signed) -> the frame for each sequence number


def _heartbeat_table(sysid: int, compid: int, signed: bool) -> list[bytes]:
    """The GCS HEARTBEAT frame (``GcsEncoder.gcs_heartbeat``) for every sequence number 0..255, before
    its signature (``signed``: incompat_flags 1)."""
    from .fastpath import CRC, FAST, HEADER_V2, crc16

    hb = _d.MAVLink_heartbeat_message
    payload = hb.unpacker.pack(0, P.MAV_TYPE_GCS, P.MAV_AUTOPILOT_INVALID, 0, P.MAV_STATE_ACTIVE, 3)
    assert payload[-1] != 0  # (the version byte: never a truncated payload)
    out = []
    for seq in range(256):
        body = HEADER_V2.pack(0xFD, len(payload), int(signed), 0, seq, sysid, compid, hb.id, 0) + payload
        out.append(body + CRC.pack(crc16(body[1:] + FAST[hb.id][2])))
    return out


def gcs_heartbeats(codecs: Sequence) -> list[bytes]:
    """``[c.gcs_heartbeat() for c in codecs]`` (same bytes, each codec's sequence number advanced, signed
    with the shared Signing's next timestamps in order) from a table per source id and sequence number,
    when the codecs share their identity and signing and speak the fast path (a station's do); else
    one by one."""
    if not codecs:
        return []
    first = codecs[0]
    sg = first.signing
    ident = (first.system_id, first.component_id)
    if not all(c.fast_path and c.signing is sg and (c.system_id, c.component_id) == ident for c in codecs):
        return [c.gcs_heartbeat() for c in codecs]
    signing = sg if sg is not None and sg.sign_outgoing else None
    key = (*ident, signing is not None)
    table = _HB_TABLES.get(key)
    if table is None:
        table = _HB_TABLES[key] = _heartbeat_table(*key)
    packers = [c._packer for c in codecs]
    frames = [table[m.seq] for m in packers]
    for m in packers:
        m.seq = (m.seq + 1) % 256
    if signing is not None:  # (one length: the table's frames as rows, signed in one block)
        from .signing_batch import signed_frames

        return signed_frames(signing, np.frombuffer(b"".join(frames), dtype=np.uint8).reshape(len(frames), -1))
    return frames
