"""What the vehicle itself says during the bring-up (issue 9 item 4). Pure: no I/O, no clock.

:class:`VehicleView` keeps, per rover of a fleet of ``n``:

- **readiness** for arming (the bring-up's WAIT_READY, gcs.fleet.bringup): an accepted position
  (the fleet's ``have_pose``), the vehicle in GUIDED (its COMMAND_ACK, then its heartbeats), and,
  where the vehicle sends EKF_STATUS_REPORT (ArduPilot does), a horizontal absolute position
  outside constant-position mode: what Rover's ``ekf_position_ok()`` asks for before it arms in
  GUIDED. A vehicle that sends no EKF report goes by the accepted position alone; its own arming
  checks still refuse while it is not ready, and the refusals are retried.
- **the vehicle's answers**: the last refusal (command, MAV_RESULT) and the last PreArm / mode
  text, shown in the status and in the log ("vehicle refused arm: result 4 FAILED (PreArm: Need
  Position Estimate)"), never "no answer" when it did answer.
- **parameters** (PARAM_VALUE answers to the PARAM_REQUEST_READ of :data:`REQUESTED`, sent with
  the bring-up's telemetry requests): the ones that conflict with the scenario's limits or this
  GCS are named once per rover; ``param_policy = "refuse"`` keeps such a rover from being armed.
  ArduPilot 4.7+ renamed SYSID_THISMAV -> MAV_SYSID, SYSID_MYGCS -> MAV_GCS_SYSID, ARMING_CHECK ->
  ARMING_SKIPCHK: both names are asked for, the vehicle answers the one it has.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from protocols import profile as P

log = logging.getLogger("gcs.fleet")

#: Parameters asked for at bring-up (new and old names; a vehicle answers only those it has).
REQUESTED = ("MAV_SYSID", "SYSID_THISMAV", "MAV_GCS_SYSID", "SYSID_MYGCS", "FS_GCS_ENABLE", "FS_TIMEOUT",
             "FS_ACTION", "CRUISE_SPEED", "WP_SPEED", "ATC_STR_RAT_MAX", "ATC_ACCEL_MAX", "ARMING_SKIPCHK",
             "ARMING_CHECK")
PARAM_POLICIES = ("warn", "refuse")
#: names of one parameter (new, old): the vehicle answers the one it has, so one answer settles both
_ALIASES = (("MAV_SYSID", "SYSID_THISMAV"), ("MAV_GCS_SYSID", "SYSID_MYGCS"), ("ARMING_SKIPCHK", "ARMING_CHECK"))
_SAME = {a: k for k, pair in enumerate(_ALIASES) for a in pair}
#: STATUSTEXT prefixes that explain a refusal (ArduPilot's arming checks and mode changes)
_REASON_PREFIXES = ("PreArm:", "Arm:", "Flight mode", "Mode change")
_WHAT = {P.MAV_CMD_COMPONENT_ARM_DISARM: "arm", P.MAV_CMD_DO_SET_MODE: "GUIDED", P.SET_MODE_ACK_COMMAND: "GUIDED"}
#: a refusal that repeats unchanged is logged again every this many attempts
RELOG_EVERY = 10


def check_param_policy(policy: str) -> str:
    if policy not in PARAM_POLICIES:
        raise ValueError(f"param_policy must be one of {list(PARAM_POLICIES)}, got {policy!r}")
    return policy


def _first(values: dict, *names):
    for n in names:
        if n in values:
            return n, values[n]
    return None, None


def param_conflicts(values: dict[str, float], *, sysid: int, max_speed_m_s: float | None,
                    max_turn_rate_rad_s: float | None, max_accel_m_s2: float | None) -> dict[str, str]:
    """Rule -> message for each parameter in ``values`` that conflicts with what the fleet needs."""
    out: dict[str, str] = {}
    name, v = _first(values, "MAV_GCS_SYSID", "SYSID_MYGCS")
    if name is not None and int(v) != P.GCS_SYSTEM_ID:
        out["gcs_sysid"] = (f"{name} = {v:g} but this GCS is system {P.GCS_SYSTEM_ID}: the vehicle's GCS failsafe "
                            "does not count our heartbeat")
    name, v = _first(values, "MAV_SYSID", "SYSID_THISMAV")
    if name is not None and int(v) != sysid:
        out["sysid"] = f"{name} = {v:g} but the fleet config expects sysid {sysid}"
    name, v = _first(values, "WP_SPEED")
    if name is not None and v <= 0:  # Rover's GUIDED ceiling: WP_SPEED, or CRUISE_SPEED when it is 0
        name, v = _first(values, "CRUISE_SPEED")
    if name is not None and max_speed_m_s is not None and v < max_speed_m_s - 1e-6:
        out["speed"] = (f"{name} = {v:g} m/s is below the scenario's max speed {max_speed_m_s:g} m/s: the vehicle "
                        "clips faster setpoints")
    name, v = _first(values, "ATC_STR_RAT_MAX")
    if name is not None and max_turn_rate_rad_s is not None and 0 < v < math.degrees(max_turn_rate_rad_s) - 1e-3:
        out["turn_rate"] = (f"ATC_STR_RAT_MAX = {v:g} deg/s is below the scenario's max turn rate "
                            f"{math.degrees(max_turn_rate_rad_s):.1f} deg/s")
    name, v = _first(values, "ATC_ACCEL_MAX")
    if name is not None and max_accel_m_s2 is not None and 0 < v < max_accel_m_s2 - 1e-6:
        out["accel"] = f"ATC_ACCEL_MAX = {v:g} m/s^2 is below the scenario's max acceleration {max_accel_m_s2:g} m/s^2"
    name, v = _first(values, "FS_GCS_ENABLE")
    if name is not None and int(v) == 0:
        out["gcs_failsafe"] = ("FS_GCS_ENABLE = 0: no GCS failsafe (the vehicle still stops 3 s after the last "
                               "setpoint)")
    return out


class VehicleView:
    """Per-rover readiness, the vehicle's answers and its parameters (arrays / lists (n,))."""

    def __init__(self, n: int, sysids, param_policy: str = "warn") -> None:
        self.param_policy = check_param_policy(param_policy)
        self.sysids = list(sysids)
        self.ekf_flags = np.full(n, -1, dtype=np.int64)  # -1: no EKF_STATUS_REPORT seen
        self.guided_ack_s = np.full(n, math.nan)           # fleet time GUIDED was last accepted
        self.refusal: list[str | None] = [None] * n        # "vehicle refused arm: result 4 FAILED"
        self.reason_text: list[str | None] = [None] * n    # the PreArm / mode texts of the last attempt
        self._texts: list[list[str]] = [[] for _ in range(n)]  # ... of the current attempt (after its ACK)
        self._retry_s = 1.0
        self.answered = np.zeros(n, dtype=bool)            # the pending command was answered since it was sent
        self.params: list[dict[str, float]] = [{} for _ in range(n)]
        self.conflicts: list[dict[str, str]] = [{} for _ in range(n)]
        self.limits = dict(max_speed_m_s=None, max_turn_rate_rad_s=None, max_accel_m_s2=None)
        self._last_logged: list[tuple | None] = [None] * n
        self.no_fix_count = np.zeros(n, dtype=np.int64)   # GLOBAL_POSITION_INT at 0, 0 ignored
        # per bring-up: the parameters answered, and how often each was asked (only the missing are asked again)
        self.param_seen = np.zeros((n, len(REQUESTED)), dtype=bool)
        self.param_asked = np.zeros((n, len(REQUESTED)), dtype=np.int64)

    def set_limits(self, *, max_speed_m_s: float, max_turn_rate_rad_s: float, max_accel_m_s2: float) -> None:
        """The scenario's vehicle limits in SI units, which the vehicle's parameters must allow."""
        self.limits = dict(max_speed_m_s=float(max_speed_m_s), max_turn_rate_rad_s=float(max_turn_rate_rad_s),
                           max_accel_m_s2=float(max_accel_m_s2))

    # ---------------------------------------------------------------- inputs

    def on_text(self, i: int, text: str) -> None:
        """ArduPilot sends its reasons (several, e.g. "Arm: Gyros inconsistent", "Arm: Need Position
        Estimate") right after the refusing COMMAND_ACK: they are gathered per attempt."""
        if text.startswith(_REASON_PREFIXES) and text not in self._texts[i]:
            self._texts[i].append(text)
            self.reason_text[i] = "; ".join(self._texts[i])

    def on_ekf(self, i: int, ev) -> None:
        self.ekf_flags[i] = ev.flags

    def on_param(self, i: int, label: str, ev) -> None:
        if ev.name not in REQUESTED or not math.isfinite(ev.value):
            return
        self.params[i][ev.name] = ev.value
        k = _SAME.get(ev.name)
        for j, name in enumerate(REQUESTED):
            if name == ev.name or (k is not None and _SAME.get(name) == k):
                self.param_seen[i, j] = True
        found = param_conflicts(self.params[i], sysid=self.sysids[i], **self.limits)
        for rule, msg in found.items():
            if self.conflicts[i].get(rule) != msg:
                log.warning("%s: parameter check: %s%s", label, msg,
                            "; not arming it (param_policy = \"refuse\")" if self.param_policy == "refuse"
                            and rule != "gcs_failsafe" else "")
        self.conflicts[i] = found

    def no_fix(self, slots, lat, lon, frame):
        """Mask of the fixes at exactly 0, 0: ArduPilot sends GLOBAL_POSITION_INT with its zeroed
        location until it has one; taken as a position, it would be the rover's first accepted pose and
        the plausibility gate would then reject every real fix. None when there is none (or the
        fleet's home is itself near 0, 0)."""
        null = (lat == 0.0) & (lon == 0.0)
        if not null.any() or abs(frame.home_lat_deg) + abs(frame.home_lon_deg) < 0.01:
            return None
        np.add.at(self.no_fix_count, np.asarray(slots)[null], 1)
        return null

    def params_missing(self, i: int, tries: int) -> int:
        """How many parameters a retry of rover ``i``'s telemetry request would ask (see params_to_ask)."""
        return int(np.count_nonzero(~self.param_seen[i] & (self.param_asked[i] < tries)))

    def params_to_ask(self, i: int, fresh: bool, tries: int) -> tuple[str, ...] | None:
        """The PARAM_REQUEST_READ names of rover ``i``'s telemetry request: all of them (None) on a fresh
        bring-up, else those not answered since and asked fewer than ``tries`` times."""
        if fresh:
            self.param_seen[i] = False
            self.param_asked[i] = 1
            return None
        ask = ~self.param_seen[i] & (self.param_asked[i] < tries)
        self.param_asked[i][ask] += 1
        return tuple(n for n, a in zip(REQUESTED, ask.tolist()) if a)

    def on_sent(self, i: int) -> None:
        """A bring-up command went out: its answer (and the texts with it) are pending."""
        self.answered[i] = False
        self._texts[i] = []

    def on_guided(self, i: int, now_s: float) -> None:
        self.guided_ack_s[i] = now_s
        self.refusal[i] = None

    def on_armed(self, i: int) -> None:
        self.refusal[i] = None
        self._last_logged[i] = None

    def on_refused(self, i: int, label: str, command: int, result: int, result_name: str, retry_s: float) -> None:
        """The vehicle answered a bring-up command with a refusal: remember it (logged with its texts at
        the retry, when they have arrived)."""
        self.answered[i] = True
        what = _WHAT.get(command, f"command {command}")
        self.refusal[i] = f"vehicle refused {what}: result {result} {result_name}"
        self._retry_s = retry_s

    def retry_line(self, i: int, label: str, doing: str, attempt: int, loud: bool = True) -> None:
        """Log a retry: what the vehicle answered the last attempt (once per change of answer, and every
        RELOG_EVERY attempts), 'no answer' only if it did not answer. ``loud`` False: at DEBUG (the
        fleet's line budget is spent, gcs.fleet.pacing)."""
        level = logging.WARNING if loud else logging.DEBUG
        if not self.answered[i]:
            log.log(level, "%s: no answer while %s, retrying (attempt %d)", label, doing, attempt)
            return
        text = self.reason_text[i]
        key = (self.refusal[i], text)
        if key != self._last_logged[i] or attempt % RELOG_EVERY == 0:
            self._last_logged[i] = key
            log.log(level, "%s: %s%s; retrying every %.1f s (attempt %d)", label, self.refusal[i],
                        f" ({text})" if text else "", self._retry_s, attempt)

    # ---------------------------------------------------------------- readiness

    def ready(self, have_pose, mode, last_heartbeat_s) -> np.ndarray:
        """Mask (n,): may be armed now (in WAIT_READY)."""
        hb_after_ack = last_heartbeat_s > self.guided_ack_s  # False while guided_ack_s is nan
        guided = np.where(hb_after_ack, mode == int(P.RoverMode.GUIDED), ~np.isnan(self.guided_ack_s))
        ekf_ok = (self.ekf_flags < 0) | (((self.ekf_flags & P.EKF_POS_HORIZ_ABS) != 0)
                                         & ((self.ekf_flags & P.EKF_CONST_POS_MODE) == 0))
        ok = np.asarray(have_pose, dtype=bool) & guided & ekf_ok
        if self.param_policy == "refuse":
            ok &= np.array([not (set(c) - {"gcs_failsafe"}) for c in self.conflicts], dtype=bool)
        return ok

    def waiting_for(self, i: int, phase_name: str, have_pose: bool, mode_name) -> str | None:
        """Why a rover in the bring-up is not armed yet, in the vehicle's own words where it gave them."""
        if phase_name == "WAIT_READY":
            if self.param_policy == "refuse" and set(self.conflicts[i]) - {"gcs_failsafe"}:
                return "parameter conflicts: " + "; ".join(v for k, v in self.conflicts[i].items()
                                                           if k != "gcs_failsafe")
            f = int(self.ekf_flags[i])
            if f >= 0 and not (f & P.EKF_POS_HORIZ_ABS) or f >= 0 and f & P.EKF_CONST_POS_MODE:
                return f"EKF has no absolute horizontal position yet (EKF_STATUS_REPORT flags 0x{f:x})"
            if not have_pose:
                return "no accepted position yet (ArduPilot sends 0, 0 until its EKF has one)"
            if mode_name != "GUIDED":
                return f"not in GUIDED (mode {mode_name})"
            return None
        if phase_name in ("SET_GUIDED", "ARMING") and self.refusal[i] is not None:
            text = self.reason_text[i]
            return self.refusal[i] + (f" ({text})" if text else "")
        return None

    def status(self, i: int) -> dict:
        """The vehicle part of a rover's status."""
        f = int(self.ekf_flags[i])
        return {"refusal": self.refusal[i], "prearm": self.reason_text[i], "ekf_flags": f if f >= 0 else None,
                "no_fix_positions": int(self.no_fix_count[i]),
                "params": dict(self.params[i]), "param_conflicts": list(self.conflicts[i].values())}
