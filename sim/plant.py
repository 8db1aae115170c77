"""A firmware-like rover plant: ArduPilot Rover's GUIDED speed and turn-rate loops driving the SITL
rover model, for B x R rovers at once.

``plant = "unicycle"`` is the ideal unicycle of sim.kinematics (the command, clipped to the vehicle's
limits, is the motion). ``plant = "ardupilot"`` puts between the setpoint and the unicycle what
ArduPilot Rover 4.8 (GUIDED, SET_POSITION_TARGET_LOCAL_NED speed + yaw rate) and its SITL vehicle do
(docs/plant.md has the source lines and the SITL step responses these defaults were checked against):

    setpoint --(delay_s)--> speed clipped to WP_SPEED
      speed:  desired speed ramped by ATC_ACCEL_MAX / ATC_DECEL_MAX, then the throttle PI
              thr = CRUISE_THROTTLE/CRUISE_SPEED * v_d + ATC_SPEED_P e + ATC_SPEED_I int(e), thr in [-1, 1]
      steer:  desired turn rate ramped by ATC_STR_ACC_MAX, clipped to ATC_STR_RAT_MAX and to
              ATC_TURN_MAX_G * g / max(|v|, 1 m/s); steering PI
              u = ATC_STR_RAT_FF w_d + ATC_STR_RAT_P (w_d - w) + ATC_STR_RAT_I int(w_d - w),
              scaled by MOT_SPD_SCA_BASE / |v| above that speed, clipped to [-1, 1]
              (integrator frozen below MOT_SPD_SCA_BASE or when saturated, as the motor limits do)
      SITL:   a = max_accel (thr max_speed - v) / max_speed;
              w = 2 v sin(u max_wheel_turn) / (turning_circle sin(max_wheel_turn))   (Ackermann)

integrated with sub-steps of ``substep_s`` (the attitude controller's 50 Hz) and the exact unicycle
arc per sub-step. Pure: arrays and dt in, new arrays out; no clock. The parameters are SI (metres);
``metres_per_unit`` maps them to the caller's world units, so the same firmware drives a scenario in
metres or in paper-sized units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sim.kinematics import VehicleLimits, limit_command, unicycle_step

PLANTS = ("unicycle", "ardupilot")
GRAVITY_M_S2 = 9.80665


def check_plant(name: str) -> str:
    if name not in PLANTS:
        raise ValueError(f"plant must be one of {', '.join(PLANTS)}, got {name!r}")
    return name


@dataclass(frozen=True)
class ArduPilotParams:
    """Firmware parameters (stock Rover defaults + Tools/autotest/default_params/rover.parm) and the
    SITL rover model (libraries/SITL/SIM_Rover.h). SI units."""

    delay_s: float = 0.06                # setpoint -> telemetry latency fitted against SITL (docs/plant.md)
    speed_max_m_s: float = 5.0           # WP_SPEED (rover.parm): GUIDED clips the setpoint's speed to it
    accel_max_m_s2: float = 1.0          # ATC_ACCEL_MAX
    decel_max_m_s2: float = 0.0          # ATC_DECEL_MAX (0: ATC_ACCEL_MAX)
    speed_p: float = 0.1                 # ATC_SPEED_P (rover.parm)
    speed_i: float = 0.2                 # ATC_SPEED_I
    cruise_speed_m_s: float = 5.0        # CRUISE_SPEED (rover.parm)
    cruise_throttle: float = 0.30        # CRUISE_THROTTLE 30 % (rover.parm)
    turn_rate_max_rad_s: float = math.radians(120.0)   # ATC_STR_RAT_MAX
    turn_accel_max_rad_s2: float = math.radians(120.0)  # ATC_STR_ACC_MAX
    turn_max_g: float = 0.6              # ATC_TURN_MAX_G
    steer_ff: float = 0.75               # ATC_STR_RAT_FF (rover.parm)
    steer_p: float = 0.2                 # ATC_STR_RAT_P
    steer_i: float = 0.2                 # ATC_STR_RAT_I
    steer_imax: float = 1.0              # ATC_STR_RAT_IMAX
    stop_speed_m_s: float = 0.1          # ATC_STOP_SPEED: below it a zero setpoint is "stopped"
    speed_scale_base_m_s: float = 1.0    # MOT_SPD_SCA_BASE
    steer_speed_min_m_s: float = 1.0     # AR_ATTCONTROL_STEER_SPEED_MIN (lateral-accel limit)
    sim_max_speed_m_s: float = 20.0      # SIM_Rover.h max_speed
    sim_max_accel_m_s2: float = 10.0     # SIM_Rover.h max_accel
    sim_max_wheel_turn_rad: float = math.radians(35.0)  # SIM_Rover.h max_wheel_turn
    sim_turning_circle_m: float = 1.8    # SIM_Rover.h turning_circle (diameter at full lock)
    substep_s: float = 0.02              # AR_ATTCONTROL_DT: integration sub-step

    def __post_init__(self) -> None:
        for k in ("speed_max_m_s", "accel_max_m_s2", "cruise_speed_m_s", "turn_rate_max_rad_s",
                  "turn_accel_max_rad_s2", "sim_max_speed_m_s", "sim_max_accel_m_s2", "sim_turning_circle_m",
                  "substep_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"ardupilot plant: {k} must be > 0, got {getattr(self, k)}")
        if self.delay_s < 0:
            raise ValueError(f"ardupilot plant: delay_s must be >= 0, got {self.delay_s}")

    @property
    def equivalent_wheelbase_m(self) -> float:
        """Bicycle wheelbase of the SITL model: full-lock radius x tan(full lock)."""
        return 0.5 * self.sim_turning_circle_m * math.tan(self.sim_max_wheel_turn_rad)

    def with_(self, **kw) -> "ArduPilotParams":
        return replace(self, **kw)


@dataclass(frozen=True)
class PlantState:
    """Internal state of the firmware-like plant, arrays of the rovers' shape (SI units).

    v, w: actual speed and turn rate; v_des, w_des: the accel-limited targets; z_v, z_w: the PI
    integrators; hist_*: the last setpoints (oldest first) with their times, for the input delay."""

    t_s: float
    v: np.ndarray
    w: np.ndarray
    v_des: np.ndarray
    w_des: np.ndarray
    z_v: np.ndarray
    z_w: np.ndarray
    stopped: np.ndarray  # bool: the stop controller holds the throttle at 0
    hist_t: np.ndarray   # (K,)
    hist_v: np.ndarray   # (K, *shape)
    hist_w: np.ndarray   # (K, *shape)


def initial_state(shape, params: ArduPilotParams, dt_s: float) -> PlantState:
    """At rest, no setpoint yet. ``dt_s``: the (smallest) step the caller will use, to size the delay line."""
    shape = tuple(np.atleast_1d(shape)) if not isinstance(shape, tuple) else shape
    k = int(math.ceil(params.delay_s / dt_s)) + 2
    z = np.zeros(shape)
    return PlantState(0.0, z, z, z, z, z, z, np.ones(shape, dtype=bool), np.full(k, -math.inf),
                      np.zeros((k,) + shape), np.zeros((k,) + shape))


def _delayed(st: PlantState, t_s: float, delay_s: float):
    """The setpoint in force at t_s - delay_s: the newest one sent by then (the line starts with zeros at
    -inf; if steps were shorter than the line was sized for, the oldest one kept)."""
    idx = max(0, int(np.searchsorted(st.hist_t, t_s - delay_s + 1e-12, side="right")) - 1)
    return st.hist_v[idx], st.hist_w[idx]


def _speed_loop(p: ArduPilotParams, v_cmd, v, v_des, z_v, stopped, h):
    """One sub-step of the speed controller (the stop controller for a zero setpoint) and the SITL
    longitudinal model; returns (v, v_des, z_v, stopped)."""
    decel = p.decel_max_m_s2 if p.decel_max_m_s2 > 0 else p.accel_max_m_s2
    dv = np.where(np.abs(v_cmd) < np.abs(v_des), decel, p.accel_max_m_s2) * h
    v_des = np.minimum(np.maximum(v_cmd, v_des - dv), v_des + dv)
    zero = v_cmd == 0.0
    stopped = zero & (stopped | ((v_des == 0.0) & (np.abs(v) <= p.stop_speed_m_s)))
    e = v_des - v
    thr_raw = p.cruise_throttle / p.cruise_speed_m_s * v_des + p.speed_p * e + z_v
    thr = np.minimum(np.maximum(thr_raw, -1.0), 1.0)
    z_v = np.where(thr == thr_raw, np.minimum(np.maximum(z_v + p.speed_i * e * h, -1.0), 1.0), z_v)
    thr = np.where(stopped, 0.0, thr)    # stopped: throttle 0, I-term reset (get_throttle_out_stop)
    z_v = np.where(stopped, 0.0, z_v)
    a = p.sim_max_accel_m_s2 * (thr * p.sim_max_speed_m_s - v) / p.sim_max_speed_m_s
    return v + a * h, v_des, z_v, stopped


def _steer_loop(p: ArduPilotParams, w_cmd, v, w, w_des, z_w, h):
    """One sub-step of the turn-rate controller and the SITL Ackermann model; returns (w, w_des, z_w)."""
    dw = p.turn_accel_max_rad_s2 * h
    w_des = np.minimum(np.maximum(w_cmd, w_des - dw), w_des + dw)
    lat = np.maximum(p.turn_max_g * GRAVITY_M_S2 / np.maximum(np.abs(v), p.steer_speed_min_m_s), math.radians(1.0))
    lim = np.minimum(lat, p.turn_rate_max_rad_s)
    w_des = np.minimum(np.maximum(w_des, -lim), lim)
    err = w_des - w
    u = p.steer_ff * w_des + p.steer_p * err + z_w
    av = np.abs(v)
    fast = av > p.speed_scale_base_m_s
    s_raw = np.where(fast, u * p.speed_scale_base_m_s / np.where(fast, av, 1.0), u)
    s = np.minimum(np.maximum(s_raw, -1.0), 1.0)
    free = fast & (s == s_raw)
    z_w = np.where(free, np.minimum(np.maximum(z_w + p.steer_i * err * h, -p.steer_imax), p.steer_imax), z_w)
    mwt = p.sim_max_wheel_turn_rad
    # the motors reverse the steering when backing up, so the yaw rate keeps the command's sign
    w_new = 2.0 * av * np.sin(s * mwt) / (p.sim_turning_circle_m * math.sin(mwt))
    return w_new, w_des, z_w


def ardupilot_step(x, y, th, v_cmd, w_cmd, st: PlantState, p: ArduPilotParams, dt_s: float,
                   metres_per_unit: float = 1.0):
    """Advance the firmware-like plant by dt_s with setpoint (v_cmd [units/s], w_cmd [rad/s, CCW])
    received now. Returns (x, y, th, state); ``state.v / metres_per_unit`` is the speed in units/s."""
    m = float(metres_per_unit)
    vc = np.minimum(np.maximum(np.asarray(v_cmd, dtype=float) * m, -p.speed_max_m_s), p.speed_max_m_s)
    wc = np.asarray(w_cmd, dtype=float)
    hist_t = np.append(st.hist_t[1:], st.t_s)
    hist_v = np.concatenate([st.hist_v[1:], vc[None] + 0.0 * st.hist_v[:1]])
    hist_w = np.concatenate([st.hist_w[1:], wc[None] + 0.0 * st.hist_w[:1]])
    st = replace(st, hist_t=hist_t, hist_v=hist_v, hist_w=hist_w)
    n = max(1, int(math.ceil(dt_s / p.substep_s - 1e-9)))
    h = dt_s / n
    v, w, v_des, w_des, z_v, z_w, stopped = st.v, st.w, st.v_des, st.w_des, st.z_v, st.z_w, st.stopped
    x, y, th = (np.asarray(a, dtype=float) for a in (x, y, th))
    for i in range(n):
        vk, wk = _delayed(st, st.t_s + i * h, p.delay_s)
        w, w_des, z_w = _steer_loop(p, wk, v, w, w_des, z_w, h)
        v_new, v_des, z_v, stopped = _speed_loop(p, vk, v, v_des, z_v, stopped, h)
        x, y, th = unicycle_step(x, y, th, 0.5 * (v + v_new) / m, w, h)
        v = v_new
    return x, y, th, replace(st, t_s=st.t_s + dt_s, v=v, w=w, v_des=v_des, w_des=w_des, z_v=z_v, z_w=z_w,
                             stopped=stopped)


class Plant:
    """One rover group's plant, chosen by name: ``step(x, y, th, v_cmd, w_cmd, dt_s)`` returns the new
    pose and the motion (v [units/s], w [rad/s]) it had over the step. Holds only the plant state."""

    def __init__(self, name: str, shape, limits: VehicleLimits, *, dt_s: float,
                 params: ArduPilotParams | None = None, metres_per_unit: float = 1.0) -> None:
        self.name = check_plant(name)
        self.limits = limits
        self.params = params or ArduPilotParams()
        self.metres_per_unit = float(metres_per_unit)
        if not self.metres_per_unit > 0:
            raise ValueError(f"metres_per_unit must be > 0, got {metres_per_unit}")
        self.v = np.zeros(shape)
        self.state = initial_state(tuple(np.shape(self.v)), self.params, dt_s) if name == "ardupilot" else None

    def step(self, x, y, th, v_cmd, w_cmd, dt_s: float):
        if self.state is None:
            v, w = limit_command(v_cmd, w_cmd, self.v, self.limits, dt_s)
            x, y, th = unicycle_step(x, y, th, v, w, dt_s)
            self.v = v
            return x, y, th, v, w
        x, y, th, self.state = ardupilot_step(x, y, th, v_cmd, w_cmd, self.state, self.params, dt_s,
                                              self.metres_per_unit)
        self.v = self.state.v / self.metres_per_unit
        return x, y, th, self.v, self.state.w
