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

from protocols import profile as P
from protocols.codec.batch_slow import ATTITUDE, HEARTBEAT, LOCAL_POSITION, SYS_STATUS
from protocols.frames import yaw_ned_to_theta

from .bringup import Action, Input, Phase, transition

_ACTIVE = list(Phase).index(Phase.ACTIVE)  # the fleet core's phase code
#: an ACTIVE rover's heartbeat, armed in GUIDED, changes nothing but its heartbeat fields (and the
#: retry deadline it clears): applied as columns when the bring-up table still says so
_STEADY = transition(Phase.ACTIVE, Input.HEARTBEAT_GUIDED) == (Action.NONE, Phase.ACTIVE)


def _last_per_link(links: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """The rows ``idx`` (arrival order) that are the last one of their link."""
    if len(idx) < 2:
        return idx
    sel = links[idx]
    if np.bincount(sel).max() == 1:  # each link once (a steady tick): all of them (np.unique sorts)
        return idx
    _, first_rev = np.unique(sel[::-1], return_index=True)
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
    steady = _steady_heartbeats(fleet, block, hb, sysids) if _STEADY else np.zeros(len(block), dtype=bool)
    if steady.any():
        _apply_steady(fleet, block, times, np.flatnonzero(steady))
    one_by_one = np.flatnonzero(~own & ~steady)  # the other heartbeats (in arrival order), foreign sysids
    if one_by_one.size:
        sub = block.take(one_by_one)
        for link, ev, t in zip(sub.links.tolist(), sub.events(), times[one_by_one].tolist()):
            sends += fleet.on_event(link, ev, t)
    fleet.counts["events"] += int(np.count_nonzero(own))
    fleet.last_heard_s[links[own]] = times[own]  # (arrival order: the last one per rover is the latest)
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


def _steady_heartbeats(fleet, block, hb, sysids) -> np.ndarray:
    """The heartbeat rows of the links whose every heartbeat in the block is from the rover's own
    sysid, armed in GUIDED (not the GCS type), the rover ACTIVE: the bring-up table leaves it ACTIVE
    through all of them (nothing else in a block changes a phase), so only the last one's fields count."""
    out = np.zeros(len(block), dtype=bool)
    idx = np.flatnonzero(hb)
    if idx.size == 0:
        return out
    links, v = block.links[idx], block.values[idx]
    armed = (v[:, 3].astype(np.int64) & P.MAV_MODE_FLAG_SAFETY_ARMED) != 0
    ok = ((v[:, 1] != P.MAV_TYPE_GCS) & (block.sysid[idx] == sysids[links]) & (fleet.phase[links] == _ACTIVE)
          & armed & (v[:, 0] == int(P.RoverMode.GUIDED)))
    out[idx] = ok if ok.all() else ok & ~np.isin(links, links[~ok])
    return out


def _apply_steady(fleet, block, times, rows) -> None:
    """What ``on_event`` does for those heartbeats, as columns."""
    links = block.links[rows]
    fleet.counts["events"] += len(rows)
    heard, slots, multi = fleet._heard, fleet.slots, fleet._heard_multi
    for link, sysid, t in zip(links.tolist(), block.sysid[rows].tolist(), times[rows].tolist()):
        key = (slots[link].network, sysid)
        h = heard.setdefault(key, {})
        h[link] = t
        if len(h) > 1:
            multi.add(key)
    last = _last_per_link(block.links, rows)
    fleet.last_heartbeat_s[block.links[last]] = times[last]
    fleet.last_heard_s[block.links[last]] = np.maximum(fleet.last_heard_s[block.links[last]], times[last])
    fleet.mode[links] = int(P.RoverMode.GUIDED)
    fleet.armed[links] = True
    fleet.retry_due_s[links] = np.inf  # (an ACTIVE rover retries nothing: what _apply sets)
