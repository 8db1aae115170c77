"""The operator's mission commands (issue 12): pause, resume, abort, start, slots, speed, gains. Pure.

:func:`apply_operation` applies one ``protocols.command.Request`` to a fleet (gcs.fleet.core.Fleet)
through the bring-up table (gcs.fleet.bringup), as the rover commands of gcs.fleet.authority do:

- ``pause``: every rover in its bring-up, ACTIVE or STALE gets the table's HOLD (HELD, DO_SET_MODE
  HOLD, stays armed); the mission is wrapped in :class:`PausedMission`, which commands nothing and
  whose clock stands still. A rover the operator held before, or that waits for the operator, is
  left as it is (and ``resume`` leaves it too).
- ``resume``: the rovers the pause held get RELEASE (streams, arm, GUIDED); once none of them is
  still in its bring-up, the mission clock runs again from where it stopped.
- ``abort``: every rover HOLD, then disarm (Action.DISARM); the mission ends. A `gcs run` whose
  config names a mission exits as after its duration; a service (no mission in the config, see
  :class:`MissionContext` ``service``) stays up with every rover HELD, disarmed.
- ``start`` (service only, while no mission runs): a :class:`gcs.fleet.core.FormationMission`
  along the request's path (or the scenario's); every HELD rover is released, every rover that
  waits for the operator re-admitted (``start`` is the operator's consent to arm them).
  As a config's mission, the formation slows where some slot cannot hold at v_d (the path's speed
  plan, gcs.control.speed_plan; refused where no speed can) and the leader's start joins the path
  on a planned approach where needed ([scenario] approach, gcs.control.approach).
- ``slots``, ``speed``, ``gains``: change the formation controller of the mission (and of the
  next one). A slot is feasible when the speed it needs on the path's curvature, the formation
  turning rigidly about the turn's centre, ``v_d * hypot(k dx, 1 - k dy)``, is within the
  vehicle's max speed (dx forward, dy left of the leader, k the signed curvature, > 0 left); a
  mission on a speed plan gets its plan made anew for the new slots or speed instead.

With no mission (:class:`IdleMission`, ``fleet.hold_unarmed``) a discovered rover's bring-up stops
at HELD before it is armed: the rover is in HOLD mode, disarmed, until ``start``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from protocols.command import Reply, Request

from .authority import HELD_BY_OPERATOR
from .bringup import BRINGUP, Action, Input, Phase
from .core import FormationMission, MissionStep, Send

MISSION_COMMANDS = ("pause", "resume", "abort", "start", "slots", "speed", "gains")
IDLE_REASON = "no mission: held, not armed (`gcs ctl start`)"
PAUSE_REASON = "paused by the operator (`gcs ctl resume`)"
ABORT_REASON = "mission aborted by the operator: held, disarmed"
OVER_REASON = "mission over: held, disarmed"
_PAUSABLE = (*BRINGUP, Phase.ACTIVE, Phase.STALE)
_NOT_HEARD = (Phase.WAIT_HEARTBEAT, Phase.LOST, Phase.REFUSED, Phase.STOPPED)
#: curvature samples per path when checking slots (arcs and lines have one curvature)
_CURVATURE_SAMPLES = 64
#: the speed plan of a path without an end covers this long a mission when none is set (its curvature
#: repeats: lines and arcs have one)
_PLAN_HORIZON_S = 3600.0


@dataclass
class MissionContext:
    """What the mission commands need from the scenario and the config (world units, fleet clock)."""

    controller: object             # the formation controller (gcs.control.formation), shared by the missions
    path: object                   # the scenario's path (``start`` without a path)
    ref_lead: float
    v_d: float
    limit: object                  # actuator limits (v, w, v_prev, dt) -> (v, w)
    min_speed: float
    max_speed: float
    rejoin_speed_max: float | None
    duration_s: float | None
    nominal_dt_s: float
    service: bool = False          # no mission in the config: stays up between missions
    #: the vehicle's limits (gcs.control.actuator) for the speed plan of an operator's path; None: no plan,
    #: a path some slot cannot follow at v_d is refused
    actuator: object = None
    approach: bool = True          # [scenario] approach: the leader's start approach (gcs.control.approach)


class IdleMission:
    """No mission: nothing to command (the service between missions)."""

    kind = "none"
    start_s = None
    duration_s = None
    roles = None

    def __init__(self, controller=None) -> None:
        self.controller = controller

    def step(self, now_s, x, y, th, v_prev, commandable):
        return None


class EndedMission(IdleMission):
    """An aborted mission of a configured run: done at the next tick (`gcs run` exits)."""

    kind = "aborted"

    def __init__(self, inner, now_s: float) -> None:
        super().__init__(getattr(inner, "controller", None))
        self.start_s = inner.start_s if inner.start_s is not None else now_s
        self._t_s = now_s - self.start_s

    def step(self, now_s, x, y, th, v_prev, commandable):
        z = np.zeros(len(x))
        return MissionStep(self._t_s, z, z.copy(), (math.nan, math.nan), True)


class PausedMission:
    """A paused mission: commands nothing, its clock stands still (``start_s`` moves with the
    fleet's clock); after ``resume`` it hands back to the mission once none of the rovers the
    pause held is still in its bring-up, with the paused time taken out of the mission clock."""

    def __init__(self, fleet, inner, since_s: float, held: np.ndarray) -> None:
        self._fleet, self.inner, self.since_s, self.held = fleet, inner, float(since_s), held
        self.resuming = False

    def __getattr__(self, name):  # kind, roles, duration_s, controller, path, v_d, observe_fan ...
        if name == "inner":  # not set yet (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def start_s(self):
        s = self.inner.start_s
        return None if s is None else s + max(self._fleet.last_tick_s - self.since_s, 0.0)

    def step(self, now_s, x, y, th, v_prev, commandable):
        if not self.resuming:
            return None
        if any(self._fleet.phase_of(i) in BRINGUP for i in np.flatnonzero(self.held).tolist()):
            return None
        inner = self.inner
        if inner.start_s is not None:
            inner.start_s += now_s - self.since_s
        if hasattr(inner, "_last_ctl_s"):
            inner._last_ctl_s = None  # the first step after the pause uses the nominal dt
        self._fleet.mission = inner
        return inner.step(now_s, x, y, th, v_prev, commandable)


def slot_speeds(path, offsets_x, offsets_y, v_d: float) -> tuple[float, int]:
    """The highest speed a slot needs along ``path`` (rigid formation) and the slot that needs it."""
    length = getattr(path, "length", None) or 2 * math.pi * getattr(path, "radius", 1.0)
    k = np.unique(np.round(np.atleast_1d(path.curvature(np.linspace(0.0, length, _CURVATURE_SAMPLES))), 12))
    dx, dy = np.asarray(offsets_x, dtype=float), np.asarray(offsets_y, dtype=float)
    need = abs(v_d) * np.hypot(k[:, None] * dx[None, :], 1.0 - k[:, None] * dy[None, :])
    j = int(np.argmax(need.max(axis=0)))
    return float(need.max()), j


def _infeasible(fleet, ctx: MissionContext, path, offsets_x, offsets_y, v_d: float) -> str | None:
    need, j = slot_speeds(path, offsets_x, offsets_y, v_d)
    if need > ctx.max_speed:
        return (f"slot infeasible at this speed: {fleet.slots[j].name} at ({offsets_x[j]:g}, {offsets_y[j]:g}) needs "
                f"{need:.3g} units/s on the path's curvature at v_d = {v_d:g} (vehicle max_speed {ctx.max_speed:g})")
    return None


def _speed_plan(fleet, ctx: MissionContext, path, offsets_x, offsets_y, v_d: float, ref_lead: float):
    """(speed plan or None, refusal or None) of the formation along ``path`` at ``v_d``, as a config's mission
    has it (gcs.scenario.mission_speed_plan): where a slot cannot hold at v_d the formation slows there
    (gcs.control.speed_plan; None where it never needs to); refused where no speed can hold a slot.
    Without ``ctx.actuator``: no plan, the rigid slot speed at v_d must be within max_speed."""
    from gcs.control.speed_plan import InfeasiblePath, VehicleBounds, plan_span, plan_speed

    if ctx.actuator is None:
        return None, _infeasible(fleet, ctx, path, offsets_x, offsets_y, v_d)
    s0 = float(path.project(fleet.x[0], fleet.y[0])) if fleet.have_pose[0] else 0.0
    s_from, s_to = plan_span(path, s0, ref_lead, v_d, ctx.duration_s or _PLAN_HORIZON_S)
    try:
        plan = plan_speed(path, list(offsets_x), list(offsets_y), [s.name for s in fleet.slots], v_d,
                          VehicleBounds.of(ctx.actuator), s_from, s_to)
    except InfeasiblePath as exc:
        return None, f"path infeasible: {exc}"
    return (None if plan.constant else plan), None


def _plan_note(plan) -> str:
    return "" if plan is None else f", slowing to {float(np.min(plan.v)):.3g} where a slot needs it (speed plan)"


def _mission_path(fleet, ctx: MissionContext):
    return getattr(fleet.mission, "path", None) or ctx.path


def _label(fleet, i: int) -> str:
    s = fleet.slots[i]
    return f"rover {s.sysid} ({s.name})"


def _hold_all(fleet, phases, reason: str, now_s: float) -> tuple[list[Send], np.ndarray]:
    """The table's HOLD to every rover in ``phases``; returns (sends, mask of those held)."""
    au = fleet.authority
    sends: list[Send] = []
    held = np.zeros(fleet.n, dtype=bool)
    old, au.held_reason = au.held_reason, reason
    try:
        for i in range(fleet.n):
            if fleet.phase_of(i) in phases:
                sends += fleet.apply_input(i, Input.HOLD, now_s)
                held[i] = fleet.phase_of(i) is Phase.HELD
    finally:
        au.held_reason = old
    return sends, held


def end_mission(fleet, ctx: MissionContext, now_s: float, reason: str = OVER_REASON) -> list[Send]:
    """Every rover HOLD then disarm; the service goes idle (a configured run ends)."""
    sends, _ = _hold_all(fleet, (*_PAUSABLE, Phase.WAITING_OPERATOR), reason, now_s)
    for i in range(fleet.n):
        if fleet.phase_of(i) is Phase.HELD:
            fleet.authority.reason[i] = reason
            sends.append(Send(i, Action.DISARM))
    fleet.authority.consent[:] = False
    if ctx.service:
        go_idle(fleet, ctx)
    else:
        fleet.mission = EndedMission(getattr(fleet.mission, "inner", fleet.mission), now_s)
    return sends


def go_idle(fleet, ctx: MissionContext) -> None:
    """No mission: a rover (re)discovered stops its bring-up at HELD, before it is armed."""
    fleet.mission = IdleMission(ctx.controller)
    fleet.hold_unarmed = True
    fleet.authority.held_reason = IDLE_REASON


def _pause(fleet, ctx, req, now_s):
    m = fleet.mission
    if isinstance(m, IdleMission):
        return Reply(False, "no mission to pause", req.cmd), []
    if isinstance(m, PausedMission) and not m.resuming:
        return Reply(False, "already paused", req.cmd), []
    sends, held = _hold_all(fleet, _PAUSABLE, PAUSE_REASON, now_s)
    if isinstance(m, PausedMission):  # paused again while resuming: the clock stopped at the first pause
        m.held |= held
        m.resuming = False
    else:
        fleet.mission = m = PausedMission(fleet, m, now_s, held)
    t = fleet.mission_time_s
    return Reply(True, f"paused: {int(held.sum())} rover(s) HOLD (armed); mission clock stopped"
                 + ("" if t is None or not math.isfinite(t) else f" at t = {max(t, 0.0):.1f} s"), req.cmd), sends


def _resume(fleet, ctx, req, now_s):
    m = fleet.mission
    if not isinstance(m, PausedMission) or m.resuming:
        return Reply(False, "not paused", req.cmd), []
    sends: list[Send] = []
    n = 0
    for i in np.flatnonzero(m.held).tolist():
        if fleet.phase_of(i) is Phase.HELD:
            sends += fleet.apply_input(i, Input.RELEASE, now_s)
            n += 1
    m.resuming = True
    return Reply(True, f"resuming: {n} rover(s) released (arm, GUIDED); the mission "
                 f"clock runs again once they are back", req.cmd), sends


def _abort(fleet, ctx, req, now_s):
    if isinstance(fleet.mission, IdleMission):
        return Reply(False, "no mission to abort", req.cmd), []
    sends = end_mission(fleet, ctx, now_s, ABORT_REASON)
    n = sum(1 for s in sends if s.action is Action.DISARM)
    return Reply(True, f"aborted: {n} rover(s) HOLD and disarmed; mission over", req.cmd), sends


def _start(fleet, ctx, req, now_s, loaded):
    from gcs.scenario import ScenarioError

    if not isinstance(fleet.mission, IdleMission) or isinstance(fleet.mission, EndedMission):
        m = fleet.mission
        return Reply(False, f"a {m.kind} mission is running" + ("" if ctx.service else " (the config's)")
                     + ("; abort it first" if ctx.service else ""), req.cmd), []
    if (req.kind or "formation") != "formation":
        return Reply(False, f"start: kind {req.kind!r} is not supported by `start` yet (formation only; an "
                     f"exploration runs from a config with [mission] kind = \"explore\")", req.cmd), []
    for i in range(fleet.n):
        ph = fleet.phase_of(i)
        if ph in _NOT_HEARD:
            return Reply(False, f"{_label(fleet, i)} is {ph.name}", req.cmd), []
    path, ref_lead = loaded.get("path"), loaded.get("ref_lead")
    try:
        if req.path is not None:
            path, ref_lead = parse_path(req.path)
    except ScenarioError as exc:
        return Reply(False, str(exc), req.cmd), []
    path = ctx.path if path is None else path
    ref_lead = ctx.ref_lead if ref_lead is None else ref_lead
    f = ctx.controller.formation
    plan, bad = _speed_plan(fleet, ctx, path, f.offsets_x, f.offsets_y, ctx.v_d, ref_lead)
    if bad:
        return Reply(False, f"start: {bad}", req.cmd), []
    fleet.mission = FormationMission(controller=ctx.controller, path=path, ref_lead=ref_lead, v_d=ctx.v_d,
                                     limit=ctx.limit, duration_s=req.duration_s or ctx.duration_s,
                                     nominal_dt_s=ctx.nominal_dt_s, on_leader_loss=fleet.params.on_leader_loss)
    fleet.mission.speed_plan, fleet.mission.approach = plan, ctx.approach  # as a config's mission
    fleet.hold_unarmed = False
    fleet.authority.held_reason = HELD_BY_OPERATOR
    fleet.authority.consent[:] = True
    sends: list[Send] = []
    for i in range(fleet.n):
        ph = fleet.phase_of(i)
        if ph in (Phase.HELD, Phase.WAITING_OPERATOR):
            sends += fleet.apply_input(i, Input.RELEASE if ph is Phase.HELD else Input.READMIT, now_s)
    return Reply(True, f"start: formation along {type(path).__name__}, v_d {ctx.v_d:g}{_plan_note(plan)}; {fleet.n} "
                 f"rover(s) arming, GUIDED; the mission starts when all are active", req.cmd), sends


def parse_path(table: dict):
    """(path, ref_lead) of a scenario ``[path]`` table given in a request; ScenarioError if it is not one."""
    from gcs.control.path import PathGeometryError
    from gcs.scenario import ScenarioError, path_section

    sec = path_section(table, "start request", "path")

    def no_default():
        raise ScenarioError("start request: key 'path.fillet_radius' is needed in a start request")

    try:
        return sec.path(no_default), float(sec.ref_lead)
    except PathGeometryError as exc:
        raise ScenarioError(f"start request: [path]: {exc}") from None


def _not_formation(fleet, req) -> Reply | None:
    """A refusal when the mission is not a formation mission (an exploration steers its own slots and speed)."""
    m = getattr(fleet.mission, "inner", fleet.mission)
    if isinstance(m, (FormationMission, IdleMission)):
        return None
    return Reply(False, f"{req.cmd}: the {m.kind} mission sets its own slots and speed", req.cmd)


def _slots(fleet, ctx, req, now_s):
    if (refused := _not_formation(fleet, req)) is not None:
        return refused, []
    f = ctx.controller.formation
    ox, oy = np.array(f.offsets_x, dtype=float), np.array(f.offsets_y, dtype=float)
    names = [s.name for s in fleet.slots]
    for role, (dx, dy) in req.slots.items():
        if role not in names:
            return Reply(False, f"slots: no such rover {role!r} (followers: {', '.join(names[1:])})", req.cmd), []
        j = names.index(role)
        if j == 0:
            return Reply(False, f"slots: {role!r} is the leader (its slot is the origin)", req.cmd), []
        ox[j], oy[j] = dx, dy
    plan, bad = _replan(fleet, ctx, ox, oy, ctx.v_d)
    if bad:
        return Reply(False, bad, req.cmd), []
    _set_plan(fleet, plan)
    ctx.controller.formation = replace(f, offsets_x=ox, offsets_y=oy)
    roles = getattr(fleet.mission, "roles", None)
    if roles is not None:
        roles.offsets_x, roles.offsets_y = ox.copy(), oy.copy()
    return Reply(True, "slots: " + ", ".join(f"{r} ({dx:g}, {dy:g})" for r, (dx, dy) in req.slots.items()),
                 req.cmd), []


def _replan(fleet, ctx, ox, oy, v_d: float):
    """(plan, refusal) for new slots or speed: a mission that slows on a speed plan gets one made for the
    new values (the old plan no longer holds); any other keeps its speed, so what some slot cannot hold
    at v_d is refused (the operator asked for that speed), as before."""
    m = getattr(fleet.mission, "inner", fleet.mission)
    path = _mission_path(fleet, ctx)
    if getattr(m, "speed_plan", None) is None:
        return None, _infeasible(fleet, ctx, path, ox, oy, v_d)
    return _speed_plan(fleet, ctx, path, ox, oy, v_d, getattr(m, "ref_lead", ctx.ref_lead))


def _set_plan(fleet, plan) -> None:
    m = getattr(fleet.mission, "inner", fleet.mission)
    if isinstance(m, FormationMission):
        m.speed_plan = plan


def _speed(fleet, ctx, req, now_s):
    if (refused := _not_formation(fleet, req)) is not None:
        return refused, []
    v = float(req.v_d)
    if not (v > max(ctx.min_speed, 0.0) and v <= ctx.max_speed):
        return Reply(False, f"speed: v_d {v:g} outside the vehicle's limits ({max(ctx.min_speed, 0.0):g}, "
                     f"{ctx.max_speed:g}] units/s", req.cmd), []
    if ctx.rejoin_speed_max is not None and v >= ctx.rejoin_speed_max:
        return Reply(False, f"speed: v_d {v:g} at or above the rejoin speed cap {ctx.rejoin_speed_max:g} units/s "
                     f"(a rover that fell behind could never catch up)", req.cmd), []
    f = ctx.controller.formation
    plan, bad = _replan(fleet, ctx, f.offsets_x, f.offsets_y, v)
    if bad:
        return Reply(False, bad, req.cmd), []
    _set_plan(fleet, plan)
    m = getattr(fleet.mission, "inner", fleet.mission)
    old = ctx.v_d
    if isinstance(m, FormationMission):
        if m.start_s is not None:  # the reference point stays where it is: s0 + v_d t is continuous
            t = fleet.mission_time_s or 0.0
            m._s0 += (m.v_d - v) * t
        m.v_d = v
    ctx.v_d = v
    ctx.controller.formation = replace(f, v_d=v)
    return Reply(True, f"speed: v_d {old:g} -> {v:g} units/s", req.cmd), []


def _gains(fleet, ctx, req, now_s, loaded):
    g = loaded.get("gains")
    if g is None:
        return Reply(False, "gains: this station cannot load gains files", req.cmd), []
    ctx.controller.gains = g
    ctl = getattr(fleet.mission, "controller", None) or getattr(fleet.mission, "ctrl", None)
    if ctl is not None and ctl is not ctx.controller and hasattr(ctl, "gains"):
        ctl.gains = g
    return Reply(True, f"gains: loaded {req.gains}", req.cmd), []


def apply_operation(fleet, ctx: MissionContext | None, req: Request, now_s: float,
                    loaded: dict | None = None) -> tuple[Reply, list[Send]]:
    """One mission command; ``loaded``: what the shell read for it (``gains``: a Gains, ``path`` and
    ``ref_lead``: a scenario's). Returns (reply, sends)."""
    if ctx is None:
        return Reply(False, f"{req.cmd}: this station has no mission commands", req.cmd), []
    loaded = loaded or {}
    if req.cmd == "start":
        return _start(fleet, ctx, req, now_s, loaded)
    if req.cmd == "gains":
        return _gains(fleet, ctx, req, now_s, loaded)
    return {"pause": _pause, "resume": _resume, "abort": _abort, "slots": _slots,
            "speed": _speed}[req.cmd](fleet, ctx, req, now_s)
