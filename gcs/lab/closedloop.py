"""In-process closed loop: formation controllers + the vectorised unicycle simulator.

This harness is where the controller (gcs.control) meets the plant model
(sim.kinematics, or with the scenario's ``vehicle.plant = "ardupilot"`` the firmware-like
plant of sim.plant); the two packages never import each other. Time advances by
a fixed step; poses are arrays of shape (B, R) — B independent formations
(B > 1 when the GA evaluates a whole population at once).
"""

from __future__ import annotations

import numpy as np

from gcs.control.approach import approach_needed, plan_approach
from gcs.control.path import SegmentPath, leader_progress, reference_curvature
from gcs.scenario import Scenario
from gcs.trajectory import Trajectory
from sim.kinematics import VehicleLimits, limit_command, unicycle_step
from sim.plant import Plant


def vehicle_limits(sc: Scenario) -> VehicleLimits:
    a = sc.actuator
    return VehicleLimits(min_speed=a.min_speed, max_speed=a.max_speed, max_turn_rate=a.max_turn_rate,
                         max_accel=a.max_accel)


def plant_for(sc: Scenario, shape, dt_s: float) -> Plant | None:
    """The scenario's plant for rovers of ``shape``; None for the ideal unicycle (the loop then runs
    limit_command + unicycle_step itself, exactly as before the plant option existed)."""
    if sc.plant == "unicycle":
        return None
    return Plant(sc.plant, shape, vehicle_limits(sc), dt_s=dt_s, metres_per_unit=sc.plant_metres_per_unit)


def references(sc: Scenario, s0: np.ndarray, n_steps: int):
    """Reference points of every step, computed before the loop (they do not depend on the state):
    rx, ry (n_steps + 1, B), the feed-forward curvature there (None on a straight path) and the leader's
    planned speed (n_steps + 1, B) (None: v_d all along; with a speed plan the reference moves at the
    planned speed of the point ref_lead behind it, gcs.control.speed_plan)."""
    t = np.arange(n_steps + 1)[:, None] * sc.dt_s
    v_lead = None
    if sc.speed_plan is None:
        s_ref = s0[None, :] + sc.v_d * t
    else:
        s_lead = np.column_stack([sc.speed_plan.advance(b - sc.ref_lead, t[:, 0]) for b in s0])
        s_ref = s_lead + sc.ref_lead
        v_lead = sc.speed_plan.speed(s_lead)
    rx, ry = sc.path.point(s_ref)
    kappa = reference_curvature(sc.path, s_ref, sc.ref_lead)
    return rx, ry, (kappa if np.any(kappa) else None), v_lead, s_ref


#: The approach's sweep bound: every slot within this fraction of max speed while the leader flies it.
APPROACH_SPEED_FRACTION = 1.0


def approach_references(sc, x, y, th, n_steps: int):
    """As :func:`references`, with the leader's planned approach (gcs.control.approach) from its start
    poses x, y, th (B,) prepended to the path: the reference starts ref_lead along the approach and runs at
    v_d; the curvature is the chord's (gcs.control.path.reference_curvature) on the combined path."""
    f = sc.formation()
    b = len(x)
    v = np.broadcast_to(np.reshape(np.asarray(sc.v_d, dtype=float), (-1,)), (b,))
    lead = np.broadcast_to(np.reshape(np.asarray(sc.ref_lead, dtype=float), (-1,)), (b,))
    dx, dy = np.atleast_2d(f.offsets_x)[:, 1:], np.atleast_2d(f.offsets_y)[:, 1:]
    v_lim = APPROACH_SPEED_FRACTION * sc.actuator.max_speed
    ap = plan_approach(sc.path, x, y, th, v, dx, dy, v_lim, lead)
    t = np.arange(n_steps + 1)[:, None] * sc.dt_s
    s_ref = lead[None, :] + v[None, :] * t
    rx, ry, kappa = ap.reference(s_ref, lead[None, :])
    return rx, ry, kappa, None, s_ref


def start_references(sc, x, y, th, s0, n_steps: int):
    """The references of a run from start poses x, y, th ((B,) each, the leader's): the planned approach
    (approach_references) on the rows where gcs.control.approach.approach_needed says an unplanned start would
    sweep the slots out, the plain path (references, bit for bit) elsewhere; and that mask (B,)."""
    f = sc.formation()
    dx, dy = np.atleast_2d(f.offsets_x)[:, 1:], np.atleast_2d(f.offsets_y)[:, 1:]
    v = np.broadcast_to(np.reshape(np.asarray(sc.v_d, dtype=float), (-1,)), x.shape)
    lead = np.broadcast_to(np.reshape(np.asarray(sc.ref_lead, dtype=float), (-1,)), x.shape)
    need = approach_needed(sc.path, x, y, th, v, dx, dy, APPROACH_SPEED_FRACTION * sc.actuator.max_speed, lead)
    plain = references(sc, s0, n_steps)
    if not need.any():
        return plain, need
    rx, ry, kappa, _, s_ref = (np.array(a, dtype=float) if a is not None else None for a in plain)
    ax, ay, ak, _, a_s = approach_references(sc, x, y, th, n_steps)
    kappa = np.zeros_like(rx) if kappa is None else kappa
    for a, b in ((rx, ax), (ry, ay), (kappa, ak), (s_ref, a_s)):
        a[:, need] = b[:, need]
    return (rx, ry, kappa, None, s_ref), need


#: Planned starts kept between runs of the same cases (the GA runs them once per generation with other gains):
#: a small FIFO of (key, path objects, references); a hit needs the same path objects (``is``) and equal arrays.
_START_MEMO: list = []
_START_MEMO_SIZE = 8


def _start_key(sc, x, y, th, s0, n_steps: int):
    """What :func:`start_references` reads, as a key (the path objects themselves are compared on a hit)."""
    f = sc.formation()
    arrays = (x, y, th, s0, sc.v_d, sc.ref_lead, f.offsets_x, f.offsets_y, getattr(sc.path, "rows", ()))
    parts = tuple((np.shape(a), np.asarray(a, dtype=float).tobytes()) for a in arrays)
    from gcs.control import approach as A

    planner = tuple(getattr(A, k) for k in _PLANNER_KNOBS) + (APPROACH_SPEED_FRACTION,)
    return (n_steps, float(sc.dt_s), float(sc.actuator.max_speed), float(sc.actuator.max_turn_rate), planner, parts)


#: The planner's module settings a kept start depends on (tests and benches change some of them).
_PLANNER_KNOBS = ("SAFETY", "MIN_SIDE", "MAX_APPROACH_S", "MAX_SLOPE", "BISECT_STEPS", "SETTLE_WINDOW_S",
                  "TOLERANCE_PCT", "NEED_FRACTION", "RAMP", "APPROACH_FORWARD", "PROFILE")


def memo_start_references(sc, x, y, th, s0, n_steps: int):
    """:func:`start_references`, kept for the next run with the same path objects and equal inputs (a copy of
    the arrays each time: the loop writes into kappa). Planning depends on neither gains nor controller."""
    paths = tuple(getattr(sc.path, "paths", (sc.path,)))
    key = _start_key(sc, x, y, th, s0, n_steps)
    hit = next((e for e in _START_MEMO if e[0] == key and len(e[1]) == len(paths)
                and all(a is b for a, b in zip(e[1], paths))), None)
    if hit is None:
        hit = (key, paths, start_references(sc, x, y, th, s0, n_steps))
        _START_MEMO.append(hit)
        del _START_MEMO[:-_START_MEMO_SIZE]
    (rx, ry, kappa, v_lead, s_ref), need = hit[2]
    return tuple(None if a is None else np.array(a) for a in (rx, ry, kappa, v_lead, s_ref)), need.copy()


def approach_join_s(sc, x, y, th) -> np.ndarray:
    """Per row (B,): the seconds after which the start approach :func:`run` plans from the leaders' start
    poses x, y, th ((B,) each) joins the path (its length / v_d), NaN where none is planned (not needed,
    ``approach`` off, a speed plan, no followers). Planning only, as :func:`start_references`."""
    x, y, th = (np.asarray(a, dtype=float) for a in (x, y, th))
    out = np.full(x.shape, np.nan)
    f = sc.formation()
    dx, dy = np.atleast_2d(f.offsets_x)[:, 1:], np.atleast_2d(f.offsets_y)[:, 1:]
    if not getattr(sc, "approach", False) or sc.speed_plan is not None or dx.shape[1] == 0:
        return out
    v = np.broadcast_to(np.reshape(np.asarray(sc.v_d, dtype=float), (-1,)), x.shape)
    lead = np.broadcast_to(np.reshape(np.asarray(sc.ref_lead, dtype=float), (-1,)), x.shape)
    v_lim = APPROACH_SPEED_FRACTION * sc.actuator.max_speed
    need = approach_needed(sc.path, x, y, th, v, dx, dy, v_lim, lead)
    if need.any():
        ap = plan_approach(sc.path, x, y, th, v, dx, dy, v_lim, lead)
        out[need] = (ap.length / np.maximum(v, 1e-9))[need]
    return out


def approach_applies(sc, rovers: int) -> bool:
    """Whether :func:`run` plans a start approach (where needed) for ``sc``: the approach on, no speed plan,
    followers to plan it for."""
    return bool(getattr(sc, "approach", False)) and sc.speed_plan is None and rovers > 1


def run(sc: Scenario, controller, batch: int = 1, start=None, duration_s: float | None = None,
        record: bool = True, v0=None, plan=None) -> Trajectory:
    """Simulate ``controller`` on scenario ``sc``.

    start: optional (x, y, th) arrays of shape (B, R) (default: the scenario's
    start poses for every formation); v0: optional speeds (B, R) the robots
    already have at the start (default: at rest). ``plan``: the start approach's
    ((rx, ry, kappa, v_lead, s_ref), on_approach) of these rows as
    :func:`memo_start_references` gives them, planned by the caller (the GA plans
    its cases once: gcs.lab.fitness.simulate_cases); None: planned here. Returns the
    full trajectory (only the last step with record=False).
    """
    dt = sc.dt_s
    n = int(round((duration_s or sc.duration_s) / dt))
    if start is None:
        x0, y0, th0 = sc.start_poses()
        x = np.tile(x0, (batch, 1))
        y = np.tile(y0, (batch, 1))
        th = np.tile(th0, (batch, 1))
    else:
        x, y, th = (np.array(a, dtype=float) for a in start)
        batch = x.shape[0]
    r = x.shape[1]
    lim = vehicle_limits(sc)
    plant = plant_for(sc, (batch, r), dt)
    state = controller.initial_state(batch)
    v_prev = np.zeros((batch, r)) if v0 is None else np.array(v0, dtype=float)
    s0 = np.full(batch, sc.ref_s0()) if start is None else sc.path.project(x[:, 0], y[:, 0]) + sc.ref_lead
    on_approach = np.zeros(batch, dtype=bool)
    if plan is not None and approach_applies(sc, r):
        (rx, ry, kappa, v_lead, s_ref), on_approach = plan
    elif approach_applies(sc, r):  # gcs.control.approach, where needed
        (rx, ry, kappa, v_lead, s_ref), on_approach = memo_start_references(sc, x[:, 0], y[:, 0], th[:, 0], s0, n)
    else:
        rx, ry, kappa, v_lead, s_ref = references(sc, s0, n)
    segments = isinstance(sc.path, SegmentPath) and not on_approach.all()  # the feed-forward follows the leader's progress
    T = n + 1 if record else 1
    out = {k: np.empty((T, batch, r)) for k in ("x", "y", "th", "v", "w")}
    ox, oy, oth, ov, ow = (out[k] for k in ("x", "y", "th", "v", "w"))
    kept = [] if record and plant is None else None  # (a plant may hand back arrays it updates in place)
    for k in range(n + 1):
        planned = () if v_lead is None else (v_lead[k],)  # the speed plan's leader speed, when there is one
        if segments and kappa is not None:
            k_on = reference_curvature(sc.path, s_ref[k], sc.ref_lead,
                                       leader_progress(sc.path, x[:, 0], y[:, 0], s_ref[k], sc.ref_lead))
            kappa[k] = np.where(on_approach, kappa[k], k_on)  # rows on their approach keep its chord curvature
        v, w, state = controller.step(k * dt, x, y, th, rx[k], ry[k], v_prev, state, dt,
                                      None if kappa is None else kappa[k], *planned)
        v, w = limit_command(v, w, v_prev, lim, dt)
        if kept is not None:  # stacked once at the end (fresh arrays every step: nothing aliases them)
            kept.append((x, y, th, v, w))
        else:
            i = k if record else 0
            ox[i], oy[i], oth[i], ov[i], ow[i] = x, y, th, v, w
        if k < n:
            if plant is None:
                x, y, th = unicycle_step(x, y, th, v, w, dt)
            else:  # the firmware-like plant: v, w (recorded) are the commands, its motion lags them
                x, y, th, _, _ = plant.step(x, y, th, v, w, dt)
            v_prev = v
    for o, rows in zip((ox, oy, oth, ov, ow), zip(*kept) if kept else ()):
        np.stack(rows, out=o)
    refs_x, refs_y = (rx, ry) if record else (rx[-1:], ry[-1:])
    return Trajectory(np.arange(T) * dt, ox, oy, oth, ov, ow, refs_x, refs_y, tuple(sc.names))
