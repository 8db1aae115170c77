"""Scenario files (TOML): one validated object, built at the edge.

Unknown or wrong keys raise :class:`ScenarioError` naming the key and the file;
the CLI turns that into a one-line message and exit code 2.

    [scenario]  name, duration_s, dt_s, v_d, seed, start_jitter (units, default 0)
    [path]      kind = "line": start = [x, y], heading_deg
                kind = "arc":  center = [x, y], radius, start_angle_deg, direction = "ccw"|"cw"
                ref_lead: initial distance of the reference point ahead of the
                leader's projection on the path (units, default 150)
    [vehicle]   wheelbase, max_steer_deg, min_speed, max_speed, max_turn_rate, max_accel
    [leader]    name, start = [x, y, heading_deg]
    [[followers]] name, offset = [Dx, Dy] (leader body frame), start = [x, y, heading_deg]
    [world]     optional, free-form: read by the mapping/exploration code
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.control.actuator import ActuatorModel
from gcs.control.formation import Formation
from gcs.control.path import ArcPath, LinePath
from gcs.control.tomlfile import read_toml


class ScenarioError(ValueError):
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

    @property
    def names(self) -> list[str]:
        return [r.name for r in self.robots]

    def formation(self) -> Formation:
        return Formation(
            offsets_x=np.array([r.offset[0] for r in self.robots]),
            offsets_y=np.array([r.offset[1] for r in self.robots]),
            v_d=self.v_d,
            actuator=self.actuator,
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


_SPEC = {
    "scenario": {"name": str, "duration_s": float, "dt_s": float, "v_d": float, "seed": int, "start_jitter": float},
    "path": {"kind": str, "start": list, "heading_deg": float, "center": list, "radius": float,
             "start_angle_deg": float, "direction": str, "ref_lead": float},
    "vehicle": {"wheelbase": float, "max_steer_deg": float, "min_speed": float, "max_speed": float,
                "max_turn_rate": float, "max_accel": float},
    "leader": {"name": str, "start": list},
    "followers": {"name": str, "offset": list, "start": list},
}
_REQUIRED = {
    "scenario": ["name", "duration_s", "dt_s", "v_d"],
    "path": ["kind"],
    "leader": ["start"],
    "followers": ["offset", "start"],
}


def _check_table(tbl, section, source):
    if not isinstance(tbl, dict):
        raise ScenarioError(f"{source}: [{section}] must be a table")
    for k, v in tbl.items():
        if k not in _SPEC[section]:
            raise ScenarioError(f"{source}: unknown key '{section}.{k}' (allowed: {', '.join(_SPEC[section])})")
        want = _SPEC[section][k]
        ok = isinstance(v, want) or (want is float and isinstance(v, int) and not isinstance(v, bool))
        if not ok or (want is int and isinstance(v, bool)):
            raise ScenarioError(f"{source}: key '{section}.{k}' must be {want.__name__}, got {v!r}")
        if want is float and not math.isfinite(v):
            raise ScenarioError(f"{source}: key '{section}.{k}' must be finite, got {v!r}")
    for k in _REQUIRED.get(section, []):
        if k not in tbl:
            raise ScenarioError(f"{source}: missing key '{section}.{k}'")


def _vec(v, n, key, source):
    if len(v) != n or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) for a in v):
        raise ScenarioError(f"{source}: key '{key}' must be a list of {n} finite numbers, got {v!r}")
    return tuple(float(a) for a in v)


def load_scenario(path: str | Path) -> Scenario:
    path = Path(path)
    data = read_toml(path, ScenarioError, "scenario file")
    return scenario_from_dict(data, str(path))


def scenario_from_dict(data: dict, source: str = "<scenario>") -> Scenario:
    allowed = set(_SPEC) | {"world"}
    for k in data:
        if k not in allowed:
            raise ScenarioError(f"{source}: unknown key '{k}' (allowed sections: {', '.join(sorted(allowed))})")
    for sec in ("scenario", "path", "leader"):
        if sec not in data:
            raise ScenarioError(f"{source}: missing section [{sec}]")
        _check_table(data[sec], sec, source)
    fol = data.get("followers", [])
    if not isinstance(fol, list):
        raise ScenarioError(f"{source}: 'followers' must be an array of tables [[followers]]")
    for i, f in enumerate(fol):
        _check_table(f, "followers", f"{source} (followers[{i}])")
    veh = data.get("vehicle", {})
    _check_table(veh, "vehicle", source)
    sc = data["scenario"]
    if not (sc["dt_s"] > 0 and sc["duration_s"] > sc["dt_s"] and sc["v_d"] > 0):
        raise ScenarioError(f"{source}: need scenario.dt_s > 0, duration_s > dt_s and v_d > 0")
    p = data["path"]
    kind = p["kind"]
    if kind == "line":
        for k in ("center", "radius", "start_angle_deg", "direction"):
            if k in p:
                raise ScenarioError(f"{source}: key 'path.{k}' does not apply to kind = \"line\"")
        x0, y0 = _vec(p.get("start", [0.0, 0.0]), 2, "path.start", source)
        path_obj = LinePath(x0, y0, math.radians(p.get("heading_deg", 0.0)))
    elif kind == "arc":
        for k in ("start", "heading_deg"):
            if k in p:
                raise ScenarioError(f"{source}: key 'path.{k}' does not apply to kind = \"arc\"")
        if "radius" not in p or p["radius"] <= 0:
            raise ScenarioError(f"{source}: key 'path.radius' must be > 0 for an arc")
        cx, cy = _vec(p.get("center", [0.0, 0.0]), 2, "path.center", source)
        direction = p.get("direction", "ccw")
        if direction not in ("ccw", "cw"):
            raise ScenarioError(f"{source}: key 'path.direction' must be \"ccw\" or \"cw\", got {direction!r}")
        path_obj = ArcPath(cx, cy, float(p["radius"]), math.radians(p.get("start_angle_deg", 0.0)), direction == "ccw")
    else:
        raise ScenarioError(f"{source}: key 'path.kind' must be \"line\" or \"arc\", got {kind!r}")
    try:
        act = ActuatorModel(
            wheelbase=veh.get("wheelbase", 2.0),
            max_steer_rad=math.radians(veh.get("max_steer_deg", 35.0)),
            min_speed=veh.get("min_speed", 0.0),
            max_speed=veh.get("max_speed", 10.0),
            max_turn_rate=veh.get("max_turn_rate", 0.5),
            max_accel=veh.get("max_accel", 2.0),
        )
    except ValueError as e:
        raise ScenarioError(f"{source}: [vehicle]: {e}") from None

    def pose(v, key):
        x, y, h = _vec(v, 3, key, source)
        return (x, y, math.radians(h))

    ld = data["leader"]
    robots = [Robot(ld.get("name", "leader"), (0.0, 0.0), pose(ld["start"], "leader.start"))]
    for i, f in enumerate(fol):
        robots.append(
            Robot(f.get("name", f"follower{i + 1}"), _vec(f["offset"], 2, f"followers[{i}].offset", source),
                  pose(f["start"], f"followers[{i}].start"))
        )
    names = [r.name for r in robots]
    if len(set(names)) != len(names):
        raise ScenarioError(f"{source}: robot names must be unique, got {names}")
    return Scenario(
        name=sc["name"], source=source, duration_s=float(sc["duration_s"]), dt_s=float(sc["dt_s"]),
        v_d=float(sc["v_d"]), seed=int(sc.get("seed", 0)), start_jitter=float(sc.get("start_jitter", 0.0)),
        path=path_obj, ref_lead=float(p.get("ref_lead", 150.0)), actuator=act, robots=tuple(robots),
        world=dict(data.get("world", {})),
    )
