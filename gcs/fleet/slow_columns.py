"""The slow streams of a batch applied as columns (``protocols.codec.batch_slow.SlowBlock``, made by
``Station.feed_batch``), as ``Fleet.on_event`` applies them one by one: HEARTBEAT rows through
``on_event`` in arrival order (the bring-up table, duplicates, the GCS's own); ATTITUDE,
LOCAL_POSITION_NED and SYS_STATUS of the rover's own sysid vectorised, the last one per rover
winning (they only store values the tick and the status read; nothing that handles another event
reads them, so their place among the batch's other events does not matter); foreign sysids one
by one (counted, logged). Same state, counters and sends as the events path
(tests/test_slow_columns.py)."""

from __future__ import annotations

import numpy as np

from protocols.codec.batch_slow import ATTITUDE, HEARTBEAT, LOCAL_POSITION, SYS_STATUS
from protocols.frames import yaw_ned_to_theta


def _last_per_link(links: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The rows ``idx`` (arrival order) that are the last one of their link."""
    if len(idx) < 2:
        return idx
    _, first_rev = np.unique(links[idx][::-1], return_index=True)
    return idx[np.sort(len(idx) - 1 - first_rev)]


def apply_slow(fleet, block, times) -> list:
    """Apply one SlowBlock (its rows arrived at ``times``) to ``fleet``; returns the sends."""
    if not block.valid.all():
        keep = block.valid
        block, times = block.take(keep), np.asarray(times)[keep]  # refused by the decoder: no events
    times = np.asarray(times, dtype=float)
    sends: list = []
    kind, links = block.kind, block.links
    hb = kind == HEARTBEAT
    sysids = getattr(fleet, "_slot_sysids", None)
    if sysids is None or len(sysids) != len(fleet.slots):
        sysids = fleet._slot_sysids = np.array([sl.sysid for sl in fleet.slots], dtype=np.int64)
    own = ~hb & (block.sysid == sysids[links])
    one_by_one = np.flatnonzero(~own)  # heartbeats (in arrival order) and foreign sysids
    if one_by_one.size:
        sub = block.take(one_by_one)
        for link, ev, t in zip(sub.links.tolist(), sub.events(), times[one_by_one].tolist()):
            sends += fleet.on_event(link, ev, t)
    fleet.counts["events"] += int(np.count_nonzero(own))
    vals = block.values
    at = _last_per_link(links, np.flatnonzero(own & (kind == ATTITUDE)))
    if at.size:
        i = links[at]
        th = np.atleast_1d(yaw_ned_to_theta(vals[at, 2]))
        free = ~fleet.gpi_heading[i]  # the position's heading wins over ATTITUDE's yaw
        fleet.th[i[free]] = th[free]
        fleet.omega[i] = -vals[at, 5]
        fleet.have_attitude[i] = True
    lp = _last_per_link(links, np.flatnonzero(own & (kind == LOCAL_POSITION)))
    if lp.size:
        fleet.local_ne[links[lp]] = vals[lp, 0:2]  # north = x, east = y
    ss = _last_per_link(links, np.flatnonzero(own & (kind == SYS_STATUS)))
    for i, (volt, rem, _load, drop, errs, _) in zip(links[ss].tolist(), vals[ss].tolist()):
        fleet.sys_status[i] = {"voltage_v": None if volt != volt else volt,
                               "battery_remaining_pct": None if rem != rem else int(rem),
                               "drop_rate_comm_pct": drop, "errors_comm": int(errs)}
    return sends
