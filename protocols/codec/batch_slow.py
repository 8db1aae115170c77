"""The slow streams of a whole inbox as columns: HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED and
SYS_STATUS frames (at 1000 rovers ~400 per 100 ms tick, most of them riding in a rover's sample
after its GLOBAL_POSITION_INT) checked and decoded with numpy over the concatenated bytes, frame
position by frame position, instead of one ``decode_fast`` + event object each.

``leading_frames(parts)`` takes the leading run of such plain MAVLink 2 frames of every part (a
sample, or what follows its position) and says where each part's rest begins: the caller feeds
that rest to the part's codec, which takes over exactly where ``decode_fast`` would have been
(a frame of another type, a signed frame, a bad CRC, a cut frame, junk), so events and counters
are the codec's own (tests/test_slow_columns.py checks it against the codec, and the fleet state
against the events path). Only for plain datagram codecs (no signing, no bytes held between feeds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocols.mavlink import fleet_v20 as _d

from .crc_rows import crc16_rows

_HB = _d.MAVLink_heartbeat_message
_ATT = _d.MAVLink_attitude_message
_LPN = _d.MAVLink_local_position_ned_message
_SYS = _d.MAVLink_sys_status_message

#: row kinds of a SlowBlock
ATTITUDE, LOCAL_POSITION, SYS_STATUS, HEARTBEAT = 0, 1, 2, 3
_TYPES = {ATTITUDE: _ATT, LOCAL_POSITION: _LPN, SYS_STATUS: _SYS, HEARTBEAT: _HB}
_NP = {"I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1", "f": "<f4"}


def _wire_dtype(msgtype) -> np.dtype:
    fmt = msgtype.unpacker.format.lstrip("<")
    assert len(fmt) == len(msgtype.ordered_fieldnames)  # one value per field (no arrays)
    dt = np.dtype([(name, _NP[c]) for name, c in zip(msgtype.ordered_fieldnames, fmt)])
    assert dt.itemsize == msgtype.unpacker.size
    return dt


_DTYPES = {k: _wire_dtype(t) for k, t in _TYPES.items()}
_MIDS = np.array([_TYPES[k].id for k in range(4)], dtype=np.int64)
_SIZES = np.array([_TYPES[k].unpacker.size for k in range(4)], dtype=np.int64)
_EXTRA = [_TYPES[k].crc_extra for k in range(4)]
MAX_FRAMES = 32  # frame positions looked at per part (a rover's sample carries a handful)


@dataclass(frozen=True)
class SlowBlock:
    """The slow-stream frames of a batch as rows in arrival order (sample ``order``, then position
    in the sample): ``kind`` (ATTITUDE, LOCAL_POSITION, SYS_STATUS, HEARTBEAT), the link, source
    sysid / compid, ``valid`` (False: ATTITUDE / LOCAL_POSITION_NED with a non-finite value, which
    the decoder refuses: counted invalid_value, no event), time_boot_ms and six values per kind:
    ATTITUDE roll, pitch, yaw, rollspeed, pitchspeed, yawspeed; LOCAL_POSITION_NED x, y, z, vx, vy,
    vz; SYS_STATUS voltage_v (NaN: None), battery_remaining_pct (NaN: None), load_pct,
    drop_rate_comm_pct, errors_comm; HEARTBEAT custom_mode, type, autopilot, base_mode,
    system_status. ``events()`` gives the event objects of the valid rows back."""

    order: np.ndarray
    kind: np.ndarray
    links: np.ndarray
    sysid: np.ndarray
    compid: np.ndarray
    valid: np.ndarray
    time_boot_ms: np.ndarray
    values: np.ndarray  # (rows, 6) float64
    lead: np.ndarray  # the row came before its sample's position (feed_many puts the events back in order)

    def __len__(self) -> int:
        return len(self.order)

    def rows(self, start: int, stop: int) -> SlowBlock:
        return SlowBlock(*(getattr(self, f)[start:stop] for f in _FIELDS))

    def take(self, sel) -> SlowBlock:
        return SlowBlock(*(getattr(self, f)[sel] for f in _FIELDS))

    def events(self) -> list:
        """The valid rows as the codec's events, in order."""
        from .events import Attitude, Heartbeat, LocalPosition, SysStatus

        out = []
        vals = self.values.tolist()
        for kind, s, c, ok, tb, v in zip(self.kind.tolist(), self.sysid.tolist(), self.compid.tolist(),
                                         self.valid.tolist(), self.time_boot_ms.tolist(), vals):
            if not ok:
                continue
            if kind == HEARTBEAT:
                out.append(Heartbeat(s, c, int(v[1]), int(v[2]), int(v[3]), int(v[0]), int(v[4])))
            elif kind == ATTITUDE:
                out.append(Attitude(s, c, tb, *v))
            elif kind == LOCAL_POSITION:
                out.append(LocalPosition(s, c, tb, *v))
            else:
                out.append(SysStatus(s, c, None if v[0] != v[0] else v[0], None if v[1] != v[1] else int(v[1]),
                                     v[2], v[3], int(v[4])))
        return out


_FIELDS = ("order", "kind", "links", "sysid", "compid", "valid", "time_boot_ms", "values", "lead")


def leading_frames(parts) -> tuple[list[tuple], np.ndarray]:
    """The leading run of plain slow-stream frames of every part of ``parts`` (bytes): returns
    (row groups, used): per kind and frame position found, ``(kind, part indices, position,
    frame start offsets into the joined bytes, payload lengths, joined bytes)``; ``used[p]`` the
    bytes of part p taken (its rest is the codec's). A frame is taken only if ``decode_fast``
    would take it on a plain codec: magic 0xFD, incompat_flags 0, one of the four types, a
    payload of 1..size bytes, whole in the part, a good CRC."""
    n = len(parts)
    lens = np.fromiter(map(len, parts), dtype=np.int64, count=n)
    buf = np.frombuffer(b"".join(parts), dtype=np.uint8)
    starts = np.zeros(n, dtype=np.int64)
    if n:
        np.cumsum(lens[:-1], out=starts[1:])
    cur = np.zeros(n, dtype=np.int64)
    live = lens >= 12
    groups: list[tuple] = []
    last = max(buf.size - 1, 0)
    for pos in range(MAX_FRAMES):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        p = starts[idx] + cur[idx]
        rem = lens[idx] - cur[idx]

        def at(off, p=p):
            return buf[np.minimum(p + off, last)].astype(np.int64)

        plen = at(1)
        mid = at(7) | (at(8) << 8) | (at(9) << 16)
        kind = np.full(idx.size, -1, dtype=np.int64)
        for k in range(4):
            kind[mid == _MIDS[k]] = k
        size = np.where(kind >= 0, _SIZES[np.maximum(kind, 0)], 0)
        ok = ((rem >= 12) & (at(0) == 0xFD) & (at(2) == 0) & (kind >= 0) & (plen >= 1) & (plen <= size)
              & (rem >= 12 + plen))
        good = np.zeros(idx.size, dtype=bool)
        for k in np.unique(kind[ok]).tolist():
            for length in np.unique(plen[ok & (kind == k)]).tolist():
                sel = np.flatnonzero(ok & (kind == k) & (plen == length))
                rows = buf[p[sel][:, None] + 1 + np.arange(9 + length)]
                got = buf[p[sel] + 10 + length].astype(np.uint16) | (buf[p[sel] + 11 + length].astype(np.uint16) << 8)
                fine = crc16_rows(rows, _EXTRA[k]) == got
                sel = sel[fine]
                good[sel] = True
                if sel.size:
                    groups.append((k, idx[sel], pos, p[sel], np.full(sel.size, length, dtype=np.int64), buf))
        live[idx[~good]] = False
        taken = idx[good]
        cur[taken] += 12 + plen[good]
        live[taken] = lens[taken] - cur[taken] >= 12
    return groups, cur


def decode_groups(groups, order_of_part, link_of_part, lead: bool = False) -> SlowBlock | None:
    """The rows of ``leading_frames``' groups as one SlowBlock in arrival order: part p is sample
    ``order_of_part[p]`` of the batch, on link ``link_of_part[p]``; ``lead`` for every row, or per row
    from a group's optional seventh element (a bool array)."""
    if not groups:
        return None
    cols: dict[str, list] = {f: [] for f in (*_FIELDS[:-1], "pos")}
    leads: list = []
    for kind, parts, pos, p, plen, buf, *row_lead in groups:
        leads.append(np.full(len(p), lead, dtype=bool) if not row_lead else row_lead[0])
        size = int(_SIZES[kind])
        raw = buf[np.minimum(p[:, None] + 10 + np.arange(size), buf.size - 1)]
        raw[np.arange(size)[None, :] >= plen[:, None]] = 0  # MAVLink 2 trailing-zero truncation
        v = np.ascontiguousarray(raw).view(_DTYPES[kind]).reshape(-1)
        m = len(v)
        vals = np.zeros((m, 6), dtype=np.float64)
        valid = np.ones(m, dtype=bool)
        tb = np.zeros(m, dtype=np.int64)
        if kind in (ATTITUDE, LOCAL_POSITION):
            names = _TYPES[kind].ordered_fieldnames[1:]
            for j, name in enumerate(names):
                vals[:, j] = v[name]
            valid = np.isfinite(vals).all(axis=1)
            tb = v["time_boot_ms"].astype(np.int64)
        elif kind == SYS_STATUS:
            vb, rem = v["voltage_battery"], v["battery_remaining"]
            vals[:, 0] = np.where(vb == 65535, np.nan, vb / 1000.0)
            vals[:, 1] = np.where(rem < 0, np.nan, rem)
            vals[:, 2] = v["load"] / 10.0
            vals[:, 3] = v["drop_rate_comm"] / 100.0
            vals[:, 4] = v["errors_comm"]
        else:
            for j, name in enumerate(("custom_mode", "type", "autopilot", "base_mode", "system_status")):
                vals[:, j] = v[name]
        cols["order"].append(order_of_part[parts])
        cols["pos"].append(np.full(m, pos, dtype=np.int64))
        cols["kind"].append(np.full(m, kind, dtype=np.int8))
        cols["links"].append(link_of_part[parts])
        cols["sysid"].append(buf[p + 5].astype(np.int64))
        cols["compid"].append(buf[p + 6].astype(np.int64))
        cols["valid"].append(valid)
        cols["time_boot_ms"].append(tb)
        cols["values"].append(vals)
    a = {f: np.concatenate(c) for f, c in cols.items() if c}
    a["lead"] = np.concatenate(leads)
    rank = np.lexsort((a.pop("pos"), a["order"]))  # arrival order: sample, then position in it
    return SlowBlock(*(a[f][rank] for f in _FIELDS))


def count_frames(codecs, block: SlowBlock, sign: int = 1) -> None:
    """Each row's codec counters, as ``_deliver`` counts a frame: frames, and events or invalid_value
    (``sign`` -1: taken back)."""
    links = block.links
    for name, sel in (("frames", None), ("events", block.valid), ("invalid_value", ~block.valid)):
        ls = links if sel is None else links[sel]
        if ls.size == 0:
            continue
        uniq, counts = np.unique(ls, return_counts=True)
        for link, c in zip(uniq.tolist(), counts.tolist()):
            codecs[link]._n[name] += sign * c


def _event_row(ev) -> tuple:
    """(kind, time_boot_ms, six values) of a slow-stream event (the inverse of SlowBlock.events)."""
    name = ev.__class__.__name__
    if name == "Heartbeat":
        return HEARTBEAT, 0, (ev.custom_mode, ev.mav_type, ev.autopilot, ev.base_mode, ev.system_status, 0)
    if name == "Attitude":
        return ATTITUDE, ev.time_boot_ms, (ev.roll_rad, ev.pitch_rad, ev.yaw_rad, ev.roll_rate_rad_s,
                                           ev.pitch_rate_rad_s, ev.yaw_rate_rad_s)
    if name == "LocalPosition":
        return LOCAL_POSITION, ev.time_boot_ms, (ev.north_m, ev.east_m, ev.down_m, ev.vn_m_s, ev.ve_m_s, ev.vd_m_s)
    v, r = ev.voltage_v, ev.battery_remaining_pct
    return SYS_STATUS, 0, (math.nan if v is None else v, math.nan if r is None else r, ev.load_pct,
                           ev.drop_rate_comm_pct, ev.errors_comm, 0)


def with_events(block: SlowBlock, items) -> SlowBlock:
    """``block`` with the slow-stream events ``items`` ((sample, link, event), arrival order; decoded by
    the codecs, after the block's rows of their sample) merged in, arrival order kept."""
    rows = [_event_row(ev) for _, _, ev in items]
    extra = SlowBlock(np.array([k for k, _, _ in items], dtype=np.int64), np.array([r[0] for r in rows], dtype=np.int8),
                      np.array([link for _, link, _ in items], dtype=np.int64),
                      np.array([ev.sysid for _, _, ev in items], dtype=np.int64),
                      np.array([ev.compid for _, _, ev in items], dtype=np.int64), np.ones(len(items), dtype=bool),
                      np.array([r[1] for r in rows], dtype=np.int64), np.array([r[2] for r in rows], dtype=np.float64),
                      np.zeros(len(items), dtype=bool))
    return joined(block, extra)  # a sample's block rows, then its codec's


def joined(a: SlowBlock, b: SlowBlock) -> SlowBlock:
    """Both blocks' rows in sample order, a sample's rows of ``a`` before its rows of ``b``."""
    both = SlowBlock(*(np.concatenate([getattr(a, f), getattr(b, f)]) for f in _FIELDS))
    return both.take(np.argsort(both.order, kind="stable"))
