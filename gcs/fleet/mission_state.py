"""The mission state a ground station hands on: to itself after a restart, to its hot standby.

A value, no I/O (the shell, gcs.io.standby, persists it atomically and publishes it on
Zenoh): the mission's progress (mission time, the reference point's arc length along the
path), each rover's phase and authority (consent, reason, rejoining, reboots), the
formation's roles (leader-loss promotions) and the last commanded speeds (so the
acceleration limits continue from what the rovers are doing, not from standstill), plus
the fencing epoch of the ground station that exported it.

``export_state(fleet, now_s, epoch)`` -> dict (JSON-able, schema ``mission-state/1``);
``import_state(fleet, state, now_s, advance_s)`` resumes the same mission at the same
progress, moved on by ``advance_s`` (fleet seconds since the export: the rovers kept
driving on their last setpoints meanwhile, for at most their setpoint timeout);
``encode`` / ``decode``: bytes, validated (``MissionStateError`` names what is wrong).

Rover phases: a rover that was ACTIVE (or STALE) is ACTIVE again at once, its next
HEARTBEAT going through the bring-up table as usual (not armed in GUIDED any more:
WAITING_OPERATOR, as for any rover taken from us); HELD and WAITING_OPERATOR stay so; a
rover still in its bring-up, LOST or REFUSED starts its bring-up again from its next
HEARTBEAT (requesting streams twice is harmless).
"""

from __future__ import annotations

import json
import math

import numpy as np

from .bringup import Phase

SCHEMA = "mission-state/1"
_KEEP = {Phase.ACTIVE: Phase.ACTIVE, Phase.STALE: Phase.ACTIVE, Phase.HELD: Phase.HELD,
         Phase.WAITING_OPERATOR: Phase.WAITING_OPERATOR, Phase.STOPPED: Phase.STOPPED}
_ROVER_KEYS = ("name", "sysid", "phase", "consent", "reason", "rejoining", "reboots", "cmd_v")


class MissionStateError(ValueError):
    """A mission state that does not fit this fleet, or is malformed; the message says what."""


def export_state(fleet, now_s: float, epoch: int = 0) -> dict:
    """The mission state of ``fleet`` at fleet time ``now_s`` (see the module docstring)."""
    from .core import PHASES

    m = fleet.mission
    prog = m.progress(now_s) if hasattr(m, "progress") else {"t_s": None, "s_ref": None}
    au = fleet.authority
    rovers = [{"name": s.name, "sysid": s.sysid, "phase": PHASES[int(c)].name, "consent": bool(au.consent[i]),
               "reason": au.reason[i], "rejoining": bool(au.rejoining[i]), "reboots": int(au.reboots[i]),
               "cmd_v": float(fleet.last_cmd_v[i])} for i, (s, c) in enumerate(zip(fleet.slots, fleet.phase.tolist()))]
    roles = getattr(m, "roles", None)
    return {"schema": SCHEMA, "epoch": int(epoch), "kind": getattr(m, "kind", "none"),
            "t_s": prog["t_s"], "s_ref": prog["s_ref"], "rovers": rovers,
            "roles": None if roles is None else {"order": roles.order.tolist(), "state": roles.state,
                                                 "promotions": [list(p) for p in roles.promotions]}}


def import_state(fleet, state: dict, now_s: float, advance_s: float = 0.0) -> None:
    """Resume the mission of ``state`` in ``fleet`` at fleet time ``now_s``, ``advance_s`` later
    than exported; MissionStateError if it is another fleet's or another kind of mission."""
    from .core import _CODE

    check_fits(fleet, state)
    m = fleet.mission
    if state["t_s"] is not None:
        m.resume(float(state["t_s"]) + max(0.0, float(advance_s)), float(state["s_ref"]) + m.v_d * max(0.0, advance_s),
                 now_s)
    au = fleet.authority
    for i, r in enumerate(state["rovers"]):
        ph = _KEEP.get(Phase[r["phase"]], Phase.WAIT_HEARTBEAT)
        fleet.phase[i] = _CODE[ph]
        fleet.retry_due_s[i] = math.inf
        fleet.attempts[i] = 0
        au.consent[i], au.reason[i], au.rejoining[i] = bool(r["consent"]), r["reason"], bool(r["rejoining"])
        au.reboots[i] = int(r["reboots"])
        fleet.last_cmd_v[i] = float(r["cmd_v"])
    roles, rs = getattr(m, "roles", None), state.get("roles")
    if roles is not None and rs is not None:
        roles.order = np.asarray(rs["order"], dtype=np.intp)
        roles.state = str(rs["state"])
        roles.promotions = [(float(t), int(a), int(b)) for t, a, b in rs["promotions"]]


def check_fits(fleet, state: dict) -> None:
    """MissionStateError unless ``state`` is a mission-state/1 of this fleet's rovers and mission kind."""
    if not isinstance(state, dict) or state.get("schema") != SCHEMA:
        raise MissionStateError(f"not a {SCHEMA} (schema {state.get('schema') if isinstance(state, dict) else None!r})")
    kind = getattr(fleet.mission, "kind", "none")
    if state.get("kind") != kind:
        raise MissionStateError(f"a {state.get('kind')!r} mission, this ground station runs a {kind!r} one")
    want = [(s.name, s.sysid) for s in fleet.slots]
    rovers = state.get("rovers")
    if not isinstance(rovers, list) or [(r.get("name"), r.get("sysid")) for r in rovers if isinstance(r, dict)] != want:
        raise MissionStateError(f"rovers differ: this fleet has {want}")
    for r in rovers:
        missing = [k for k in _ROVER_KEYS if k not in r]
        if missing or r["phase"] not in Phase.__members__:
            raise MissionStateError(f"rover {r.get('name')!r}: missing {missing} or unknown phase {r.get('phase')!r}")
    t, s = state.get("t_s"), state.get("s_ref")
    if t is not None and not (_finite(t) and _finite(s)):
        raise MissionStateError(f"t_s {t!r} / s_ref {s!r} must be finite numbers")
    if not isinstance(state.get("epoch"), int):
        raise MissionStateError(f"epoch {state.get('epoch')!r} must be an integer")


def encode(state: dict, wall_s: float, instance: str) -> bytes:
    """The state as published / saved: JSON with the wall-clock time and the exporter's name."""
    return json.dumps(state | {"wall_s": round(float(wall_s), 4), "instance": instance}, separators=(",", ":")).encode()


def decode(data: bytes) -> dict:
    """The dict of :func:`encode`; MissionStateError for junk (the caller counts and drops it)."""
    try:
        st = json.loads(data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise MissionStateError(f"not JSON: {exc}") from None
    if not isinstance(st, dict) or st.get("schema") != SCHEMA or not _finite(st.get("wall_s")) \
            or not isinstance(st.get("instance"), str):
        raise MissionStateError(f"not a {SCHEMA} with wall_s and instance")
    return st


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
