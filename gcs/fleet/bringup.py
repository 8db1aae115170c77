"""Per-rover bring-up and supervision on the GCS side, as ONE table (h2 style).

    discover by HEARTBEAT -> SET_MESSAGE_INTERVAL for telemetry (+ PARAM_REQUEST_READ
    of the parameters gcs.fleet.vehicle checks) -> GUIDED -> wait until the vehicle is
    ready (gcs.fleet.vehicle: an accepted position, and EKF_STATUS_REPORT's position flags
    where the vehicle sends it) -> arm -> ACTIVE (setpoints flow); retried on timeout
    (a refusal is logged with the vehicle's answer and its last PreArm text, and the
    step is retried); LOST after the heartbeat
    timeout; REFUSED while the rover's sysid is heard on two links; STOPPED
    after shutdown (HOLD sent); STALE while an ACTIVE rover's last accepted
    position is older than the stale timeout (held with zero setpoints, never
    commanded from an extrapolated pose; ACTIVE again on a fresh position).

``transition(phase, input) -> (action, next_phase)`` looks the pair up in
``TABLE``. The table is complete (every pair is listed; the test checks every
pair); should a pair ever be missing, the rover goes to ``SAFE`` = WAITING_OPERATOR (no
setpoints: ArduPilot stops it 3 s later) with action STOP_COMMANDING.

Heartbeats are classified by the caller: HEARTBEAT_GUIDED (armed and in
GUIDED) or HEARTBEAT_OTHER; REBOOTED when the rover's boot time went back.

Vehicle-state authority (issue 11): a rover that someone else disarms or
switches out of GUIDED (its RC, another GCS, its own failsafe), or that
reboots, goes to WAITING_OPERATOR: no setpoints, never re-armed or switched
back by the GCS, until the operator's READMIT (``gcs ctl readmit``); the
fleet core feeds READMIT itself when the config says ``rearm = "auto"``. A
rover back from LOST still armed in GUIDED (a link or router glitch) resumes;
one back not armed in GUIDED (rebooted, or taken over) waits. The operator's
HOLD puts a rover in HELD (DO_SET_MODE HOLD, stays armed) until RELEASE.
READMIT and RELEASE run the whole bring-up again (streams, GUIDED, ready, arm).

GUIDED comes before arming (issue 9): ArduPilot Rover takes GUIDED at once while disarmed
(Mode::enter skips its position checks when disarmed) and refuses to arm in GUIDED until the
EKF has a position ("PreArm: ..."), so a rover is never left armed in MANUAL waiting for the
EKF, as it was when the GCS armed first and GUIDED was refused until the EKF had a position. The operator's consent
lasts until the rover is ACTIVE: the fleet core feeds READMIT itself for a rover lost during
its bring-up (gcs.fleet.authority.Authority.consent).
A command whose pair is (NONE, same phase) is refused (gcs.fleet.authority).
The GCS never fights the operator.
"""

from __future__ import annotations

import enum
from itertools import product


class Phase(enum.Enum):
    WAIT_HEARTBEAT = "waiting for heartbeat"
    REQUEST_STREAMS = "requesting telemetry streams"
    SET_GUIDED = "switching to GUIDED"
    WAIT_READY = "in GUIDED, waiting for the vehicle to be ready (position)"
    ARMING = "arming"
    ACTIVE = "active"
    WAITING_OPERATOR = "waiting for the operator (not re-armed automatically)"
    HELD = "held by the operator (HOLD, armed)"
    LOST = "lost"
    REFUSED = "refused (duplicate sysid)"
    STOPPED = "stopped"
    STALE = "stale (no fresh position: held still)"


class Input(enum.Enum):
    HEARTBEAT_GUIDED = "heartbeat: armed, GUIDED"
    HEARTBEAT_OTHER = "heartbeat: not armed in GUIDED"
    STREAMS_DONE = "all SET_MESSAGE_INTERVAL answered"
    READY = "the vehicle is ready (accepted position, EKF position flags where reported)"
    ARM_ACCEPTED = "arm accepted"
    GUIDED_ACCEPTED = "GUIDED accepted"
    REJECTED = "command rejected"
    TIMEOUT = "retry timer expired"
    LINK_LOST = "no heartbeat within the lost timeout"
    DUPLICATE = "sysid heard on two links"
    DUPLICATE_CLEARED = "sysid heard on one link again"
    STOP = "shutdown"
    POSE_STALE = "no accepted position within the stale timeout"
    POSE_FRESH = "fresh accepted position"
    REBOOTED = "boot time went back (the rover rebooted)"
    READMIT = "operator: re-admit"
    HOLD = "operator: hold"
    RELEASE = "operator: release"


class Action(enum.Enum):
    NONE = "none"
    REQUEST_STREAMS = "send SET_MESSAGE_INTERVAL for every telemetry stream"
    ARM = "send arm"
    SET_GUIDED = "send DO_SET_MODE GUIDED"
    START_COMMANDING = "start sending setpoints"
    STOP_COMMANDING = "stop sending setpoints"
    REPORT_LOST = "report lost, stop sending setpoints"
    REFUSE = "report duplicate, refuse to command"
    HOLD = "send DO_SET_MODE HOLD"
    HOLD_STILL = "send zero setpoints (speed 0, turn rate 0) instead of commanding"
    DISARM = "send disarm (the operator's abort; never from the table)"


#: Phases in which the GCS has a request outstanding (the retry timer runs).
RETRYING = {Phase.REQUEST_STREAMS: Action.REQUEST_STREAMS, Phase.SET_GUIDED: Action.SET_GUIDED,
            Phase.ARMING: Action.ARM}
#: Phases in which the heartbeat timeout is supervised.
SUPERVISED = frozenset({Phase.REQUEST_STREAMS, Phase.SET_GUIDED, Phase.WAIT_READY, Phase.ARMING, Phase.ACTIVE,
                        Phase.WAITING_OPERATOR, Phase.HELD, Phase.STALE})
#: Phases a rover can be held from (operator HOLD) and the bring-up phases (a reboot restarts them).
BRINGUP = (Phase.REQUEST_STREAMS, Phase.SET_GUIDED, Phase.WAIT_READY, Phase.ARMING)

SAFE = Phase.WAITING_OPERATOR


def _build() -> dict[tuple[Phase, Input], tuple[Action, Phase]]:
    t: dict[tuple[Phase, Input], tuple[Action, Phase]] = {}
    # Default: nothing happens.
    for ph, inp in product(Phase, Input):
        t[ph, inp] = (Action.NONE, ph)
    # Discovery (first time), or back after a loss: still armed in GUIDED resumes, anything else
    # (rebooted, taken over) waits for the operator (streams asked once, for the status).
    for ph in (Phase.WAIT_HEARTBEAT, Phase.LOST):
        t[ph, Input.HEARTBEAT_GUIDED] = (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS)
    t[Phase.WAIT_HEARTBEAT, Input.HEARTBEAT_OTHER] = (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS)
    t[Phase.LOST, Input.HEARTBEAT_OTHER] = (Action.REQUEST_STREAMS, Phase.WAITING_OPERATOR)
    # Bring-up steps, each retried on timeout; a rejection waits for the retry.
    # GUIDED first (disarmed), then wait for the vehicle to be ready, then arm (in GUIDED).
    t[Phase.REQUEST_STREAMS, Input.STREAMS_DONE] = (Action.SET_GUIDED, Phase.SET_GUIDED)
    t[Phase.SET_GUIDED, Input.GUIDED_ACCEPTED] = (Action.NONE, Phase.WAIT_READY)
    t[Phase.WAIT_READY, Input.READY] = (Action.ARM, Phase.ARMING)
    t[Phase.ARMING, Input.ARM_ACCEPTED] = (Action.START_COMMANDING, Phase.ACTIVE)
    for ph, act in RETRYING.items():
        t[ph, Input.TIMEOUT] = (act, ph)
    # Someone else disarms it, takes it out of GUIDED, or it reboots: wait for the operator.
    for ph in (Phase.ACTIVE, Phase.STALE):
        t[ph, Input.HEARTBEAT_OTHER] = (Action.STOP_COMMANDING, Phase.WAITING_OPERATOR)
        t[ph, Input.REBOOTED] = (Action.REQUEST_STREAMS, Phase.WAITING_OPERATOR)
    t[Phase.HELD, Input.REBOOTED] = (Action.REQUEST_STREAMS, Phase.WAITING_OPERATOR)
    for ph in BRINGUP:  # the operator's consent is current: start the bring-up over
        t[ph, Input.REBOOTED] = (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS)
    # Stale telemetry: held still until a fresh position.
    t[Phase.ACTIVE, Input.POSE_STALE] = (Action.HOLD_STILL, Phase.STALE)
    t[Phase.STALE, Input.POSE_FRESH] = (Action.START_COMMANDING, Phase.ACTIVE)
    # Back from LOST streaming, armed in GUIDED at its last heartbeat (gcs.fleet.core feeds it: gcs.fleet.resume)
    t[Phase.LOST, Input.POSE_FRESH] = (Action.START_COMMANDING, Phase.ACTIVE)
    # The operator's commands.
    t[Phase.WAITING_OPERATOR, Input.READMIT] = (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS)
    for ph in (*BRINGUP, Phase.ACTIVE, Phase.STALE, Phase.WAITING_OPERATOR):
        t[ph, Input.HOLD] = (Action.HOLD, Phase.HELD)
    t[Phase.HELD, Input.RELEASE] = (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS)
    # Link loss.
    for ph in SUPERVISED:
        t[ph, Input.LINK_LOST] = (Action.REPORT_LOST, Phase.LOST)
    # Duplicate sysid: refuse from anywhere but STOPPED; only clearing leaves it.
    for ph in Phase:
        if ph not in (Phase.REFUSED, Phase.STOPPED):
            t[ph, Input.DUPLICATE] = (Action.REFUSE, Phase.REFUSED)
    t[Phase.REFUSED, Input.DUPLICATE_CLEARED] = (Action.NONE, Phase.WAIT_HEARTBEAT)
    # Shutdown: HOLD wherever we may have armed or steered it; never to a refused one.
    for ph in Phase:
        if ph is Phase.STOPPED:
            continue
        act = Action.NONE if ph in (Phase.WAIT_HEARTBEAT, Phase.REFUSED) else Action.HOLD
        t[ph, Input.STOP] = (act, Phase.STOPPED)
    return t


TABLE: dict[tuple[Phase, Input], tuple[Action, Phase]] = _build()


def transition(phase: Phase, inp: Input) -> tuple[Action, Phase]:
    """The one place where a rover's phase changes."""
    try:
        return TABLE[phase, inp]
    except KeyError:
        return Action.STOP_COMMANDING, SAFE
