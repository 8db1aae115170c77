"""Scenario files (TOML): one validated object, built at the edge.

Unknown or wrong keys raise :class:`ScenarioError` naming the key and the file;
the CLI turns that into a one-line message and exit code 2.

    [scenario]  name, duration_s, dt_s, v_d, seed, start_jitter (units), length_scale (units; default:
                the nearest slot's distance from the leader, gcs.control.scale), damping_horizon_s,
                along_damping_horizon_s
    [path]      kind = "line": start = [x, y], heading_deg
                kind = "arc":  center = [x, y], radius, start_angle_deg, direction = "ccw"|"cw"
                kind = "segments": start = [x, y], heading_deg, [[path.segments]] kind = "line", length
                                   | kind = "arc", radius, turn_deg (> 0 left, < 0 right), joined end to end
                kind = "waypoints": points = [[x, y], ...] (world units) or latlon = [[lat, lon], ...] with
                                   home = [lat, lon] (world (0, 0)) and metres_per_unit; the corners are
                                   filleted with arcs of fillet_radius (default: the smallest radius on which
                                   every slot stays within the vehicle limits at v_d)
                ref_lead: initial distance of the reference point ahead of the
                leader's projection on the path (units; default 150 x length_scale / 583.1)
    [vehicle]   wheelbase, max_steer_deg, min_speed, max_speed, max_turn_rate, max_accel,
                plant = "unicycle" (ideal, default) | "ardupilot" (firmware-like, sim/plant.py),
                plant_metres_per_unit (metres per world unit, for the ardupilot plant's SI parameters)
    [leader]    name, start = [x, y, heading_deg]
    [[followers]] name, offset = [Dx, Dy] (leader body frame), start = [x, y, heading_deg]
    [world]     optional, free-form: read by the mapping/exploration code

The tables are the dataclasses below (defaults there only); fleetbase.config checks them.
Absurd values are refused with the key and the file: more than MAX_STEPS steps, coordinates and lengths
beyond MAX_COORD, speeds beyond MAX_SPEED, v_d above max_speed; a path on which some slot cannot be held
at any speed is refused naming the segment and the slot (gcs.control.speed_plan), and where a slot needs
a slower formation the scenario carries the speed plan (``Scenario.speed_plan``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from fleetbase.config import InvalidConfigError, load_table, read_toml, setting
from gcs.control.actuator import ActuatorModel
from gcs.control.formation import Formation
from gcs.control.path import ArcPath, LinePath, PathGeometryError, SegmentPath, waypoint_path
from gcs.control.speed_plan import (InfeasiblePath, SpeedPlan, VehicleBounds, min_feasible_radius, plan_span,
                                     plan_speed)

MAX_STEPS = 2_000_000        #: duration_s / dt_s above this is refused (the recorded trajectory would not fit)
MAX_COORD = 1e7              #: |coordinates|, lengths and radii (units) above this are refused
MAX_SPEED = 1e4              #: speeds (units/s) above this are refused
from gcs.control.scale import PAPER_REF_LEAD, formation_length_scale, length_ratio


class ScenarioError(InvalidConfigError):
    """Invalid scenario file; the message names the file and the key."""


@dataclass(frozen=True)
class Robot:
    name: str
    offset: tuple[float, float]
    start: tuple[float, float, float]  # x, y, heading [rad]


@dataclass(frozen=True)
class Scenario:
    name: str
    source: str
    duration_s: float
    dt_s: float
    v_d: float
    seed: int
    start_jitter: float
    path: LinePath | ArcPath
    ref_lead: float
    actuator: ActuatorModel
    robots: tuple[Robot, ...]  # robots[0] is the leader
    world: dict = field(default_factory=dict, compare=False)
    plant: str = "unicycle"              # the in-process plant: "unicycle" | "ardupilot" (sim/plant.py)
    plant_metres_per_unit: float = 1.0
    speed_plan: SpeedPlan | None = field(default=None, compare=False)  # None: v_d all along
    length_scale: float | None = None  # units, gcs.control.scale (None: derived from the slots)
    damping_horizon_s: float = 0.0     # s, gcs.control.scale
    along_damping_horizon_s: float = 0.0  # s, gcs.control.scale
    slot_frame: bool = False           # gcs.control.slot_frame (False: the leader's body frame, eq. 8)
    leader_sweep: float | None = None  # gcs.control.leader_sweep (None: the leader turns as eq. 2-5)
    motion_frame: bool = True          # gcs.control.motion_frame (False: eq. 8's errors as printed, the paper's)
    approach: bool = True              # gcs.control.approach: the leader's start joins its path on a planned curve, where needed

    @property
    def names(self) -> list[str]:
        return [r.name for r in self.robots]

    def formation(self) -> Formation:
        return Formation(
            offsets_x=np.array([r.offset[0] for r in self.robots]),
            offsets_y=np.array([r.offset[1] for r in self.robots]),
            v_d=self.v_d,
            actuator=self.actuator,
            length_scale=self.length_scale,
            damping_horizon_s=self.damping_horizon_s,
            along_damping_horizon_s=self.along_damping_horizon_s,
            slot_frame=self.slot_frame,
            leader_sweep=self.leader_sweep,
            motion_frame=self.motion_frame,
        )

    def start_poses(self, rng: np.random.Generator | None = None):
        p = np.array([r.start for r in self.robots], dtype=float)
        if self.start_jitter > 0:
            rng = rng or np.random.default_rng(self.seed)
            p[:, :2] += rng.uniform(-self.start_jitter, self.start_jitter, (len(p), 2))
        return p[:, 0], p[:, 1], p[:, 2]

    def ref_s0(self) -> float:
        x, y, _ = self.robots[0].start
        return float(self.path.project(x, y)) + self.ref_lead


# --------------------------------------------------------------------------- the file's tables


@dataclass(frozen=True, kw_only=True)
class ScenarioSection:
    """[scenario]"""

    name: str
    duration_s: float = setting(gt=0)
    dt_s: float = setting(ge=1e-4)
    v_d: float = setting(gt=0, le=MAX_SPEED)
    seed: int = setting(0, ge=0, lt=2**63)
    start_jitter: float = setting(0.0, ge=0, le=MAX_COORD)  # units: start positions drawn +- this around the given ones
    length_scale: float | None = setting(None, gt=0, le=MAX_COORD)  # units; None: the nearest slot's distance
    damping_horizon_s: float = setting(0.0, ge=0, le=60)  # follower damping for lagging vehicles
    along_damping_horizon_s: float = setting(0.0, ge=0, le=60)  # the same along track (speed loop)
    slot_frame: bool = False  # slots in frames that turn no faster than they can be followed (gcs.control.slot_frame)
    leader_sweep: float | None = setting(None, gt=0, le=1)  # the leader turns no faster than its slots can follow
    motion_frame: bool = True  # the follower's errors along / across its slot's motion (gcs.control.motion_frame)
    approach: bool = True  # where needed, the leader's start joins its path on a curve every slot can follow (gcs.control.approach)

    def __post_init__(self) -> None:
        if not self.duration_s > self.dt_s:
            raise ValueError(f"duration_s must be > dt_s, got {self.duration_s:g} <= {self.dt_s:g}")
        if self.duration_s / self.dt_s > MAX_STEPS:
            raise ValueError(f"duration_s / dt_s = {self.duration_s / self.dt_s:.3g} steps, above the limit of "
                             f"{MAX_STEPS:,} (shorten duration_s or lengthen dt_s)")


@dataclass(frozen=True, kw_only=True)
class _PathSection:
    ref_lead: float | None = setting(None, gt=0, le=MAX_COORD)  # units ahead of the leader's projection at the start; None: 150 scaled


@dataclass(frozen=True, kw_only=True)
class LinePathSection(_PathSection):
    """[path] kind = "line"."""

    kind: Literal["line"]
    start: tuple[float, float] = setting((0.0, 0.0), ge=-MAX_COORD, le=MAX_COORD)
    heading_deg: float = 0.0

    def path(self, auto_radius=None) -> LinePath:
        return LinePath(self.start[0], self.start[1], math.radians(self.heading_deg))


@dataclass(frozen=True, kw_only=True)
class ArcPathSection(_PathSection):
    """[path] kind = "arc"."""

    kind: Literal["arc"]
    radius: float = setting(gt=0, le=MAX_COORD)
    center: tuple[float, float] = setting((0.0, 0.0), ge=-MAX_COORD, le=MAX_COORD)
    start_angle_deg: float = 0.0
    direction: Literal["ccw", "cw"] = "ccw"

    def path(self, auto_radius=None) -> ArcPath:
        return ArcPath(self.center[0], self.center[1], self.radius, math.radians(self.start_angle_deg),
                       self.direction == "ccw")


@dataclass(frozen=True, kw_only=True)
class LineSegmentSection:
    """[[path.segments]] kind = "line"."""

    kind: Literal["line"]
    length: float = setting(gt=0, le=MAX_COORD)

    def piece(self) -> tuple[float, float]:
        return self.length, 0.0


def _nonzero(v: float) -> None:
    if v == 0 or abs(v) > 36000:
        raise ValueError(f"must be non-zero and within +-36000 deg, got {v:g}")


@dataclass(frozen=True, kw_only=True)
class ArcSegmentSection:
    """[[path.segments]] kind = "arc": turn_deg > 0 turns left (ccw), < 0 right."""

    kind: Literal["arc"]
    radius: float = setting(gt=0, le=MAX_COORD)
    turn_deg: float = setting(check=_nonzero)

    def piece(self) -> tuple[float, float]:
        return self.radius * math.radians(abs(self.turn_deg)), math.copysign(1.0 / self.radius, self.turn_deg)


@dataclass(frozen=True, kw_only=True)
class SegmentsPathSection(_PathSection):
    """[path] kind = "segments": line and arc segments joined end to end from a start pose."""

    kind: Literal["segments"]
    start: tuple[float, float] = setting((0.0, 0.0), ge=-MAX_COORD, le=MAX_COORD)
    heading_deg: float = 0.0
    segments: tuple[LineSegmentSection | ArcSegmentSection, ...]

    def __post_init__(self) -> None:
        if not self.segments:
            raise ValueError("segments must hold at least one [[path.segments]] table")

    def path(self, auto_radius=None) -> SegmentPath:
        return SegmentPath.build(self.start, math.radians(self.heading_deg), [g.piece() for g in self.segments])


@dataclass(frozen=True, kw_only=True)
class WaypointsPathSection(_PathSection):
    """[path] kind = "waypoints": a polyline with filleted corners, in world units or lat/lon."""

    kind: Literal["waypoints"]
    points: tuple[tuple[float, float], ...] = setting((), ge=-MAX_COORD, le=MAX_COORD)   # world units
    latlon: tuple[tuple[float, float], ...] = setting((), ge=-180.0, le=180.0)          # degrees
    home: tuple[float, float] | None = setting(None, ge=-180.0, le=180.0)  # lat, lon of world (0, 0)
    metres_per_unit: float = setting(1.0, gt=0, le=1e6)
    fillet_radius: float | None = setting(None, gt=0, le=MAX_COORD)  # None: from the limits (module doc)

    def __post_init__(self) -> None:
        if bool(self.points) == bool(self.latlon):
            raise ValueError("give the waypoints as exactly one of points (world units) or latlon (degrees)")
        if self.latlon and self.home is None:
            raise ValueError("latlon waypoints need home = [lat, lon] (the world origin)")
        if len(self.points or self.latlon) < 2:
            raise ValueError("a waypoint path needs at least 2 waypoints")

    def world_points(self):
        if self.points:
            return np.array(self.points, dtype=float)
        from protocols.frames import WorldFrame

        wf = WorldFrame(self.home[0], self.home[1], 0.0, self.metres_per_unit)
        north, east = wf.latlon_to_ned(*np.array(self.latlon, dtype=float).T)
        x, y, _ = wf.ned_to_world(north, east, 0.0)
        return np.column_stack([x, y])

    def path(self, auto_radius=None) -> SegmentPath:
        pts = self.world_points()
        far = np.flatnonzero(np.abs(pts).max(axis=1) > MAX_COORD)
        if len(far):
            raise PathGeometryError(f"waypoint {far[0] + 1} is {np.abs(pts[far[0]]).max():.3g} units from the world "
                                    f"origin, beyond {MAX_COORD:g} (check home / metres_per_unit)")
        r = self.fillet_radius if self.fillet_radius is not None else auto_radius()
        return waypoint_path(pts, r)


@dataclass(frozen=True, kw_only=True)
class VehicleSection:
    """[vehicle] (units, units/s, rad/s, units/s^2)"""

    wheelbase: float = setting(2.0, le=MAX_COORD)
    max_steer_deg: float = setting(35.0, lt=90)
    min_speed: float = setting(0.0, ge=0, le=MAX_SPEED)
    max_speed: float = setting(10.0, le=MAX_SPEED)
    max_turn_rate: float = setting(0.5, le=1e3)
    max_accel: float = setting(2.0, le=1e6)
    plant: Literal["unicycle", "ardupilot"] = "unicycle"  # the simulated plant (sim/plant.py)
    plant_metres_per_unit: float = setting(gt=0, default=1.0)  # metres per unit, for the ardupilot plant

    def __post_init__(self) -> None:
        self.actuator()                  # ActuatorModel's checks, named [vehicle]

    def actuator(self) -> ActuatorModel:
        return ActuatorModel(wheelbase=self.wheelbase, max_steer_rad=math.radians(self.max_steer_deg),
                             min_speed=self.min_speed, max_speed=self.max_speed,
                             max_turn_rate=self.max_turn_rate, max_accel=self.max_accel)


@dataclass(frozen=True, kw_only=True)
class LeaderSection:
    """[leader]"""

    name: str = "leader"
    start: tuple[float, float, float] = setting(ge=-MAX_COORD, le=MAX_COORD)   # x, y, heading_deg


@dataclass(frozen=True, kw_only=True)
class FollowerSection:
    """[[followers]]"""

    name: str | None = None              # None: follower<k>, k = 1, 2, ... in file order
    offset: tuple[float, float] = setting(ge=-MAX_COORD, le=MAX_COORD)         # Dx, Dy in the leader's body frame
    start: tuple[float, float, float] = setting(ge=-MAX_COORD, le=MAX_COORD)   # x, y, heading_deg


@dataclass(frozen=True, kw_only=True)
class ScenarioFile:
    """A whole scenario file; [world] is free-form (read by the mapping / exploration code)."""

    scenario: ScenarioSection
    path: LinePathSection | ArcPathSection | SegmentsPathSection | WaypointsPathSection
    vehicle: VehicleSection = field(default_factory=VehicleSection)
    leader: LeaderSection
    followers: tuple[FollowerSection, ...] = ()
    world: dict = field(default_factory=dict)


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    data = read_toml(path, error=ScenarioError, what="scenario file")
    return scenario_from_dict(data, str(path))


def scenario_from_dict(data: dict, source: str = "<scenario>") -> Scenario:
    f = load_table(ScenarioFile, data, where=source, error=ScenarioError)

    def pose(start):
        x, y, h = start
        return (x, y, math.radians(h))

    robots = [Robot(f.leader.name, (0.0, 0.0), pose(f.leader.start))]
    robots += [Robot(fo.name or f"follower{i + 1}", fo.offset, pose(fo.start)) for i, fo in enumerate(f.followers)]
    names = [r.name for r in robots]
    if len(set(names)) != len(names):
        raise ScenarioError(f"{source}: robot names must be unique, got {names}")
    sc = f.scenario
    if sc.v_d > f.vehicle.max_speed:
        raise ScenarioError(f"{source}: key 'scenario.v_d' = {sc.v_d:g} is above the vehicle's max_speed "
                            f"{f.vehicle.max_speed:g} (key 'vehicle.max_speed')")
    act = f.vehicle.actuator()
    ox, oy = [r.offset[0] for r in robots], [r.offset[1] for r in robots]
    try:
        path = f.path.path(lambda: min_feasible_radius(ox, oy, sc.v_d, VehicleBounds.of(act)))
    except PathGeometryError as exc:
        raise ScenarioError(f"{source}: [path]: {exc}") from None
    ls = sc.length_scale if sc.length_scale is not None else formation_length_scale(ox, oy)
    ref_lead = f.path.ref_lead if f.path.ref_lead is not None else PAPER_REF_LEAD * length_ratio(ls)
    scn = Scenario(
        name=sc.name, source=source, duration_s=sc.duration_s, dt_s=sc.dt_s, v_d=sc.v_d, seed=sc.seed,
        start_jitter=sc.start_jitter, path=path, ref_lead=ref_lead, actuator=act,
        robots=tuple(robots), world=f.world, plant=f.vehicle.plant,
        plant_metres_per_unit=f.vehicle.plant_metres_per_unit, length_scale=sc.length_scale,
        damping_horizon_s=sc.damping_horizon_s, along_damping_horizon_s=sc.along_damping_horizon_s,
        slot_frame=sc.slot_frame, leader_sweep=sc.leader_sweep, motion_frame=sc.motion_frame,
        approach=sc.approach,
    )
    plan = mission_speed_plan(scn)
    return scn if plan.constant else dataclasses.replace(scn, speed_plan=plan)


def mission_speed_plan(sc: Scenario, duration_s: float | None = None) -> SpeedPlan:
    """The speed plan over the stretch the leader covers in ``duration_s`` (default the scenario's) from
    its start; ScenarioError naming the segment and the slot where no speed can hold a slot."""
    x, y, _ = sc.robots[0].start
    s_from, s_to = plan_span(sc.path, float(sc.path.project(x, y)), sc.ref_lead, sc.v_d, duration_s or sc.duration_s)
    try:
        return plan_speed(sc.path, [r.offset[0] for r in sc.robots], [r.offset[1] for r in sc.robots], sc.names,
                          sc.v_d, VehicleBounds.of(sc.actuator), s_from, s_to)
    except InfeasiblePath as exc:
        raise ScenarioError(f"{sc.source}: [path] infeasible: {exc}") from None


_PATH_KINDS = {"line": LinePathSection, "arc": ArcPathSection, "segments": SegmentsPathSection,
               "waypoints": WaypointsPathSection}


def path_section(table, where: str, section: str = "path", error: type[InvalidConfigError] = ScenarioError):
    """A [path] table (any kind) validated on its own, e.g. a fleet config's [mission.path]."""
    if not isinstance(table, dict):
        raise error(f"{where}: [{section}] must be a table, got {table!r}")
    kind = table.get("kind")
    if kind not in _PATH_KINDS:
        raise error(f"{where}: key '{section}.kind' must be one of {', '.join(map(repr, _PATH_KINDS))}, got {kind!r}")
    return load_table(_PATH_KINDS[kind], table, where=where, section=section, error=error)


def homed(table, home: tuple[float, float] | None, metres_per_unit: float = 1.0):
    """A [path] table of latlon waypoints without its own home given ``home`` (a fleet config's [frame])."""
    if isinstance(table, dict) and table.get("kind") == "waypoints" and "latlon" in table and "home" not in table \
            and home is not None:
        return table | {"home": list(home), "metres_per_unit": metres_per_unit}
    return table


def with_path(sc: Scenario, table: dict, where: str, section: str = "mission.path",
              home: tuple[float, float] | None = None, metres_per_unit: float = 1.0) -> Scenario:
    """``sc`` following the path of ``table`` (a [path] table) instead of its own, with its speed plan;
    latlon waypoints without a home take ``home`` / ``metres_per_unit`` (a fleet config's [frame])."""
    sec = path_section(homed(table, home, metres_per_unit), where, section)
    ox, oy = [r.offset[0] for r in sc.robots], [r.offset[1] for r in sc.robots]
    try:
        path = sec.path(lambda: min_feasible_radius(ox, oy, sc.v_d, VehicleBounds.of(sc.actuator)))
    except PathGeometryError as exc:
        raise ScenarioError(f"{where}: [{section}]: {exc}") from None
    ref_lead = sec.ref_lead if sec.ref_lead is not None else sc.ref_lead  # None: the scenario's (scaled) default
    out = dataclasses.replace(sc, path=path, ref_lead=ref_lead, source=where, speed_plan=None)
    plan = mission_speed_plan(out)
    return out if plan.constant else dataclasses.replace(out, speed_plan=plan)
