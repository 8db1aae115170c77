"""The fleet core: per-rover state from telemetry, link supervision, bring-up,
and one ``tick(now_s)`` for the whole fleet. Pure: no sockets, no clock, no
files; time is always a parameter, MAVLink bytes never appear here (the I/O
shell encodes what ``tick`` and ``on_event`` ask for).

One rover per slot; slot 0 is the formation leader, slot order is the
scenario's robot order. State is arrays of shape (R,); events are applied in
batches (``on_events``: positions vectorised, the rest one by one in arrival
order); supervision and control are vectorised.

Data flow::

    events (protocols.codec) -> on_events([(slot, ev, now_s)], passed) -> [Send]
        (events the fleet does not use, e.g. sensor reports, go to ``passed``
        with the rover's world pose when they arrived: a pose is converted once)
    tick(now_s): supervisor (lost / duplicate / retry timers) -> [Send]
                 -> mission.step (FormationMission: formation controller on
                    predicted poses -> limits)
                 -> avoidance stage (world units, optional) -> recorded
                 -> setpoints (forward_m_s, yaw_rate_rad_s NED) for ACTIVE rovers
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from protocols import profile as P
from protocols.codec import (Attitude, CommandAck, EkfStatus, GlobalPosition, Heartbeat, LocalPosition, ParamValue,
                             StatusText, SysStatus)
from gcs.control.approach import plan_start_approach
from gcs.control.path import leader_progress, reference_curvature
from protocols.codec.batch_slow import SlowBlock
from protocols.frames import WorldFrame, yaw_ned_to_theta

from . import telemetry_checks as checks
from .authority import Authority
from .bringup import BRINGUP, RETRYING, SUPERVISED, Action, Input, Phase, transition
from .leader_loss import FormationRoles
from .pacing import Pacer, PacingParams, host_groups
from .plausibility import PlausibilityParams
from .recording import DEFAULT_CAPACITY, Recording
from .resume import Resume
from .slow_columns import _last_per_link, apply_slow
from .vehicle import REQUESTED, VehicleView

log = logging.getLogger("gcs.fleet")

PHASES: tuple[Phase, ...] = tuple(Phase)
_CODE = {ph: i for i, ph in enumerate(PHASES)}
_RETRYING_CODES = np.array([_CODE[p] for p in RETRYING])
_SUPERVISED_CODES = np.array([_CODE[p] for p in SUPERVISED])
ACTIVE = _CODE[Phase.ACTIVE]
STALE = _CODE[Phase.STALE]
REFUSED = _CODE[Phase.REFUSED]
LOST = _CODE[Phase.LOST]
#: the event types the fleet uses; ``on_events`` passes every other one on (sensor reports)
FLEET_EVENT_TYPES = frozenset({Heartbeat, GlobalPosition, Attitude, LocalPosition, CommandAck, StatusText,
                               SysStatus, ParamValue, EkfStatus})
WAIT_READY = _CODE[Phase.WAIT_READY]
_BRINGUP_CODES = np.array([_CODE[p] for p in BRINGUP])
# phase code -> in that set (``_IN_X[self.phase]``: one lookup per tick where np.isin sorts; same booleans)
_IN_RETRYING, _IN_SUPERVISED, _IN_BRINGUP = (np.isin(np.arange(len(PHASES)), c)
                                             for c in (_RETRYING_CODES, _SUPERVISED_CODES, _BRINGUP_CODES))
#: inputs that answer (or end) a bring-up request: its rover is no longer in flight (gcs.fleet.pacing)
_ANSWERS = frozenset({Input.STREAMS_DONE, Input.GUIDED_ACCEPTED, Input.ARM_ACCEPTED, Input.REJECTED, Input.TIMEOUT})
_PACED = (Action.REQUEST_STREAMS, Action.SET_GUIDED, Action.ARM)


@dataclass(frozen=True)
class RoverSlot:
    """One rover of the fleet: its role name, expected sysid and link (for messages).

    ``network`` names the sysid space the link belongs to ("" = the default one:
    direct links and the config's own Zenoh fleet); the duplicate-sysid check
    compares links within one space only, since one MAVLink network has sysids
    1..255 and a bigger fleet spans several."""

    name: str
    sysid: int
    link: str
    network: str = ""


@dataclass(frozen=True)
class FleetParams:
    lost_timeout_s: float = P.DEFAULT_LINK_LOST_TIMEOUT_S
    retry_s: float = 1.0
    telemetry_intervals_s: dict = field(default_factory=lambda: dict(P.GCS_REQUESTED_INTERVALS_S))
    #: dead-reckon each pose from its telemetry time to the tick time (v, omega held)
    predict: bool = True
    max_prediction_s: float = 1.0
    #: mission length (s of the fleet clock); None = until stopped
    duration_s: float | None = None
    nominal_dt_s: float = 0.1
    #: an ACTIVE rover whose last accepted position is older than this is STALE (held); None: never
    stale_timeout_s: float | None = 1.0
    #: a LOST alarm over Zenoh waits this long for the router-lost signal (gcs.fleet.alarms)
    alarm_grace_s: float = 0.5
    #: vehicle-state authority (gcs.fleet.authority): "operator" | "auto" re-arming after a rover was
    #: taken from us; the speed cap (world units/s, None: none) of a rover rejoining the formation
    rearm: str = "operator"
    rejoin_speed_max: float | None = None
    #: what the formation does without its leader (gcs.fleet.leader_loss): "hold" | "promote"
    on_leader_loss: str = "hold"
    #: ticks the mission recording ring keeps (gcs.fleet.recording; the service sizes it from [limits])
    record_ticks: int = DEFAULT_CAPACITY
    #: parameters conflicting with the scenario (gcs.fleet.vehicle): "warn" | "refuse" (not armed)
    param_policy: str = "warn"
    #: when the bring-up's requests go out (token budget, in flight, back-off, log lines): gcs.fleet.pacing
    pacing: PacingParams = PacingParams()

    def __post_init__(self) -> None:
        checks.check_stale_timeout(self.stale_timeout_s, self.lost_timeout_s)
        for name in ("lost_timeout_s", "retry_s", "max_prediction_s", "nominal_dt_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be > 0, got {self.duration_s!r}")


@dataclass(frozen=True)
class Send:
    """A bring-up/shutdown command the shell must encode and send to a slot."""

    slot: int
    action: Action
    #: REQUEST_STREAMS: the parameters to ask (None: all of gcs.fleet.vehicle.REQUESTED; a retry asks
    #: only those not answered yet, gcs.fleet.pacing)
    params: tuple[str, ...] | None = field(default=None, compare=False)


@dataclass(frozen=True)
class TickOutput:
    sends: tuple[Send, ...]
    send_mask: np.ndarray  # (R,) bool: send a setpoint to these slots
    forward_m_s: np.ndarray  # (R,)
    yaw_rate_rad_s: np.ndarray  # (R,) NED, positive = right turn
    done: bool  # the mission duration is over


@dataclass(frozen=True)
class MissionStep:
    """What a mission commands in one tick, world units: v (R,) units/s forward, w (R,) rad/s CCW;
    ``t_s`` mission time, ``ref_xy`` the reference point (recorded), ``done`` the mission is over."""

    t_s: float
    v: np.ndarray
    w: np.ndarray
    ref_xy: tuple[float, float]
    done: bool


class FormationMission:
    """The formation mission the fleet's tick steps: it starts once every rover is
    commandable; the reference point runs along ``path`` (s_ref = s0 + v_d * t, s0 =
    projection of the leader at the start + ``ref_lead``, as in gcs.lab.closedloop);
    ``controller`` (gcs.control.formation) on the poses given, then ``limit(v, w,
    v_prev, dt)``, the actuator limits; no leader, no formation: all stop.

    The seam for other mission kinds: an object with ``start_s``, ``duration_s`` and
    ``step(now_s, x, y, th, v_prev, commandable) -> MissionStep | None`` (None: not
    started, nothing to command)."""

    kind = "formation"

    def __init__(self, *, controller, path, ref_lead: float, v_d: float, limit, duration_s: float | None = None,
                 nominal_dt_s: float = 0.1, on_leader_loss: str = "hold", speed_plan=None) -> None:
        self.controller, self.path, self.ref_lead, self.v_d = controller, path, float(ref_lead), float(v_d)
        self.speed_plan, self._lag = speed_plan, 0.0  # gcs.control.speed_plan; _lag: behind v_d (units)
        self.approach, self._approach = False, None  # [scenario] approach: gcs.control.approach at mission start
        self.limit, self.duration_s, self.nominal_dt_s = limit, duration_s, float(nominal_dt_s)
        self.start_s: float | None = None
        self._s0 = 0.0
        self._ctl_state = controller.initial_state(1) if controller is not None else None
        self._last_ctl_s: float | None = None
        f = getattr(controller, "formation", None)  # roles and the leader-loss policy (gcs.fleet.leader_loss)
        self.roles = None if f is None else FormationRoles(len(f.offsets_x), f.offsets_x, f.offsets_y, on_leader_loss)

    def progress(self, now_s: float) -> dict:
        """Where the mission is at ``now_s`` (gcs.fleet.mission_state): mission time ``t_s``
        (None: not started) and the reference point's arc length ``s_ref`` along the path."""
        if self.start_s is None:
            return {"t_s": None, "s_ref": None}
        t = now_s - self.start_s
        s = self._s0 + self.v_d * t
        return {"t_s": t, "s_ref": s if self._approach is None else self._approach.path_s(s)}

    def resume(self, t_s: float, s_ref: float, now_s: float) -> None:
        """Continue a mission exported by :meth:`progress`: mission time ``t_s`` and arc length
        ``s_ref`` at ``now_s`` (the controller's memory of the previous errors starts afresh)."""
        self.start_s = now_s - float(t_s)
        self._s0 = float(s_ref) - self.v_d * float(t_s)
        self._last_ctl_s, self._approach = None, None  # s_ref is the path's: resumed on the path itself
        self._ctl_state = self.controller.initial_state(1) if self.controller is not None else None

    def step(self, now_s: float, x, y, th, v_prev, commandable) -> MissionStep | None:
        if self.start_s is None and commandable.all():
            self.start_s = now_s
            self._s0 = float(self.path.project(x[0], y[0])) + self.ref_lead
            self._last_ctl_s = None
            log.info("all %d rovers active: mission starts (reference at s = %.1f)", len(x), self._s0)
            self._plan_approach(x[0], y[0], th[0])
        if self.start_s is None:
            return None
        t = now_s - self.start_s
        done = self.duration_s is not None and t >= self.duration_s
        dt = self.nominal_dt_s if self._last_ctl_s is None else min(max(now_s - self._last_ctl_s, 1e-3), 1.0)
        self._last_ctl_s = now_s
        order, hold, changed = np.arange(len(x)), not commandable[0], False
        if self.roles is not None:
            changed, hold = self.roles.update(t, self.path, x, y, th, commandable)
            order = self.roles.order
            if changed:  # a follower took over: the reference restarts from its own progress
                self._s0 = float(self.path.project(x[order[0]], y[order[0]])) + self.ref_lead - self.v_d * t
                self._ctl_state = self.controller.initial_state(1)
        if hold:  # leader lost, policy hold: the reference point stands still
            self._s0 -= self.v_d * dt
        s_ref, v_lead = np.array([self._s0 + self.v_d * t]), None
        if self.speed_plan is not None:
            s_ref, v_lead = self._planned_reference(t, dt, hold, changed)
        if self._approach is not None and (changed or self._approach.joined(float(s_ref[0]))):
            if not changed:  # on the path from here: s_ref becomes the path's arc length again
                self._s0, s_ref = self._approach.path_s(self._s0), np.array([self._approach.path_s(s_ref[0])])
            self._approach = None
        if self._approach is not None:
            rx, ry, kappa = self._approach.reference(s_ref)
        else:
            rx, ry = self.path.point(s_ref)
            kappa = reference_curvature(self.path, s_ref, self.ref_lead, self._lead_s(x[order[0]], y[order[0]], s_ref))
        rx, ry = np.atleast_1d(rx).astype(float), np.atleast_1d(ry).astype(float)
        vp = v_prev[order][None, :]
        vc, wc, self._ctl_state = self.controller.step(
            t, x[order][None, :], y[order][None, :], th[order][None, :], rx, ry, vp, self._ctl_state, dt,
            np.atleast_1d(kappa).astype(float), v_lead)
        vc, wc = self.limit(vc, wc, vp, dt)
        v, w = np.empty(len(x)), np.empty(len(x))
        v[order], w[order] = vc[0], wc[0]
        if hold:
            v[:] = 0.0  # no leader, no formation: followers stop (ArduPilot holds them)
            w[:] = 0.0
        return MissionStep(t, v, w, (float(rx[0]), float(ry[0])), done)

    def _plan_approach(self, x, y, th) -> None:
        """With ``approach`` (and no speed plan): the leader's start approach (gcs.control.approach), where an
        unplanned start would sweep the slots out; logged either way."""
        f = getattr(self.controller, "formation", None)
        if not self.approach and f is not None and len(f.offsets_x) > 1:
            log.info("start approach off ([scenario] approach = false)")
        if not self.approach or self.speed_plan is not None or f is None or len(f.offsets_x) < 2:
            return
        self._approach, note = plan_start_approach(self.path, x, y, th, self.v_d, f.offsets_x, f.offsets_y,
                                                   f.actuator.max_speed, self.ref_lead)
        if self._approach is not None:
            self._s0 = self.ref_lead
        log.info("%s", note)

    def _lead_s(self, x, y, s_ref):
        """The leader's progress for the feed-forward of a path made of segments (None: nominal)."""
        return leader_progress(self.path, x, y, s_ref, self.ref_lead) if hasattr(self.path, "segment_index") else None

    def _planned_reference(self, t: float, dt: float, hold: bool, changed: bool):
        """The reference of a speed plan: ``_lag`` behind where v_d would have it, the lag growing by
        (v_d - planned speed) * dt (not while holding; reset when a follower takes over the lead)."""
        if changed:
            self._lag = 0.0
        s = self._s0 + self.v_d * t - self._lag
        v = float(self.speed_plan.speed(s - self.ref_lead))
        if not hold:
            self._lag += (self.v_d - v) * dt
        return np.array([s]), np.array([v])


class Fleet:
    """The whole fleet's state and its one tick.

    ``controller``, ``path``, ``ref_lead``, ``v_d``, ``limit``: the
    :class:`FormationMission` the tick steps (``mission``; another mission object
    with the same ``step`` may replace it before the start).
    ``avoid`` (optional, may be set later): a stage of the tick after the
    limits, ``avoid(x, y, th, v, w, mask, now_s) -> (v, w)``, all world units
    (poses the controller used, commands of the ``mask`` rovers); what it
    returns is what is recorded and sent.
    """

    def __init__(self, slots, *, controller, path, ref_lead: float, v_d: float, limit, frame: WorldFrame,
                 params: FleetParams = FleetParams(), avoid=None,
                 plausibility: PlausibilityParams | None = None) -> None:
        if not slots:
            raise ValueError("a fleet needs at least one rover")
        ids = [(s.network, s.sysid) for s in slots]
        if len(set(ids)) != len(ids):
            raise ValueError(f"two slots expect the same sysid in one sysid space: {ids}")
        self.slots = tuple(slots)
        self.mission = FormationMission(controller=controller, path=path, ref_lead=ref_lead, v_d=v_d, limit=limit,
                                        duration_s=params.duration_s, nominal_dt_s=params.nominal_dt_s,
                                        on_leader_loss=params.on_leader_loss)
        self.frame, self.params, self.avoid = frame, params, avoid
        r = len(slots)
        self.n = r
        self._slot_of_sysid = {(s.network, s.sysid): i for i, s in enumerate(slots)}
        self.phase = np.full(r, _CODE[Phase.WAIT_HEARTBEAT], dtype=np.int16)
        self.retry_due_s = np.full(r, math.inf)
        self._fresh = np.zeros(r, dtype=bool)  # the queued request is a phase's first (not a retry)
        self.attempts = np.zeros(r, dtype=np.int64)
        self.streams_answered = np.zeros(r, dtype=np.int64)
        self.last_heartbeat_s = np.full(r, -math.inf)
        self.last_heard_s = np.full(r, -math.inf)  # any message of the rover's own sysid (not LOST in bring-up)
        self.pacing = Pacer(host_groups(slots), params.pacing)  # when bring-up requests go out
        self.mode = np.full(r, -1, dtype=np.int64)
        self.armed = np.zeros(r, dtype=bool)
        # pose in world units, with the fleet-clock time it was received
        self.have_pose = np.zeros(r, dtype=bool)
        self.x, self.y, self.th = np.zeros(r), np.zeros(r), np.zeros(r)
        self.v, self.omega = np.zeros(r), np.zeros(r)
        self.pose_s = np.full(r, -math.inf)
        self.have_attitude = np.zeros(r, dtype=bool)
        self.gpi_heading = np.zeros(r, dtype=bool)  # the last GLOBAL_POSITION_INT carried a heading
        self.heading_boot_ms = np.zeros(r, dtype=np.int64)  # its time_boot_ms
        self.local_ne = np.full((r, 2), math.nan)
        self.last_cmd_v = np.zeros(r)
        self.lost_since_s = np.full(r, math.nan)
        self.authority = Authority(r, params.rearm, params.rejoin_speed_max)
        self.vehicle = VehicleView(r, [s.sysid for s in slots], params.param_policy)  # readiness, answers, params
        self._rebooted: list[tuple[int, float]] = []  # (slot, time) reboots seen in positions, to apply
        # back from LOST on the first position (gcs.fleet.resume); (slot, time) resumes to apply
        self.resume = Resume(r, params.retry_s)
        self._resuming: list[tuple[int, float]] = []
        self.last_text: list[str | None] = [None] * r
        self.sys_status: list[dict | None] = [None] * r
        # (network, sysid) -> {slot whose link heard it: last heartbeat time}
        self._heard: dict[tuple[str, int], dict[int, float]] = {}
        self._heard_multi: set[tuple[str, int]] = set()  # the keys of _heard heard on more than one link
        self._foreign_logged: set[tuple[int, int]] = set()
        self.duplicates: dict[tuple[str, int], tuple[int, ...]] = {}  # (network, sysid) -> slots whose links carry it
        self.counts = {"events": 0, "foreign_sysid": 0, "nonfinite_setpoints": 0, "rejected": 0, "ticks": 0}
        # what was commanded in the mission, tick by tick, the last params.record_ticks (see trajectory_arrays)
        self.recording = Recording(params.record_ticks)
        self.record = True
        self._last_tick_s = -math.inf
        # plausible telemetry, freshness, alarms (gcs.fleet.telemetry_checks)
        self.checks = checks.TelemetryChecks(self, plausibility or PlausibilityParams())
        # no mission (gcs.fleet.operations): the bring-up stops at HELD before arming
        self.hold_unarmed = False

    # --------------------------------------------------------------- helpers

    def phase_of(self, slot: int) -> Phase:
        return PHASES[int(self.phase[slot])]

    def _label(self, i: int) -> str:
        s = self.slots[i]
        return f"rover {s.name!r} (sysid {s.sysid}, {s.link})"

    def _apply(self, i: int, inp: Input, now_s: float, why: str | None = None) -> list[Send]:
        before = self.phase_of(i)
        idle = inp is Input.STREAMS_DONE and self.hold_unarmed
        if idle:  # no mission (gcs.fleet.operations): HELD, not armed
            inp, why = Input.HOLD, "no mission: held, not armed"
        action, after = transition(before, inp)
        self.phase[i] = _CODE[after]
        # resumed on a position, and its first heartbeat since says it is no longer ours: back after LOST
        seen_before = Phase.LOST if inp is Input.HEARTBEAT_OTHER and self.resume.unconfirmed[i] else before
        pace = self.pacing
        if after is not before or inp in _ANSWERS:
            pace.clear(i, pending=after is not before)  # a late answer leaves a queued retry queued
        if after is not before:
            pace.count("transitions")
            if after is Phase.LOST:
                pace.count("lost")
            log.log(logging.INFO if pace.lines.allow() else logging.DEBUG, "%s: %s -> %s (%s)", self._label(i),
                    before.name, after.name, why or inp.value)
            self.checks.on_phase(i, before, after, why or inp.value, now_s)
            self.resume.on_transition(i, before, after, bool(self.armed[i]) and int(self.mode[i]) == P.RoverMode.GUIDED,
                                      now_s)
        sends: list[Send] = []
        retrying = after in RETRYING and action in _PACED
        if action is Action.HOLD or (action in _PACED and not retrying):
            sends.append(self._request(i, action, now_s, after is not before, retrying=False))
        if idle and self.armed[i]:  # e.g. back armed after an abort while it was LOST
            sends.append(Send(i, Action.DISARM))
        if retrying:
            self.attempts[i] = self.attempts[i] + 1 if after is before else 1
            if after is before:  # what the vehicle answered, not "no answer" when it refused
                answered = bool(self.vehicle.answered[i]) or (after is Phase.REQUEST_STREAMS
                                                              and self.streams_answered[i] > 0)
                pace.on_timeout(i, answered)
                self.vehicle.retry_line(i, self._label(i), after.value, int(self.attempts[i]), pace.lines.allow())
            else:
                pace.no_answer[i] = 0
            self.retry_due_s[i] = math.inf  # the timer starts when the request goes out
            self._fresh[i] = after is not before
            if pace.want(i, self._frames(i, action, after is not before)):
                sends.append(self._request(i, action, now_s, after is not before))
        elif after not in RETRYING:
            self.retry_due_s[i] = math.inf
        if action is Action.REPORT_LOST:
            self.lost_since_s[i] = now_s
        elif before is Phase.LOST and after is not Phase.LOST:
            log.log(self._loud(logging.WARNING), "%s is back after %.1f s", self._label(i),
                    now_s - self.lost_since_s[i])
            self.lost_since_s[i] = math.nan
        elif action is Action.REFUSE:
            s = self.slots[i].sysid
            others = [self.slots[j].link for j in self.duplicates.get((self.slots[i].network, s), ()) if j != i]
            log.error("%s REFUSED: a vehicle with sysid(s) %s is heard on more than one link (%s); not commanding "
                      "it until only one link carries each sysid (check SYSID_THISMAV)", self._label(i),
                      sorted(k[1] for k, v in self.duplicates.items() if i in v), ", ".join(others) or "another link")
        elif action is Action.STOP_COMMANDING:
            log.warning("%s is no longer armed in GUIDED (mode %d, armed %s): setpoints paused", self._label(i),
                        self.mode[i], bool(self.armed[i]))
        if self.authority.on_transition(i, seen_before, inp, after, armed=bool(self.armed[i]), mode_name=_mode_name(
                int(self.mode[i])), mission_started=self.mission.start_s is not None, now_s=now_s):
            log.log(self._loud(logging.WARNING), "%s: %s; %s", self._label(i), self.authority.reason[i],
                    "rearm = \"auto\": re-admitted" if self.authority.rearm == "auto"
                    else "not active yet since the operator's consent: bring-up goes on")
            sends += self._apply(i, Input.READMIT, now_s)
        elif after is Phase.WAITING_OPERATOR and before is not after:
            log.log(self._loud(logging.WARNING), "%s waits for the operator (%s): `gcs ctl readmit %d`", self._label(i),
                        self.authority.reason[i], self.slots[i].sysid)
        return sends

    def _loud(self, level: int) -> int:
        """``level`` while the fleet's budget of per-rover bring-up lines lasts, then DEBUG (gcs.fleet.pacing)."""
        return level if self.pacing.lines.allow() else logging.DEBUG

    def _frames(self, i: int, action: Action, fresh: bool) -> int:
        """The frames of rover ``i``'s request (what the pacing budget counts)."""
        if action is not Action.REQUEST_STREAMS:
            return 1
        n = len(self.params.telemetry_intervals_s)
        return n + (len(REQUESTED) if fresh else self.vehicle.params_missing(i, self.params.pacing.param_tries))

    def _request(self, i: int, action: Action, now_s: float, fresh: bool, retrying: bool = True) -> Send:
        """Rover ``i``'s request goes out now: its retry timer (with back-off), only the parameters still
        missing on a retry of the telemetry request."""
        params = None
        if action is Action.REQUEST_STREAMS:
            params = self.vehicle.params_to_ask(i, fresh, self.params.pacing.param_tries)
        if retrying:
            self.retry_due_s[i] = now_s + self.pacing.delay_s(i, self.params.retry_s)
            if action is Action.REQUEST_STREAMS:
                self.streams_answered[i] = 0
            self.vehicle.on_sent(i)
            self.pacing.count("requests")
            if not fresh:
                self.pacing.count("retries")
        return Send(i, action, params)

    def _release(self, now_s: float) -> list[Send]:
        """The queued bring-up requests that fit this tick's budget (gcs.fleet.pacing)."""
        sends = []
        for i in self.pacing.release():
            ph = self.phase_of(i)
            if ph in RETRYING:  # (always: leaving the phase clears the queue entry)
                sends.append(self._request(i, RETRYING[ph], now_s, bool(self._fresh[i])))
        return sends

    def _summarise(self, now_s: float) -> None:
        if now_s < self.pacing.next_summary_s:
            return
        counts = np.bincount(self.phase, minlength=len(PHASES))
        line = self.pacing.summary(now_s, {ph.name: int(c) for ph, c in zip(PHASES, counts.tolist())})
        if line is not None:
            log.info("%s", line)

    def apply_input(self, slot: int, inp: Input, now_s: float) -> list[Send]:
        """An operator's input (Input.READMIT / HOLD / RELEASE) to one rover, through the table."""
        return self._apply(slot, inp, now_s)

    def _apply_reboots(self) -> list[Send]:
        """The resumes (gcs.fleet.resume) and reboots seen in the positions just applied."""
        sends: list[Send] = []
        for i, t in self._resuming:
            sends += self._apply(i, Input.POSE_FRESH, t, "resumed on its first position after the loss (armed in "
                                 "GUIDED at its last heartbeat, streaming)")
        self._resuming = []
        for i, t in self._rebooted:
            log.warning("%s rebooted (boot time went back)", self._label(i))
            sends += self._apply(i, Input.REBOOTED, t)
        self._rebooted = []
        return sends

    # ---------------------------------------------------------------- events

    def on_event(self, slot: int, ev, now_s: float) -> list[Send]:
        """Apply one decoded event that arrived on ``slot``'s link."""
        self.counts["events"] += 1
        if isinstance(ev, Heartbeat):
            if ev.mav_type == P.MAV_TYPE_GCS:
                return []
            key = (self.slots[slot].network, ev.sysid)
            heard = self._heard.setdefault(key, {})
            heard[slot] = now_s
            if len(heard) > 1:
                self._heard_multi.add(key)
        if ev.sysid != self.slots[slot].sysid:
            self.counts["foreign_sysid"] += 1
            if (slot, ev.sysid) not in self._foreign_logged:
                self._foreign_logged.add((slot, ev.sysid))
                log.warning("link %s of rover %r carries sysid %d (expected %d): ignored", self.slots[slot].link,
                            self.slots[slot].name, ev.sysid, self.slots[slot].sysid)
            return []
        i = slot
        self.last_heard_s[i] = now_s
        if isinstance(ev, Heartbeat):
            self.last_heartbeat_s[i] = now_s
            self.mode[i], self.armed[i] = ev.custom_mode, ev.armed
            guided = ev.armed and ev.custom_mode == P.RoverMode.GUIDED
            if self.resume.hold_heartbeat(i, self.phase[i] == LOST, guided, now_s):
                return []  # back from LOST: resumes on its first position (gcs.fleet.resume)
            sends = self._apply(i, Input.HEARTBEAT_GUIDED if guided else Input.HEARTBEAT_OTHER, now_s)
            self.resume.heard(i)
            return sends
        if isinstance(ev, GlobalPosition):
            self._positions([i], [ev], [now_s])
            return self._apply_reboots()
        if isinstance(ev, Attitude):
            if not self.gpi_heading[i]:
                self.th[i] = yaw_ned_to_theta(ev.yaw_rad)
            self.omega[i] = -ev.yaw_rate_rad_s
            self.have_attitude[i] = True
            return []
        if isinstance(ev, LocalPosition):
            self.local_ne[i] = (ev.north_m, ev.east_m)
            return []
        if isinstance(ev, CommandAck):
            return self._on_ack(i, ev, now_s)
        if isinstance(ev, StatusText):
            self.last_text[i] = ev.text
            self.vehicle.on_text(i, ev.text)
            log.log(self._loud(logging.INFO), "%s says: %s", self._label(i), ev.text)
            return []
        if isinstance(ev, ParamValue):
            self.vehicle.on_param(i, self._label(i), ev)
            return []
        if isinstance(ev, EkfStatus):
            self.vehicle.on_ekf(i, ev)
            return []
        if isinstance(ev, SysStatus):
            self.sys_status[i] = {"voltage_v": ev.voltage_v, "battery_remaining_pct": ev.battery_remaining_pct,
                                  "drop_rate_comm_pct": ev.drop_rate_comm_pct, "errors_comm": ev.errors_comm}
            return []
        return []

    def on_events(self, items, passed: list | None = None) -> list[Send]:
        """Apply a batch of ``(slot, event, now_s)`` in arrival order, like
        ``on_event`` one by one, except that the batch's GLOBAL_POSITION_INT
        (the tick-rate stream, nearly all the traffic of a big fleet) are applied
        together at the end, vectorised, the last one per rover winning.

        Events of a type the fleet does not use (not in ``FLEET_EVENT_TYPES``:
        sensor reports) are appended to ``passed`` (if given) as ``(slot, ev,
        pose)``, pose = ``(x, y, theta)`` world of the slot's rover when the
        event arrived: from its latest GLOBAL_POSITION_INT before it in the
        batch (a rover sends a scan in the same tick as the position it belongs
        to), else the fleet's pose from before the batch, None if it has none.
        Each position is converted to world once, for the fleet and for them."""
        sends: list[Send] = []
        pos_slots, pos_evs, pos_t = [], [], []
        latest: dict[int, int] = {}  # slot -> index in pos_* of its latest position so far
        refs: list[tuple] = []  # (slot, ev, index in pos_* or -1, pose before the batch)
        slots = self.slots
        chunks: list = []  # positions in arrival order: lists of events and column blocks (Station.feed_batch)
        for slot, ev, now_s in items:
            if slot is None:  # a PositionBlock (no sensor reports to place in that batch), times in now_s
                if passed is not None:
                    raise ValueError("a position block in a batch with sensor reports to place")  # a bug of ours
                if ev.__class__ is SlowBlock:  # the slow streams as columns (gcs.fleet.slow_columns)
                    sends += apply_slow(self, ev, now_s)
                    continue
                chunks += [(pos_slots, pos_evs, pos_t), self._own_positions(ev, now_s)]
                pos_slots, pos_evs, pos_t = [], [], []
                continue
            cls = type(ev)
            if cls is GlobalPosition and ev.sysid == slots[slot].sysid:
                self.counts["events"] += 1
                latest[slot] = len(pos_slots)
                pos_slots.append(slot)
                pos_evs.append(ev)
                pos_t.append(now_s)
                continue
            sends += self.on_event(slot, ev, now_s)
            if passed is not None and cls not in FLEET_EVENT_TYPES:
                before = ((float(self.x[slot]), float(self.y[slot]), float(self.th[slot]))
                          if self.have_pose[slot] else None)
                refs.append((slot, ev, latest.get(slot, -1), before, now_s - float(self.pose_s[slot])))
        wanted = sorted({r[2] for r in refs if r[2] >= 0})
        if chunks:
            self._position_chunks(chunks + [(pos_slots, pos_evs, pos_t)])
            poses = {}
        else:
            poses = self._positions(pos_slots, pos_evs, pos_t, wanted) if pos_slots else {}
        sends += self._apply_reboots()
        for slot, ev, k, before, age_s in refs:
            if k < 0:
                if self.checks.report_ok(slot, ev, before, before, age_s):
                    passed.append((slot, ev, before))
                continue
            x, y, th, has, accepted = poses[k]
            if not has:  # that GLOBAL_POSITION_INT had no heading: the heading known before
                th = before[2] if before is not None else float(self.th[slot])
            # placed with the position it came with; checked against the rover's accepted pose
            if self.checks.report_ok(slot, ev, (x, y), (x, y) if accepted else before, 0.0 if accepted else age_s):
                passed.append((slot, ev, (x, y, th)))
        return sends

    def _own_positions(self, block, times) -> tuple:
        """A PositionBlock's own-sysid positions as columns; the others one by one (counted, logged)."""
        sysids = getattr(self, "_slot_sysids", None)
        if sysids is None or len(sysids) != len(self.slots):
            sysids = self._slot_sysids = np.array([sl.sysid for sl in self.slots], dtype=np.int64)
        own = block.sysid == sysids[block.links]
        if not own.all():
            evs = block.events()
            for k in np.flatnonzero(~own).tolist():
                self.on_event(int(block.links[k]), evs[k], float(times[k]))
        self.counts["events"] += int(np.count_nonzero(own))
        return (block.links[own], (block.lat_deg[own], block.lon_deg[own], block.heading_rad[own], block.vn_m_s[own],
                                   block.ve_m_s[own], block.time_boot_ms[own]), np.asarray(times)[own])

    def _position_chunks(self, chunks) -> None:
        """Positions of a batch given as chunks in arrival order (lists of events, column blocks)."""
        parts = [(np.asarray(sl, dtype=np.intp), _event_columns(evs), np.asarray(t, dtype=float))
                 if isinstance(evs, list) else (sl, evs, t) for sl, evs, t in chunks if len(sl)]
        if parts:
            self._positions_columns(np.concatenate([p[0] for p in parts]).astype(np.intp),
                                    [np.concatenate(c) for c in zip(*(p[1] for p in parts))],
                                    np.concatenate([p[2] for p in parts]))

    def _positions(self, slots, evs, times, wanted=()) -> dict:
        """``_positions_columns`` of GLOBAL_POSITION_INT events (own sysid checked)."""
        return self._positions_columns(np.asarray(slots, dtype=np.intp), _event_columns(evs), times, wanted)

    def _positions_columns(self, s, cols, times, wanted=()) -> dict:
        """GLOBAL_POSITION_INT of rovers ``slots`` (own sysid checked), vectorised.

        The telemetry plan (protocols.profile): this stream comes at the tick rate
        and its hdg is the heading; ATTITUDE (slow) only stands in while hdg is
        unknown. The turn rate comes from two consecutive headings (ATTITUDE's yaw
        rate arrives only at the slow rate). Every fix is checked by the position gate
        (gcs.fleet.plausibility) against the rover's state before the batch; the last
        accepted one per rover wins, the rejected ones never touch the state.
        Returns ``{k: (x, y, theta, has_heading, accepted)}`` world, for the indices
        ``wanted`` into ``evs`` (converted in the same call)."""
        lat, lon, hdg_all, vn_all, ve_all, boot_all = cols
        times = np.asarray(times, dtype=float)
        has_all = ~np.isnan(hdg_all)
        xa, ya, tha = (np.atleast_1d(a) for a in self.frame.global_to_world(lat, lon, np.where(has_all, hdg_all, 0.0)))
        self.last_heard_s[s] = times  # (arrival order: the last one per rover is the latest)
        ok = self.checks.positions(s, xa, ya, times)
        no_fix = self.vehicle.no_fix(s, lat, lon, self.frame)  # ArduPilot's 0, 0 before its first fix
        if no_fix is not None:
            ok &= ~no_fix
        keep = np.flatnonzero(ok)
        keep = _last_per_link(s, keep)  # the last accepted event per rover wins
        converted = {k: (float(xa[k]), float(ya[k]), float(tha[k]), bool(has_all[k]), bool(ok[k]))
                     for k in wanted}
        if len(keep) == 0:
            return converted
        at = keep
        s = s[keep]
        times = times[keep]
        x, y, th, has = xa[at], ya[at], tha[at], has_all[at]
        vn, ve = vn_all[at], ve_all[at]
        boot = np.asarray(boot_all, dtype=np.int64)[at]
        rebooted = self.authority.reboots_in(s, boot)
        if rebooted.any():
            self._rebooted += [(int(k), t) for k, t, b in zip(s.tolist(), times.tolist(), rebooted.tolist()) if b]
        lost = self.phase[s] == LOST
        if lost.any():  # back from LOST (gcs.fleet.resume): applied with the reboots
            back = self.resume.on_positions(s, lost, rebooted)
            self._resuming += [(int(k), t) for k, t, b in zip(s.tolist(), times.tolist(), back.tolist()) if b]
        self.x[s], self.y[s] = x, y
        # turn rate from two headings
        dt = ((boot - self.heading_boot_ms[s]) % P.TIME_BOOT_MS_MODULUS) / 1000.0
        rate_ok = has & self.gpi_heading[s] & (dt > 0.0) & (dt <= self.params.max_prediction_s)
        d = np.mod(th - self.th[s] + math.pi, 2 * math.pi) - math.pi
        self.omega[s] = np.where(rate_ok, d / np.where(rate_ok, dt, 1.0), self.omega[s])
        self.th[s] = np.where(has, th, self.th[s])
        self.heading_boot_ms[s] = np.where(has, boot, self.heading_boot_ms[s])
        self.gpi_heading[s] = has
        # speed, with the sign: reverse when the velocity points behind the heading
        thi = self.th[s]
        speed = np.hypot(vn, ve) / self.frame.metres_per_unit
        self.v[s] = np.where(ve * np.cos(thi) + vn * np.sin(thi) < 0, -speed, speed)
        self.pose_s[s] = times
        self.have_pose[s] = True
        self.checks.commit(s, x, y, times)
        return converted

    def on_link_down(self, slot: int, now_s: float, why: str) -> list[Send]:
        """The transport says the rover is gone (e.g. its Zenoh liveliness token
        vanished): lost now, without waiting for the heartbeat timeout."""
        if self.phase_of(slot) not in SUPERVISED:
            return []
        return self._apply(slot, Input.LINK_LOST, now_s, why)

    def _on_ack(self, i: int, ev: CommandAck, now_s: float) -> list[Send]:
        ph = self.phase_of(i)
        ok = ev.result == P.MavResult.ACCEPTED
        if ev.result == P.MavResult.IN_PROGRESS:
            return []
        if ph is Phase.REQUEST_STREAMS and ev.command == P.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not ok:
                log.warning("%s refused a SET_MESSAGE_INTERVAL (%s); using its default rates", self._label(i),
                            _result_name(ev.result))
            self.streams_answered[i] += 1
            if self.streams_answered[i] >= len(self.params.telemetry_intervals_s):
                return self._apply(i, Input.STREAMS_DONE, now_s)
            return []
        if ph is Phase.ARMING and ev.command == P.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._ack_input(i, ok, Input.ARM_ACCEPTED, "arm", ev, now_s)
        if ph is Phase.SET_GUIDED and ev.command in (P.MAV_CMD_DO_SET_MODE, P.SET_MODE_ACK_COMMAND):
            return self._ack_input(i, ok, Input.GUIDED_ACCEPTED, "GUIDED", ev, now_s)
        return []

    def _ack_input(self, i, ok, accepted: Input, what: str, ev: CommandAck, now_s: float) -> list[Send]:
        if ok:
            if accepted is Input.GUIDED_ACCEPTED:
                self.vehicle.on_guided(i, now_s)
            else:
                self.vehicle.on_armed(i)
            return self._apply(i, accepted, now_s)
        self.counts["rejected"] += 1
        self.vehicle.on_refused(i, self._label(i), ev.command, ev.result, _result_name(ev.result), self.params.retry_s)
        return self._apply(i, Input.REJECTED, now_s)

    # ------------------------------------------------------------- supervisor

    def supervise(self, now_s: float, drained_s: float | None = None) -> list[Send]:
        """Duplicates, lost links, retry timers. ``drained_s``: the fleet time up
        to which the shell has handled every frame that arrived (it last found
        its inbox empty then; None = now). A heartbeat's age is measured against
        it, so frames still waiting in a backlogged inbox (a big fleet's
        bring-up) do not make rovers LOST; a link is lost in any case once
        ``now_s`` is two timeouts past its last heartbeat."""
        sends: list[Send] = []
        self.pacing.refill()
        # duplicate sysids: heard on more than one link within the lost timeout
        dup_slots: set[int] = set()
        self.duplicates = {}
        multi = self._heard_multi  # (a key heard on one link only, the usual case, is no duplicate)
        for key in [k for k in self._heard if k in multi] if multi else ():  # (in _heard's order)
            heard = self._heard[key]
            live = tuple(sorted(s for s, t in heard.items() if now_s - t <= self.params.lost_timeout_s))
            if len(live) > 1:
                self.duplicates[key] = live
                dup_slots.update(live)
                own = self._slot_of_sysid.get(key)
                if own is not None:
                    dup_slots.add(own)
                    if own not in live:
                        self.duplicates[key] = tuple(sorted(live + (own,)))
        refused = self.phase == REFUSED
        for i in sorted(dup_slots):
            if not refused[i] and self.phase_of(i) is not Phase.STOPPED:
                sends += self._apply(i, Input.DUPLICATE, now_s)
        for i in np.flatnonzero(refused):
            if int(i) not in dup_slots:
                sends += self._apply(int(i), Input.DUPLICATE_CLEARED, now_s)
        # lost links
        t_lost = self.params.lost_timeout_s
        ref_s = now_s if drained_s is None else min(now_s, drained_s)
        heard = np.maximum(self.last_heartbeat_s, self.resume.resumed_s)  # a resume counts as a heartbeat
        bringing_up = _IN_BRINGUP[self.phase]  # in the bring-up, any answer of the rover's counts (not LOST)
        if bringing_up.any():
            heard = np.where(bringing_up, np.maximum(heard, self.last_heard_s), heard)
        lost = _IN_SUPERVISED[self.phase] & ((ref_s - heard > t_lost) | (now_s - heard > 2 * t_lost))
        for i in np.flatnonzero(lost):
            sends += self._apply(int(i), Input.LINK_LOST, now_s, f"no HEARTBEAT for {now_s - self.last_heartbeat_s[i]:.1f} s "
                                 f"(lost_timeout_s {t_lost:g}, fleet clock)")
        for i in self.resume.due(now_s).tolist():  # heard armed in GUIDED while LOST, but no position came
            sends += self._apply(i, Input.HEARTBEAT_GUIDED, now_s, f"heard again, but no position within "
                                 f"{self.resume.wait_s:g} s of its heartbeat: streams requested again")
        sends += self.checks.supervise(now_s, ref_s)
        # the vehicle ready (gcs.fleet.vehicle): arm it
        waiting = self.phase == WAIT_READY
        if waiting.any():
            for i in np.flatnonzero(waiting & self.vehicle.ready(self.have_pose, self.mode, self.last_heartbeat_s)):
                sends += self._apply(int(i), Input.READY, now_s)
        # retry timers
        due = _IN_RETRYING[self.phase] & (now_s >= self.retry_due_s)
        for i in np.flatnonzero(due):
            sends += self._apply(int(i), Input.TIMEOUT, now_s)
        sends += self._release(now_s)
        self._summarise(now_s)
        return sends

    # ------------------------------------------------------------------ tick

    def predicted_poses(self, now_s: float):
        """Poses dead-reckoned from their telemetry time to now_s (v, omega held)."""
        if not self.params.predict:
            return self.x.copy(), self.y.copy(), self.th.copy()
        age = np.clip(np.where(self.have_pose, now_s - self.pose_s, 0.0), 0.0, self.params.max_prediction_s)
        th1 = self.th + self.omega * age
        small = np.abs(self.omega) < 1e-9
        w = np.where(small, 1.0, self.omega)
        dx = np.where(small, self.v * np.cos(self.th) * age, self.v / w * (np.sin(th1) - np.sin(self.th)))
        dy = np.where(small, self.v * np.sin(self.th) * age, -self.v / w * (np.cos(th1) - np.cos(self.th)))
        return self.x + dx, self.y + dy, np.arctan2(np.sin(th1), np.cos(th1))

    @property
    def mission_start_s(self) -> float | None:
        return self.mission.start_s

    @property
    def last_tick_s(self) -> float:
        """Fleet time of the last tick (-inf before the first)."""
        return self._last_tick_s

    @property
    def mission_time_s(self):
        return None if self.mission_start_s is None else self._last_tick_s - self.mission_start_s

    def tick(self, now_s: float, drained_s: float | None = None) -> TickOutput:
        """Supervisor -> mission (formation controller -> limits) -> avoidance -> setpoints, for all rovers."""
        self.counts["ticks"] += 1
        self._last_tick_s = now_s
        sends = self.supervise(now_s, drained_s)
        r = self.n
        commandable = (self.phase == ACTIVE) & self.have_pose
        x, y, th = self.predicted_poses(now_s)
        v = np.zeros(r)
        w = np.zeros(r)
        step = self.mission.step(now_s, x, y, th, np.where(commandable, self.last_cmd_v, self.v), commandable)
        done = step is not None and step.done
        if step is not None:
            v, w = step.v, step.w
            if self.avoid is not None:  # a stage of the tick, in world units, before conversion to MAVLink
                v, w = self.avoid(x, y, th, v, w, commandable, now_s)
                v, w = np.array(v, dtype=float), np.array(w, dtype=float)
            v = self.authority.cap(v, now_s, commandable)  # a rejoining rover catches up at a capped speed
            bad = ~(np.isfinite(v) & np.isfinite(w))
            if bad.any():
                self.counts["nonfinite_setpoints"] += int(bad.sum())
                v[bad] = 0.0
                w[bad] = 0.0
            held = self.phase == STALE  # stale: zero setpoints, never a command from an extrapolated pose
            if held.any():
                v[held] = 0.0
                w[held] = 0.0
            if self.record and not done:
                self.recording.append(step.t_s, x, y, th, v, w, *step.ref_xy)
        self.last_cmd_v = np.where(commandable, v, self.v)
        fwd, yaw_rate = self.frame.command_to_mavlink(v, w)
        fwd = np.clip(np.atleast_1d(fwd), -P.SETPOINT_MAX_SPEED_M_S, P.SETPOINT_MAX_SPEED_M_S)
        yaw_rate = np.clip(np.atleast_1d(yaw_rate), -P.SETPOINT_MAX_YAW_RATE_RAD_S, P.SETPOINT_MAX_YAW_RATE_RAD_S)
        return TickOutput(tuple(sends), commandable | (self.phase == STALE), fwd, yaw_rate, done)

    def stop(self, now_s: float) -> list[Send]:
        """Shutdown: HOLD to every rover we may have armed or steered."""
        sends: list[Send] = []
        for i in range(self.n):
            sends += self._apply(i, Input.STOP, now_s)
        return sends

    # ---------------------------------------------------------------- status

    def status(self, now_s: float, link_counters: dict[int, dict] | None = None, link_state=None) -> dict:
        """Fleet status for ``protocols.keys.encode_status`` (schema fleet-status/1).

        Built column-wise (numpy rounding, one ``tolist()`` per field), then
        zipped into the per-rover dicts: ~10x cheaper than per-rover float()
        and round() calls for a big fleet; same fields and values."""
        hb_age = now_s - self.last_heartbeat_s
        hb_fin = np.isfinite(hb_age).tolist()
        hb_r = np.round(np.where(np.isfinite(hb_age), hb_age, 0.0), 3).tolist()
        names = [PHASES[c].name for c in self.phase.tolist()]
        mode = self.mode.tolist()
        armed = self.armed.tolist()
        have_pose = self.have_pose.tolist()
        px, py, pv = (np.round(a, 3).tolist() for a in (self.x, self.y, self.v))
        pth = np.round(np.degrees(self.th), 2).tolist()
        page = np.round(np.where(self.have_pose, now_s - self.pose_s, 0.0), 3).tolist()
        lfin = np.isfinite(self.local_ne).all(axis=1).tolist()
        lne = np.round(np.where(np.isfinite(self.local_ne), self.local_ne, 0.0), 3).tolist()
        au = self.authority
        reasons, rejoining, reboots = au.reason, au.rejoining.tolist(), au.reboots.tolist()
        rovers = []
        for i, s in enumerate(self.slots):
            ph = names[i]
            m = mode[i]
            rover = {
                "sysid": s.sysid, "name": s.name, "slot": i, "url": s.link, "phase": ph,
                "link": ("duplicate" if ph == "REFUSED" else "lost" if ph == "LOST"
                         else "down" if not hb_fin[i] else "up"),
                "heartbeat_age_s": hb_r[i] if hb_fin[i] else None,
                "mode": m if m >= 0 else None,
                "mode_name": _mode_name(m),
                "armed": armed[i],
                "pose": ({"x": px[i], "y": py[i], "theta_deg": pth[i], "v": pv[i], "age_s": page[i]}
                         if have_pose[i] else None),
                "local_ned_m": lne[i] if lfin[i] else None,
                "last_statustext": self.last_text[i],
                "sys_status": self.sys_status[i],
                "reason": reasons[i] if ph in ("WAITING_OPERATOR", "HELD") else None,  # gcs.fleet.authority
                "rejoining": rejoining[i],
                "reboots": reboots[i],
                "waiting_for": self.vehicle.waiting_for(i, ph, have_pose[i], _mode_name(m)),  # gcs.fleet.vehicle
                "vehicle": self.vehicle.status(i),
            }
            if link_counters is not None and i in link_counters:
                rover["drops"] = link_counters[i]
            if link_state is not None and i in link_state:
                rover["transport"] = link_state[i]
            rovers.append(rover)
        self.checks.status_rovers(rovers, now_s)
        mt = None if self.mission_start_s is None else now_s - self.mission_start_s
        return {
            "time_s": round(float(now_s), 3),
            "mission": {"started": self.mission_start_s is not None,
                        "t_s": None if mt is None else round(float(mt), 3), "duration_s": self.params.duration_s},
            "rovers": rovers,
            "duplicates": {(f"{k[0]}/{k[1]}" if k[0] else str(k[1])): [self.slots[j].link for j in v]
                           for k, v in self.duplicates.items()},
            "counts": dict(self.counts),
            **self.checks.status(now_s),
            "authority": self.authority_status(),
        }

    def authority_status(self) -> dict:
        """Fleet-wide part of the status: the rearm policy and the formation's roles."""
        roles = getattr(self.mission, "roles", None)
        st = {"rearm": self.authority.rearm, "rejoin_speed_max": self.authority.rejoin_speed_max}
        if roles is not None:
            st |= roles.status([s.name for s in self.slots])
        return st

    def trajectory_arrays(self):
        """The recorded mission (its last ``params.record_ticks`` ticks) as arrays: t (T,), x, y, th, v, w
        (T, 1, R), ref_x, ref_y (T, 1)."""
        t, x, y, th, v, w, rx, ry = self.recording.arrays()
        return (t, *(a[:, None, :] for a in (x, y, th, v, w)), rx[:, None], ry[:, None])


def _event_columns(evs) -> tuple:
    """GlobalPosition events -> (lat, lon, heading NaN = unknown, vn, ve, time_boot_ms) arrays."""
    return (np.array([e.lat_deg for e in evs], dtype=float), np.array([e.lon_deg for e in evs], dtype=float),
            np.array([math.nan if e.heading_rad is None else e.heading_rad for e in evs], dtype=float),
            np.array([e.vn_m_s for e in evs], dtype=float), np.array([e.ve_m_s for e in evs], dtype=float),
            np.array([e.time_boot_ms for e in evs], dtype=np.int64))


def _result_name(result: int) -> str:
    try:
        return P.MavResult(result).name
    except ValueError:
        return f"result {result}"


@functools.lru_cache(maxsize=64)
def _mode_name(mode: int) -> str | None:
    try:
        return P.RoverMode(mode).name
    except ValueError:
        return None if mode < 0 else f"mode {mode}"


def fleet_from_scenario(scenario, slots, *, frame: WorldFrame, params: FleetParams, gains=None,
                        surface: bool = True, plausibility: PlausibilityParams | None = None,
                        controller: str = "fuzzy") -> Fleet:
    """A Fleet running the fuzzy formation controller of ``scenario`` (slots in
    the scenario's robot order). ``plausibility``: the telemetry checks' limits
    (default: on, with the scenario's max speed)."""
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import DEFAULT_GAINS

    if [s.name for s in slots] != list(scenario.names):
        raise ValueError(f"rover roles {[s.name for s in slots]} must match the scenario's robots {scenario.names}")
    if controller == "baseline":  # the classical baseline (pure pursuit + Follow-mode offset law)
        from gcs.control.formation import BaselineFormationController

        ctl = BaselineFormationController(scenario.formation())
    else:
        ctl = FuzzyFormationController(scenario.formation(), gains or DEFAULT_GAINS, surface=surface)
    if plausibility is None:
        plausibility = PlausibilityParams(max_speed_m_s=scenario.actuator.max_speed * frame.metres_per_unit)
    fleet = Fleet(slots, controller=ctl, path=scenario.path, ref_lead=scenario.ref_lead, v_d=scenario.v_d,
                  limit=scenario.actuator.limit, frame=frame, params=params, plausibility=plausibility)
    fleet.mission.speed_plan = getattr(scenario, "speed_plan", None)  # the formation slows where a slot needs it
    fleet.mission.approach = getattr(scenario, "approach", True)  # gcs.control.approach at mission start
    a, mpu = scenario.actuator, frame.metres_per_unit  # what the vehicle's parameters must allow (SI units)
    fleet.vehicle.set_limits(max_speed_m_s=a.max_speed * mpu, max_turn_rate_rad_s=a.max_turn_rate,
                             max_accel_m_s2=a.max_accel * mpu)
    return fleet
