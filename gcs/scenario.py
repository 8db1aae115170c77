"""Scenario files (TOML): one validated object, built at the edge.

Unknown or wrong keys raise :class:`ScenarioError` naming the key and the file;
the CLI turns that into a one-line message and exit code 2.

    [scenario]  name, duration_s, dt_s, v_d, seed, start_jitter (units), length_scale (units; default:
                the nearest slot's distance from the leader, gcs.control.scale), damping_horizon_s
    [path]      kind = "line": start = [x, y], heading_deg
                kind = "arc":  center = [x, y], radius, start_angle_deg, direction = "ccw"|"cw"
                ref_lead: initial distance of the reference point ahead of the
                leader's projection on the path (units; default 150 x length_scale / 583.1)
    [vehicle]   wheelbase, max_steer_deg, min_speed, max_speed, max_turn_rate, max_accel
    [leader]    name, start = [x, y, heading_deg]
    [[followers]] name, offset = [Dx, Dy] (leader body frame), start = [x, y, heading_deg]
    [world]     optional, free-form: read by the mapping/exploration code

The tables are the dataclasses below (defaults there only); fleetbase.config checks them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from fleetbase.config import InvalidConfigError, load_table, read_toml, setting
from gcs.control.actuator import ActuatorModel
from gcs.control.formation import Formation
from gcs.control.path import ArcPath, LinePath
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
    length_scale: float | None = None  # units, gcs.control.scale (None: derived from the slots)
    damping_horizon_s: float = 0.0     # s, gcs.control.scale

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
    dt_s: float = setting(gt=0)
    v_d: float = setting(gt=0)
    seed: int = 0
    start_jitter: float = 0.0            # units: start positions drawn +- this around the given ones
    length_scale: float | None = setting(None, gt=0)  # units; None: the nearest slot's distance
    damping_horizon_s: float = setting(0.0, ge=0, le=60)  # follower damping for lagging vehicles

    def __post_init__(self) -> None:
        if not self.duration_s > self.dt_s:
            raise ValueError(f"duration_s must be > dt_s, got {self.duration_s:g} <= {self.dt_s:g}")


@dataclass(frozen=True, kw_only=True)
class _PathSection:
    ref_lead: float | None = None        # units ahead of the leader's projection at the start; None: 150 scaled


@dataclass(frozen=True, kw_only=True)
class LinePathSection(_PathSection):
    """[path] kind = "line"."""

    kind: Literal["line"]
    start: tuple[float, float] = (0.0, 0.0)
    heading_deg: float = 0.0

    def path(self) -> LinePath:
        return LinePath(self.start[0], self.start[1], math.radians(self.heading_deg))


@dataclass(frozen=True, kw_only=True)
class ArcPathSection(_PathSection):
    """[path] kind = "arc"."""

    kind: Literal["arc"]
    radius: float = setting(gt=0)
    center: tuple[float, float] = (0.0, 0.0)
    start_angle_deg: float = 0.0
    direction: Literal["ccw", "cw"] = "ccw"

    def path(self) -> ArcPath:
        return ArcPath(self.center[0], self.center[1], self.radius, math.radians(self.start_angle_deg),
                       self.direction == "ccw")


@dataclass(frozen=True, kw_only=True)
class VehicleSection:
    """[vehicle] (units, units/s, rad/s, units/s^2)"""

    wheelbase: float = 2.0
    max_steer_deg: float = 35.0
    min_speed: float = 0.0
    max_speed: float = 10.0
    max_turn_rate: float = 0.5
    max_accel: float = 2.0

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
    start: tuple[float, float, float]    # x, y, heading_deg


@dataclass(frozen=True, kw_only=True)
class FollowerSection:
    """[[followers]]"""

    name: str | None = None              # None: follower<k>, k = 1, 2, ... in file order
    offset: tuple[float, float]          # Dx, Dy in the leader's body frame
    start: tuple[float, float, float]    # x, y, heading_deg


@dataclass(frozen=True, kw_only=True)
class ScenarioFile:
    """A whole scenario file; [world] is free-form (read by the mapping / exploration code)."""

    scenario: ScenarioSection
    path: LinePathSection | ArcPathSection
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
    ls = sc.length_scale if sc.length_scale is not None else formation_length_scale(
        [r.offset[0] for r in robots], [r.offset[1] for r in robots])
    ref_lead = f.path.ref_lead if f.path.ref_lead is not None else PAPER_REF_LEAD * length_ratio(ls)
    return Scenario(
        name=sc.name, source=source, duration_s=sc.duration_s, dt_s=sc.dt_s, v_d=sc.v_d, seed=sc.seed,
        start_jitter=sc.start_jitter, path=f.path.path(), ref_lead=ref_lead, actuator=f.vehicle.actuator(),
        robots=tuple(robots), world=f.world, length_scale=sc.length_scale,
        damping_horizon_s=sc.damping_horizon_s,
    )
