"""Generated scenarios for tuning and evaluation: formation shapes, paths, speeds (pure).

A case here is (shape, rovers, v_d, path): the path a straight line or an arc of
``radius_m`` turning ``ccw`` or ``cw``, all starting at the origin heading +x,
the vehicle of the shipped scenarios (max speed 10, max turn rate 0.5 rad/s).

Shapes (slot offsets in the leader's body frame, x ahead, y left; follower j = 1, 2, ...,
k = (j + 1) // 2, odd j on the right, even j on the left; ``spacing`` units):

* ``v``:        (-k * spacing, +-0.6 k * spacing)   (the paper's V is spacing 500)
* ``column``:   (-j * spacing, 0)
* ``line``:     (0, +-k * spacing)                   (line abreast)
* ``echelon``:  (-j * spacing, -0.6 j * spacing)    (all on the right; held-out only)
* ``wide_v``:   (-0.6 k * spacing, +-k * spacing)   (held-out only)

:func:`feasibility` says before any run whether every slot can be held on the
path: on an arc the slot (Dx, Dy) of a leader at (v, omega = +-v / R) moves at
hypot(v - omega Dy, omega Dx) on a circle of radius v_slot / omega about the arc's
centre; infeasible when that speed exceeds the vehicle's max_speed, when omega
exceeds max_turn_rate, or when that radius is below the vehicle's minimum turn
radius (wheelbase / tan(max_steer)).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

from gcs.control.actuator import ActuatorModel
from gcs.control.path import ArcPath, LinePath
from gcs.control.speed_plan import HEADROOM, slot_factors
from gcs.scenario import Robot, Scenario

SHAPES = ("v", "column", "line", "echelon", "wide_v")
DEFAULT_SPACING = 400.0
VEHICLE = ActuatorModel(wheelbase=2.0, max_steer_rad=math.radians(35.0), min_speed=0.0, max_speed=10.0,
                        max_turn_rate=0.5, max_accel=2.0)
DT_S = 0.1
REF_LEAD = 150.0
#: Whether the generated cases read every slot in its slot frame (gcs.control.slot_frame: a frame that turns no
#: faster than the slot can be followed). Off: the leader's body frame of eq. 8, as every shipped scenario.
SLOT_FRAME = False
#: The generated cases' leader sweep limit (gcs.control.leader_sweep: the fraction of max speed every slot keeps
#: within while the leader turns); None: the leader turns as eq. 2-5.
LEADER_SWEEP = None
#: The generated cases' leader look-ahead, as a fraction of the formation's span (the farthest slot's distance from
#: the leader): ref_lead = max(REF_LEAD, LEAD_SPAN * span). 0: REF_LEAD for every formation, as before. The
#: leader's turn rate towards its path scales with v / ref_lead, so a far slot sweeps at ~ v * span / ref_lead: with
#: the look-ahead proportional to the span that sweep no longer grows with the formation's size
#: (docs/generalisation.md, "The leader's start transient").
LEAD_SPAN = 0.0
#: Whether the generated cases' followers read their errors in their slots' direction of motion (gcs.control.motion_frame;
#: on, as in every scenario file that does not say `motion_frame = false`).
MOTION_FRAME = True
#: Whether the generated cases' leader starts on a planned approach to its path where an unplanned start would
#: sweep its slots out (gcs.control.approach.approach_needed; on, as in every scenario file that does not say
#: `approach = false`).
APPROACH = True


def add_variant_flags(ap) -> None:
    """The controller-variant flags of the grid and held-out benches (bench/scenario_grid.py,
    bench/generalisation.py): they set this module's SLOT_FRAME / LEADER_SWEEP / LEAD_SPAN /
    MOTION_FRAME / APPROACH (``apply_variant_flags``)."""
    ap.add_argument("--leader-sweep", type=float, default=None, metavar="FRACTION",
                    help="the leader turns no faster than every slot can follow within FRACTION of max speed "
                    "(gcs.control.leader_sweep; default: off)")
    ap.add_argument("--lead-span", type=float, default=0.0, metavar="K",
                    help="the leader's look-ahead max(150, K x the formation's span) (gcs.tuning.cases.LEAD_SPAN; "
                    "default 0: 150 for every formation)")
    ap.add_argument("--eq8-errors", action="store_true", help="the followers read their errors as eq. 8 prints "
                    "them, in the leader's axes (default: along and across their slots' direction of motion, "
                    "gcs.control.motion_frame)")
    ap.add_argument("--slot-frame", action="store_true", help="every case reads its slots in slot frames "
                    "(gcs.control.slot_frame; default: the leader's body frame, eq. 8)")
    ap.add_argument("--no-approach", dest="approach", action="store_false", help="the leader's start steers "
                    "straight at its path (default: where an unplanned start would sweep the slots out, it joins "
                    "on a planned approach every slot can follow, gcs.control.approach)")
    ap.add_argument("--approach", dest="approach", action="store_true", help=argparse.SUPPRESS)  # the default now
    ap.set_defaults(approach=True)


def apply_variant_flags(args) -> str | None:
    """Set the variants from ``add_variant_flags``' parsed ``args``; an error message (nothing set) when a
    value is out of range, else None."""
    if not (args.leader_sweep is None or 0 < args.leader_sweep <= 1) or not 0 <= args.lead_span <= 10:
        return "--leader-sweep must be in (0, 1] and --lead-span in [0, 10]"
    global SLOT_FRAME, LEADER_SWEEP, LEAD_SPAN, MOTION_FRAME, APPROACH
    SLOT_FRAME, LEADER_SWEEP, LEAD_SPAN = args.slot_frame, args.leader_sweep, args.lead_span
    MOTION_FRAME, APPROACH = not args.eq8_errors, args.approach
    return None


@dataclass(frozen=True)
class CaseSpec:
    shape: str
    rovers: int
    v_d: float
    radius_m: float | None  # None: a straight line
    ccw: bool = True

    @property
    def label(self) -> str:
        path = "line" if self.radius_m is None else f"R{self.radius_m:g}{'ccw' if self.ccw else 'cw'}"
        return f"{self.shape}{self.rovers}-v{self.v_d:g}-{path}"


def shape_offsets(shape: str, rovers: int, spacing: float = DEFAULT_SPACING) -> tuple[np.ndarray, np.ndarray]:
    """Slot offsets (R,) each, the leader's (0, 0) first."""
    if shape not in SHAPES:
        raise ValueError(f"unknown formation shape {shape!r} (choose from {', '.join(SHAPES)})")
    if not 2 <= rovers <= 64:
        raise ValueError(f"a formation needs 2 to 64 rovers, got {rovers}")
    j = np.arange(1, rovers, dtype=float)
    k = (j + 1) // 2
    side = np.where(j % 2 == 1, -1.0, 1.0)
    dx, dy = {
        "v": (-k, 0.6 * side * k),
        "column": (-j, 0.0 * j),
        "line": (0.0 * j, side * k),
        "echelon": (-j, -0.6 * j),
        "wide_v": (-0.6 * k, side * k),
    }[shape]
    return np.concatenate([[0.0], spacing * dx]), np.concatenate([[0.0], spacing * dy])


def make_path(radius_m: float | None, ccw: bool = True):
    if radius_m is None:
        return LinePath(0.0, 0.0, 0.0)
    sign = 1.0 if ccw else -1.0
    return ArcPath(0.0, sign * radius_m, radius_m, -sign * math.pi / 2, ccw)


def make_scenario(spec: CaseSpec, duration_s: float, spacing: float = DEFAULT_SPACING,
                  slot_frame: bool | None = None, v_d: float | None = None) -> Scenario:
    """The scenario of a case: every robot starts at its slot of a leader at the origin heading +x.
    ``slot_frame`` None: :data:`SLOT_FRAME`; ``v_d`` None: the spec's (else e.g. its :func:`planned_speed`)."""
    ox, oy = shape_offsets(spec.shape, spec.rovers, spacing)
    robots = tuple(Robot("leader" if i == 0 else f"f{i}", (float(x), float(y)), (float(x), float(y), 0.0))
                   for i, (x, y) in enumerate(zip(ox, oy)))
    return Scenario(name=spec.label, source=f"<generated {spec.label}>", duration_s=duration_s, dt_s=DT_S,
                    v_d=spec.v_d if v_d is None else v_d, seed=0, start_jitter=0.0, path=make_path(spec.radius_m, spec.ccw),
                    ref_lead=max(REF_LEAD, LEAD_SPAN * float(np.hypot(ox, oy).max())), actuator=VEHICLE, robots=robots,
                    slot_frame=SLOT_FRAME if slot_frame is None else slot_frame, leader_sweep=LEADER_SWEEP,
                    motion_frame=MOTION_FRAME, approach=APPROACH)


def slot_speeds(spec: CaseSpec, spacing: float = DEFAULT_SPACING) -> np.ndarray:
    """Speed each follower's slot needs on the case's path (F,)."""
    ox, oy = shape_offsets(spec.shape, spec.rovers, spacing)
    w = 0.0 if spec.radius_m is None else (1.0 if spec.ccw else -1.0) * spec.v_d / spec.radius_m
    return np.hypot(spec.v_d - w * oy[1:], w * ox[1:])


def feasibility(spec: CaseSpec, actuator: ActuatorModel = VEHICLE, spacing: float = DEFAULT_SPACING) -> str:
    """'' when every slot can be held, else the reason (naming the slot)."""
    if spec.v_d > actuator.max_speed:
        return f"v_d {spec.v_d:g} > max_speed {actuator.max_speed:g}"
    if spec.radius_m is None:
        return ""
    w = spec.v_d / spec.radius_m
    if w > actuator.max_turn_rate:
        return f"turn rate {w:.3g} rad/s > max {actuator.max_turn_rate:g}"
    speeds = slot_speeds(spec, spacing)
    for i, v in enumerate(speeds):
        if v > actuator.max_speed:
            return f"slot f{i + 1} needs {v:.3g} > max_speed {actuator.max_speed:g}"
        if actuator.wheelbase * w > math.tan(actuator.max_steer_rad) * v:  # turn radius v / w too tight
            return f"slot f{i + 1} needs a turn radius {v / w:.3g} below the vehicle's minimum"
    return ""


def planned_speed(spec: CaseSpec, actuator: ActuatorModel = VEHICLE, spacing: float = DEFAULT_SPACING) -> float:
    """The formation speed the mission planner gives the case (gcs.control.speed_plan on a path of constant
    curvature: one speed all along): v_d, lowered until every slot keeps within HEADROOM of max_speed and the
    turn rate within HEADROOM of max_turn_rate, so that the followers keep speed to correct their slot errors."""
    ox, oy = shape_offsets(spec.shape, spec.rovers, spacing)
    k = 0.0 if spec.radius_m is None else (1.0 if spec.ccw else -1.0) / spec.radius_m
    f = float(slot_factors([k], ox, oy).max())
    v_hi = actuator.max_speed / f if f > 0 else math.inf
    if k:
        v_hi = min(v_hi, actuator.max_turn_rate / abs(k))
    return min(spec.v_d, HEADROOM * v_hi)
