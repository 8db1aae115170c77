"""Decoded MAVLink sensor events + the rover's latest pose -> OccupancyMap updates.

Pure (no I/O, no clock) and independent of the simulator: the events are the
codec's :class:`protocols.codec.ObstacleDistance` and
:class:`protocols.codec.MineDetectorScan`, whatever sent them.

Units: the map is laid out in world units (``GridSpec`` calls them ``_m``; one
unit is one metre unless the scenario says otherwise); sensor reports are in
metres and are divided by ``metres_per_unit``. The pose is the rover's world
pose ``(x, y, theta)`` (theta CCW from +x/east), e.g. from GLOBAL_POSITION_INT
through ``WorldFrame.global_to_world``.

Angles: ``ObstacleDistance.beam_angles_rad`` is already CCW-positive in the
sensor frame (the codec negates the wire's clockwise angles), so for frame
MAV_FRAME_BODY_FRD a beam's world bearing is ``theta + beam_angles_rad[j]``,
exactly what ``OccupancyMap.update_fan`` expects.

What is rejected and counted in the map's counters (never written):

* everything ``update_fan`` / ``update_detector`` reject (NaN pose or
  detection, detection beyond the detector radius, out of area, ...);
* ``R_NO_POSE``: a report from a rover whose pose is not known yet;
* ``R_UNSUPPORTED_FRAME``: OBSTACLE_DISTANCE in a frame other than BODY_FRD
  (a north-aligned scan would need the rover's heading removed; ArduPilot
  treats every frame as body-relative, we do not guess);
* ``R_IMPLAUSIBLE_MAX_RANGE`` / ``R_IMPLAUSIBLE_DETECTOR_RADIUS``: a sensor
  claiming more reach than :class:`AdapterLimits` allows (a junk frame must
  not sweep or mark a huge disc).

Fan counters count beams (as ``update_fan``), detector counters count reports.
OBSTACLE_DISTANCE slots that carry no reading (NaN: UINT16_MAX or impossible
values the codec already counted) are counted in ``ignored[I_UNKNOWN_BEAM]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from gcs.mapping.occupancy import CellChanges, OccupancyMap
from protocols.codec import MineDetectorScan, ObstacleDistance

__all__ = [
    "Pose", "AdapterLimits", "apply_obstacle_distance", "apply_mine_scan", "apply_sensor_event",
    "R_NO_POSE", "R_UNSUPPORTED_FRAME", "R_IMPLAUSIBLE_MAX_RANGE", "R_IMPLAUSIBLE_DETECTOR_RADIUS",
    "I_UNKNOWN_BEAM",
]

R_NO_POSE = "no_pose"
R_UNSUPPORTED_FRAME = "unsupported_frame"
R_IMPLAUSIBLE_MAX_RANGE = "implausible_max_range"
R_IMPLAUSIBLE_DETECTOR_RADIUS = "implausible_detector_radius"
I_UNKNOWN_BEAM = "unknown_beam"

_BODY_FRD = 12  # MAV_FRAME_BODY_FRD


@dataclass(frozen=True, slots=True)
class Pose:
    """A rover's world pose: x, y in world units, theta rad CCW from +x (east)."""

    x: float
    y: float
    theta: float


@dataclass(frozen=True)
class AdapterLimits:
    """Largest sensor reach (metres) believed; beyond it the whole report is rejected."""

    max_range_m: float = 100.0
    max_detector_radius_m: float = 10.0

    def __post_init__(self) -> None:
        for k in ("max_range_m", "max_detector_radius_m"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"AdapterLimits.{k} must be finite and > 0, got {v!r}")


_DEFAULT_LIMITS = AdapterLimits()


def _check_k(metres_per_unit: float) -> float:
    if not (math.isfinite(metres_per_unit) and metres_per_unit > 0):
        raise ValueError(f"metres_per_unit must be finite and > 0, got {metres_per_unit!r}")
    return float(metres_per_unit)


def apply_obstacle_distance(omap: OccupancyMap, ev: ObstacleDistance, pose: Pose | None, *,
                            metres_per_unit: float = 1.0, limits: AdapterLimits = _DEFAULT_LIMITS) -> CellChanges:
    """Fold one OBSTACLE_DISTANCE into ``omap`` (one ``update_fan`` call)."""
    k = _check_k(metres_per_unit)
    known = ~np.isnan(ev.ranges_m)
    n_known = int(known.sum())
    unknown = ev.ranges_m.size - n_known
    if unknown:
        omap.ignored[I_UNKNOWN_BEAM] += unknown
    if n_known == 0:
        return CellChanges.empty()
    if pose is None:
        omap.rejected[R_NO_POSE] += n_known
        return CellChanges.empty()
    if ev.frame != _BODY_FRD:
        omap.rejected[R_UNSUPPORTED_FRAME] += n_known
        return CellChanges.empty()
    if not (math.isfinite(ev.max_distance_m) and 0 < ev.max_distance_m <= limits.max_range_m):
        omap.rejected[R_IMPLAUSIBLE_MAX_RANGE] += n_known
        return CellChanges.empty()
    max_u = ev.max_distance_m / k
    r = ev.ranges_m[known] / k
    r = np.where(np.isposinf(r), max_u, r)          # "nothing within range" -> update_fan's no-return
    return omap.update_fan(pose.x, pose.y, pose.theta, r[None, :], ev.beam_angles_rad[known][None, :], max_u)


def apply_mine_scan(omap: OccupancyMap, ev: MineDetectorScan, pose: Pose | None, *,
                    metres_per_unit: float = 1.0, limits: AdapterLimits = _DEFAULT_LIMITS) -> CellChanges:
    """Fold one MINE_DETECTOR_SCAN into ``omap`` (one ``update_detector`` call)."""
    k = _check_k(metres_per_unit)
    if pose is None:
        omap.rejected[R_NO_POSE] += 1
        return CellChanges.empty()
    rad = ev.detector_radius_m
    if math.isfinite(rad) and rad > limits.max_detector_radius_m:
        omap.rejected[R_IMPLAUSIBLE_DETECTOR_RADIUS] += 1
        return CellChanges.empty()
    # NaN / negative radius, NaN detection, detection beyond the radius: update_detector counts them
    return omap.update_detector(pose.x, pose.y, pose.theta, np.array([1 if ev.detected else 0]),
                                ev.forward_m / k, ev.right_m / k, rad / k)


def apply_sensor_event(omap: OccupancyMap, ev, poses: Mapping[int, Pose], *, metres_per_unit: float = 1.0,
                       limits: AdapterLimits = _DEFAULT_LIMITS) -> CellChanges | None:
    """Dispatch one decoded event: the map update for sensor events (pose looked
    up by ``ev.sysid``), None for any other event type."""
    if isinstance(ev, ObstacleDistance):
        return apply_obstacle_distance(omap, ev, poses.get(ev.sysid), metres_per_unit=metres_per_unit, limits=limits)
    if isinstance(ev, MineDetectorScan):
        return apply_mine_scan(omap, ev, poses.get(ev.sysid), metres_per_unit=metres_per_unit, limits=limits)
    return None

