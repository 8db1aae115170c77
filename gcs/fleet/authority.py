"""Vehicle-state authority (issue 11 item 4) and the operator's commands on the fleet. Pure.

Who may arm a rover and put it in GUIDED: the operator. Starting `gcs run` is the operator's
consent for the first bring-up; after a rover was taken from us (someone else disarmed it or
switched its mode, its own failsafe did, it rebooted) the bring-up table
(gcs.fleet.bringup) puts it in WAITING_OPERATOR and only the operator's READMIT
(`gcs ctl readmit`) arms it again, unless the fleet config says ``rearm = "auto"``, in which
case :class:`Authority` asks the fleet to feed READMIT at once (the old behaviour). The operator's
consent (``consent``, per rover) lasts until the rover is ACTIVE (or held): a rover lost during
its bring-up and back not armed in GUIDED goes on with the bring-up instead of waiting.

:class:`Authority` keeps, per rover (arrays (R,)), why it waits (``reason``), reboots seen
(the boot time of GLOBAL_POSITION_INT going back by more than :data:`REBOOT_MARGIN_MS`), and
the rejoin speed cap: a rover that becomes ACTIVE again after the mission started is
``rejoining`` and its commanded speed is capped at ``rejoin_speed_max`` (world units/s) until it
has caught up: its uncapped command stayed within the cap for ``rejoin_settle_s`` after the cap
first lowered it (the first seconds are the acceleration ramp), or the cap never had to lower it
in ``REJOIN_UNUSED_S``.

:func:`apply_command` applies one ``protocols.command.Request`` to a fleet: a command is
refused when the table gives (NONE, same phase) for it, with the phase (and the reason the
rover waits) in the reply.
"""

from __future__ import annotations

import math

import numpy as np

from protocols import profile as P
from protocols.command import LEADER_LOSS_POLICIES, Reply, Request

from .bringup import Action, Input, Phase, transition

REARM_POLICIES = ("operator", "auto")
#: a boot time this much earlier than the last one is a reboot (reordered datagrams are ~0.1 s)
REBOOT_MARGIN_MS = 1000
#: the rejoin cap ends once the uncapped command stayed within it this long (fleet-clock seconds)
REJOIN_SETTLE_S = 3.0
#: a rejoin whose command never exceeded the cap in this long ends (fleet-clock seconds)
REJOIN_UNUSED_S = 15.0
HELD_BY_OPERATOR = "held by the operator"
_COMMAND_INPUT = {"readmit": Input.READMIT, "hold": Input.HOLD, "release": Input.RELEASE}
_HINT = {("readmit", Phase.HELD): "; use release", ("release", Phase.WAITING_OPERATOR): "; use readmit"}


def check_rearm(policy: str) -> str:
    if policy not in REARM_POLICIES:
        raise ValueError(f"rearm must be one of {list(REARM_POLICIES)}, got {policy!r}")
    return policy


class Authority:
    """Per-rover authority state of a fleet of ``n`` rovers."""

    def __init__(self, n: int, rearm: str = "operator", rejoin_speed_max: float | None = None,
                 rejoin_settle_s: float = REJOIN_SETTLE_S) -> None:
        self.rearm = check_rearm(rearm)
        if rejoin_speed_max is not None and not (math.isfinite(rejoin_speed_max) and rejoin_speed_max > 0):
            raise ValueError(f"rejoin_speed_max must be > 0, got {rejoin_speed_max!r}")
        self.rejoin_speed_max, self.rejoin_settle_s = rejoin_speed_max, float(rejoin_settle_s)
        self.reason: list[str | None] = [None] * n
        self.boot_ms = np.full(n, -1, dtype=np.int64)   # time_boot_ms of the last GLOBAL_POSITION_INT
        self.rebooted = np.zeros(n, dtype=bool)         # a reboot seen since the rover was last ACTIVE
        self.consent = np.ones(n, dtype=bool)           # the operator's consent to arm it is current
        self.reboots = np.zeros(n, dtype=np.int64)
        self.rejoining = np.zeros(n, dtype=bool)
        self.settled_since_s = np.full(n, math.nan)
        self.rejoin_since_s = np.full(n, math.nan)
        self.cap_bit = np.zeros(n, dtype=bool)           # the cap lowered this rejoin's command at least once
        self.capped_ticks = np.zeros(n, dtype=np.int64)  # ticks in which the cap lowered the command
        #: why a rover that becomes HELD is held (gcs.fleet.operations: pause, abort, no mission)
        self.held_reason = HELD_BY_OPERATOR

    def reboots_in(self, slots, boot_ms) -> np.ndarray:
        """Mask (K,) of the rovers ``slots`` whose new ``boot_ms`` went back (modulo the 32-bit wrap)."""
        slots = np.asarray(slots, dtype=np.intp)
        boot_ms = np.asarray(boot_ms, dtype=np.int64)
        prev = self.boot_ms[slots]
        back = (prev - boot_ms) % P.TIME_BOOT_MS_MODULUS
        self.boot_ms[slots] = boot_ms
        return (prev >= 0) & (back > REBOOT_MARGIN_MS) & (back < P.TIME_BOOT_MS_MODULUS // 2)

    def on_transition(self, i: int, before: Phase, inp: Input, after: Phase, *, armed: bool, mode_name,
                      mission_started: bool, now_s: float = 0.0) -> bool:
        """Bookkeeping after a transition of rover ``i``; True: feed READMIT now (rearm = "auto")."""
        if inp is Input.REBOOTED:
            self.rebooted[i] = True
            self.reboots[i] += 1
        elif inp in (Input.READMIT, Input.RELEASE) and after is not before:
            self.consent[i] = True
        if after is Phase.WAITING_OPERATOR:
            if self.rebooted[i]:
                self.reason[i] = "rebooted"
            elif before is not Phase.WAITING_OPERATOR:
                self.reason[i] = _why(before, inp, armed, mode_name)
            return (self.rearm == "auto" or bool(self.consent[i])) and before is not Phase.WAITING_OPERATOR
        if after is Phase.HELD:
            self.consent[i] = False
            self.reason[i] = self.held_reason
        elif after is Phase.ACTIVE and before is not Phase.ACTIVE:
            self.consent[i] = False  # used: from now on, arming it again takes a new consent
            self.reason[i] = None
            self.rebooted[i] = False
            self.rejoining[i] = mission_started and self.rejoin_speed_max is not None
            self.settled_since_s[i] = math.nan
            self.rejoin_since_s[i] = now_s
            self.cap_bit[i] = False
        return False

    def cap(self, v, now_s: float, commandable) -> np.ndarray:
        """Commanded speeds (R,) world units/s with the rejoin cap applied to rejoining rovers."""
        cap = self.rejoin_speed_max
        if cap is None or not self.rejoining.any():
            return v
        r = self.rejoining & commandable
        within = np.abs(v) <= cap
        self.cap_bit |= r & ~within
        counting = r & within & self.cap_bit
        self.settled_since_s = np.where(counting, np.where(np.isnan(self.settled_since_s), now_s,
                                                           self.settled_since_s), math.nan)
        done = (counting & (now_s - self.settled_since_s >= self.rejoin_settle_s)) | (
            r & ~self.cap_bit & (now_s - self.rejoin_since_s >= REJOIN_UNUSED_S))
        self.rejoining &= ~done
        r = self.rejoining & commandable
        self.capped_ticks += r & ~within
        return np.where(r, np.clip(v, -cap, cap), v)


def _why(before: Phase, inp: Input, armed: bool, mode_name) -> str:
    if inp is not Input.HEARTBEAT_OTHER:
        return inp.value
    state = "disarmed by someone else" if not armed else f"left GUIDED (mode {mode_name})"
    return f"back after LOST, {state}" if before is Phase.LOST else state


def find_rover(slots, rover) -> int | None:
    """The fleet slot of ``rover`` (a sysid int, or a role name); None if there is none (or two)."""
    if isinstance(rover, str):
        hits = [i for i, s in enumerate(slots) if s.name == rover]
        if not hits and rover.isdigit():
            rover = int(rover)
    if isinstance(rover, int):
        hits = [i for i, s in enumerate(slots) if s.sysid == rover]
    return hits[0] if len(hits) == 1 else None


def apply_command(fleet, req: Request, now_s: float) -> tuple[Reply, list]:
    """Apply one operator command to ``fleet`` (gcs.fleet.core.Fleet). Returns (reply, sends)."""
    if req.cmd == "leader-loss":
        roles = getattr(fleet.mission, "roles", None)
        if req.policy not in LEADER_LOSS_POLICIES:
            return Reply(False, f"unknown leader-loss policy {req.policy!r} (use {' or '.join(LEADER_LOSS_POLICIES)})",
                         req.cmd), []
        if roles is None:
            return Reply(False, f"the {fleet.mission.kind} mission has no leader-loss policy", req.cmd), []
        old, roles.policy = roles.policy, req.policy
        return Reply(True, f"on_leader_loss: {old} -> {req.policy}", req.cmd), []
    i = find_rover(fleet.slots, req.rover)
    if i is None:
        return Reply(False, f"no such rover {req.rover!r}", req.cmd), []
    s = fleet.slots[i]
    label = f"rover {s.sysid} ({s.name})"
    ph = fleet.phase_of(i)
    inp = _COMMAND_INPUT[req.cmd]
    action, nxt = transition(ph, inp)
    if action is Action.NONE and nxt is ph:
        why = fleet.authority.reason[i] if ph in (Phase.WAITING_OPERATOR, Phase.HELD) else None
        return Reply(False, f"{label} is {ph.name}" + (f" ({why})" if why else "") + _HINT.get((req.cmd, ph), ""),
                     req.cmd), []
    sends = fleet.apply_input(i, inp, now_s)
    return Reply(True, f"{label}: {ph.name} -> {fleet.phase_of(i).name}", req.cmd), sends
