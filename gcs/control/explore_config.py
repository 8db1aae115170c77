"""Settings of an exploration mission: ``[world.explore]`` and the GCS's view of ``[world.sensors]``.

Shared by the in-process harness (:mod:`gcs.lab.explore`, which also builds the simulated sensors
from :class:`SensorConfig`) and the mission of `gcs run` (:mod:`gcs.fleet.explore`), so neither needs
the other. Pure: frozen dataclasses and one TOML-table reader (:func:`explore_settings`).

TOML (inside the scenario's free-form ``[world]`` section; every key optional)::

    [world.explore]
    area = [x0, y0, x1, y1]               # area of interest (default: whole world minus 2 m)
    coverage_target = 0.95                # share of AoI cells swept that ends the mission
    lane_overlap = 0.1                    # lawnmower lanes overlap by this share of the swath
    lookahead_m = 6.0
    ...                                   # the fields of ExploreConfig below

    [world.sensors]
    fan_fov_deg = 120.0
    fan_beams = 15
    fan_range_m = 15.0
    fan_noise_m = 0.05
    fan_outlier_prob = 0.0
    detector_radius_m = 3.0
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fleetbase.config import InvalidConfigError, load_table, setting
from gcs.control.avoidance import AvoidanceParams

__all__ = ["SensorConfig", "ExploreConfig", "explore_settings", "default_area", "EXPLORE_AVOIDANCE"]

#: Avoidance for metre-scale formations (slots ~6 m apart): influence zones shorter than the
#: library defaults so that a mine 4 m off the path does not scatter the formation.
EXPLORE_AVOIDANCE = AvoidanceParams(rock_margin_m=1.0, rock_influence_m=6.0, mine_margin_m=2.0,
                                    mine_influence_m=6.0, sensor_margin_m=1.0, sensor_influence_m=6.0,
                                    rover_margin_m=1.5, rover_influence_m=4.0, border_margin_m=1.0,
                                    border_influence_m=5.0)


@dataclass(frozen=True)
class SensorConfig:
    """The rovers' distance fan and mine detector (``[world.sensors]``). The GCS uses the fan's
    range and the detector radius (swath, avoidance); the simulator builds its sensors from all of it
    (gcs.lab.explore.fan / detector)."""

    fan_fov_deg: float = setting(120.0, gt=0, le=360)
    fan_beams: int = setting(15, ge=1)
    fan_range_m: float = setting(15.0, gt=0)
    fan_noise_m: float = setting(0.05, ge=0)
    fan_outlier_prob: float = setting(0.0, ge=0, le=1)
    detector_radius_m: float = setting(3.0, gt=0)


@dataclass(frozen=True)
class ExploreConfig:
    area: tuple[float, float, float, float] | None = None
    coverage_target: float = 0.95
    lane_overlap: float = 0.1
    lookahead_m: float = 6.0
    max_time_s: float = 3600.0
    cell_size_m: float = 1.0
    rover_radius_m: float = 0.5
    detour: bool = True
    detour_seed: int = 1
    stall_escape: bool = True             # forced GA detour when the leader makes no progress (see GADetour)
    # sweep path (gcs explore): perimeter lap first, corners filleted (U-turns become semicircles)
    perimeter: bool = False
    corner_radius_m: float = 0.0          # 0: sharp corners (the plain lawnmower)
    # speed governor (0 = off): the formation's v_d is scaled down near known / sensed obstacles,
    # in turns and while a follower is away from its slot
    slow_speed_m_s: float = 0.0           # speed within slow_near_m of an obstacle (and the floor)
    slow_near_m: float = 8.0
    slow_far_m: float = 20.0              # full v_d beyond this distance
    turn_speed_m_s: float = 0.0           # speed while the path ahead turns (0 = no turn slow-down)
    wait_slot_error_m: float = 0.0        # a follower this far from its slot slows the leader (0 = off)
    # follower rejoin supervisor (line of sight to the slot) beyond rejoin_out_m, fuzzy law again inside
    # rejoin_in_m; 0 = the controller's default (RejoinParams(), sized for the paper's formation units)
    rejoin_out_m: float = 0.0
    rejoin_in_m: float = 0.0
    # rover-rover braking: no rover drives towards another faster than it can stop short of it
    # (sqrt(2 a d) on the gap left, a = 80 % of max_accel); the repulsion alone starts 3 m out and a
    # re-slotting follower at 4-5 m/s cannot stop in that
    rover_brake: bool = False
    rover_brake_gap_m: float = 0.5       # gap (between rover outlines) the braking aims to keep
    # the same braking towards the nearest rock cell and mine cell of the GCS map (a mine first seen by
    # the detector 6 m ahead of a rover at 6 m/s is inside its stopping distance)
    obstacle_brake: bool = False
    obstacle_brake_gap_m: float = 1.0    # gap between the rover's outline and a rock cell's edge / a mine's cell centre
    sensors: SensorConfig = setting(default_factory=SensorConfig, in_file=False)   # TOML: [world.sensors]

    def __post_init__(self) -> None:
        if not 0 < self.coverage_target <= 1:
            raise ValueError(f"coverage_target must be in (0, 1], got {self.coverage_target}")
        if not 0 <= self.lane_overlap < 1:
            raise ValueError(f"lane_overlap must be in [0, 1), got {self.lane_overlap}")
        if (self.rejoin_out_m > 0 or self.rejoin_in_m > 0) and not 0 < self.rejoin_in_m < self.rejoin_out_m:
            raise ValueError(f"need 0 < rejoin_in_m < rejoin_out_m, got {self.rejoin_in_m}, {self.rejoin_out_m}")
        for k in ("slow_speed_m_s", "corner_radius_m", "turn_speed_m_s", "wait_slot_error_m"):
            if not (math.isfinite(getattr(self, k)) and getattr(self, k) >= 0):
                raise ValueError(f"{k} must be finite and >= 0, got {getattr(self, k)}")
        if not 0 < self.slow_near_m < self.slow_far_m:
            raise ValueError(f"need 0 < slow_near_m < slow_far_m, got {self.slow_near_m}, {self.slow_far_m}")
        for k in ("lookahead_m", "max_time_s", "cell_size_m", "rover_radius_m"):
            if not (math.isfinite(getattr(self, k)) and getattr(self, k) > 0):
                raise ValueError(f"{k} must be finite and > 0, got {getattr(self, k)}")
        if self.area is not None:
            x0, y0, x1, y1 = self.area
            if not (x1 > x0 and y1 > y0):
                raise ValueError(f"area must be [x0, y0, x1, y1] with x1 > x0 and y1 > y0, got {list(self.area)}")


def explore_settings(world: dict, *, source: str,
                     error: type[InvalidConfigError] = InvalidConfigError) -> ExploreConfig:
    """The validated ExploreConfig (with its sensors) of a scenario's ``[world]`` table (not changed);
    unknown keys and bad values raise ``error`` naming ``source`` and the key."""
    sens = load_table(SensorConfig, world.get("sensors", {}), where=source, section="world.sensors", error=error)
    cfg = load_table(ExploreConfig, world.get("explore", {}), where=source, section="world.explore", error=error,
                     given={"sensors": sens})
    size = world.get("size")
    if isinstance(size, (int, float)) and not isinstance(size, bool) and size > 0:
        from gcs.mapping.grid import MAX_CELLS

        n = math.ceil(size / cfg.cell_size_m - 1e-9)
        if n * n > MAX_CELLS:
            raise error(f"{source}: key 'world.explore.cell_size_m' = {cfg.cell_size_m:g} on the {size:g} m world "
                        f"(key 'world.size') gives {n} x {n} cells, more than {MAX_CELLS:,}: the map could not be "
                        "allocated")
    if cfg.area is not None and isinstance(size, (int, float)):
        x0, y0, x1, y1 = cfg.area
        if x0 < 0 or y0 < 0 or x1 > size or y1 > size:
            raise error(f"{source}: key 'world.explore.area' {list(cfg.area)} is not inside the {size:g} m world")
    return cfg


def default_area(cfg: ExploreConfig, world_size_m: float) -> tuple[float, float, float, float]:
    """The area of interest: ``cfg.area``, else the whole world less 2 m on each side."""
    return cfg.area or (2.0, 2.0, world_size_m - 2.0, world_size_m - 2.0)
