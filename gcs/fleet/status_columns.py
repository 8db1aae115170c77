"""The fleet status of a big fleet, column-wise (schema fleet-status/2, protocols.status_columns),
built straight from the fleet's arrays: what ``Fleet.status`` gives, without one dict per rover
(1000 rovers: the per-rover dicts and their JSON were most of the status cost; bench/status_cost.py).

:func:`status_compact` mirrors ``Fleet.status`` field for field; tests/test_status_columns.py checks
that ``protocols.status_columns.columns_to_rovers`` of it is ``Fleet.status``'s rovers, so a field
added there and not here fails that test. Pure: ``now_s`` in, no I/O.
"""

from __future__ import annotations

from operator import itemgetter

import numpy as np

from protocols.status_columns import pack

from .bringup import Phase

_HELD_OR_WAITING = (Phase.WAITING_OPERATOR.name, Phase.HELD.name)


def _nullable(values: list, have: list) -> list:
    return [v if h else None for v, h in zip(values, have)]


def drops_columns(codecs) -> dict[str, list]:
    """Per link counters column-wise (``MavCodec.counters_dict``'s fields, ``dropped`` included)."""
    from protocols.codec.receive import COUNTER_NAMES

    n = len(codecs)
    cols = {k: np.zeros(n, dtype=np.int64) for k in COUNTER_NAMES}
    for i, codec in enumerate(codecs):
        for k, v in codec.counter_items():
            if v and k in cols:
                cols[k][i] = v
    cols["dropped"] = sum(cols[k] for k in DROPPED)
    return {k: v.tolist() for k, v in cols.items()}


DROPPED = ("bad_crc", "bad_frame", "truncated", "unknown_id", "other_target", "invalid_value")


def rover_columns(fleet, now_s: float, link_counters=None, link_state=None) -> dict:
    """The ``rovers`` of fleet-status/2 for ``fleet`` (gcs.fleet.core.Fleet) at ``now_s``;
    ``link_counters``: link -> counters dict, or :func:`drops_columns`."""
    from .core import PHASES, _mode_name

    n = fleet.n
    hb_age = now_s - fleet.last_heartbeat_s
    hb_fin = np.isfinite(hb_age).tolist()
    names = [PHASES[c].name for c in fleet.phase.tolist()]
    mode = fleet.mode.tolist()
    have = fleet.have_pose.tolist()
    lfin = np.isfinite(fleet.local_ne).all(axis=1).tolist()
    page = np.round(np.where(fleet.have_pose, now_s - fleet.pose_s, 0.0), 3).tolist()
    checks, au = fleet.checks, fleet.authority
    reason = [a if ph in _HELD_OR_WAITING else None for a, ph in zip(au.reason, names)]
    reason = [c if r is None else r for r, c in zip(reason, checks.reasons)]
    cols = {
        "sysid": [s.sysid for s in fleet.slots], "name": [s.name for s in fleet.slots], "slot": list(range(n)),
        "url": [s.link for s in fleet.slots], "phase": names,
        "link": ["duplicate" if ph == "REFUSED" else "lost" if ph == "LOST" else "up" if f else "down"
                 for ph, f in zip(names, hb_fin)],
        "heartbeat_age_s": _nullable(np.round(np.where(np.isfinite(hb_age), hb_age, 0.0), 3).tolist(), hb_fin),
        "mode": [m if m >= 0 else None for m in mode], "mode_name": [_mode_name(m) for m in mode],
        "armed": fleet.armed.tolist(),
        "pose": [True if h else None for h in have],
        "pose.x": _nullable(np.round(fleet.x, 3).tolist(), have),
        "pose.y": _nullable(np.round(fleet.y, 3).tolist(), have),
        "pose.theta_deg": _nullable(np.round(np.degrees(fleet.th), 2).tolist(), have),
        "pose.v": _nullable(np.round(fleet.v, 3).tolist(), have),
        "pose.age_s": _nullable(page, have),
        "local_ned_m": _nullable(np.round(np.where(np.isfinite(fleet.local_ne), fleet.local_ne, 0.0), 3).tolist(),
                                 lfin),
        "last_statustext": list(fleet.last_text), "sys_status": list(fleet.sys_status), "reason": reason,
        "rejoining": au.rejoining.tolist(), "reboots": au.reboots.tolist(), "pose_age_s": _nullable(page, have),
        # the bring-up: why not armed yet, what the vehicle said (gcs.fleet.vehicle)
        "waiting_for": [fleet.vehicle.waiting_for(i, names[i], have[i], _mode_name(mode[i])) for i in range(n)],
        "vehicle": [fleet.vehicle.status(i) for i in range(n)],
    }
    sparse: dict[str, dict] = {}
    if isinstance(link_counters, dict) and "dropped" in link_counters:  # drops_columns
        cols["drops"] = [True] * n
        cols.update((f"drops.{k}", v) for k, v in link_counters.items())
    else:
        _links(cols, sparse, n, link_counters, "drops", True)
    _links(cols, sparse, n, link_state, "transport", False)
    totals = checks.gate.rejected_total() + sum(checks.report_rejected.values())
    rejected = {}
    for i in np.flatnonzero(totals).tolist():
        counts = {k: int(v[i]) for k, v in checks.gate.rejected.items()}
        counts |= {k: int(v[i]) for k, v in checks.report_rejected.items()}
        rejected[str(i)] = {k: v for k, v in counts.items() if v}
    if rejected:
        sparse["rejected"] = rejected
    return pack(n, cols, sparse)


def _links(cols: dict, sparse: dict, n: int, per_link, name: str, nested: bool) -> None:
    """A per-link field (dict link -> value): columns when every link has it, else sparse."""
    if per_link is None or not per_link:
        return
    if len(per_link) < n or any(i not in per_link for i in range(n)):
        sparse[name] = {str(i): v for i, v in per_link.items() if 0 <= i < n}
        return
    values = [per_link[i] for i in range(n)]
    if nested and all(type(v) is dict for v in values) and all(v.keys() == values[0].keys() for v in values):
        cols[name] = [True] * n
        for k in values[0]:
            cols[f"{name}.{k}"] = list(map(itemgetter(k), values))
    else:
        cols[name] = values


def status_compact(fleet, now_s: float, link_counters=None, link_state=None) -> dict:
    """``Fleet.status`` with ``rovers`` column-wise (fleet-status/2's ``rovers``)."""
    mt = None if fleet.mission_start_s is None else now_s - fleet.mission_start_s
    return {
        "time_s": round(float(now_s), 3),
        "mission": {"started": fleet.mission_start_s is not None,
                    "t_s": None if mt is None else round(float(mt), 3), "duration_s": fleet.params.duration_s},
        "rovers": rover_columns(fleet, now_s, link_counters, link_state),
        "duplicates": {(f"{k[0]}/{k[1]}" if k[0] else str(k[1])): [fleet.slots[j].link for j in v]
                       for k, v in fleet.duplicates.items()},
        "counts": dict(fleet.counts),
        **fleet.checks.status(now_s),
        "authority": fleet.authority_status(),
    }
