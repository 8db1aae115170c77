"""Speed governor of an exploring formation: the leader's speed (a share of v_d per formation) is
lowered near known or sensed obstacles, while the path ahead turns, and while a follower is off its
slot.

Pure and vectorised over B formations of R rovers: poses (B, R), fan ranges (B, R, beams), map
distances (B, R); each input is computed by its own function so a caller can skip the parts that
are switched off.  :func:`speed_scale` combines them into the share of v_d (B,).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["GovernorParams", "speed_scale", "sensed_obstacle_distance", "known_obstacle_distance",
           "slot_errors", "path_turning", "TURN_THRESHOLD_RAD", "MIN_SCALE"]

#: A heading change of the path ahead above this counts as a turn.
TURN_THRESHOLD_RAD = math.radians(15.0)
#: The governor never asks for less than this share of v_d.
MIN_SCALE = 0.05


@dataclass(frozen=True)
class GovernorParams:
    """0 switches a part off (see ExploreConfig for the TOML keys of the same names)."""

    slow_speed_m_s: float = 0.0       # speed within slow_near_m of an obstacle (and the floor)
    slow_near_m: float = 8.0
    slow_far_m: float = 20.0          # full v_d beyond this distance
    turn_speed_m_s: float = 0.0       # speed while the path ahead turns
    wait_slot_error_m: float = 0.0    # a follower this far from its slot slows the leader

    @property
    def active(self) -> bool:
        return self.slow_speed_m_s > 0 or self.turn_speed_m_s > 0 or self.wait_slot_error_m > 0


def speed_scale(v_d_m_s: float, p: GovernorParams, *, obstacle_m=None, turning=None, slot_error_m=None):
    """Share of v_d (B,) for each formation, in [MIN_SCALE, 1].

    obstacle_m (B,): distance to the nearest obstacle (used if p.slow_speed_m_s > 0); turning (B,) bool:
    the path ahead turns (used if p.turn_speed_m_s > 0); slot_error_m (B,): the largest follower slot
    error (used if p.wait_slot_error_m > 0). None for a part that is on raises ValueError."""
    parts = [a for a in (obstacle_m, turning, slot_error_m) if a is not None]
    if not parts:
        raise ValueError("speed_scale needs at least one input")
    vd = float(v_d_m_s)
    v = np.full(np.shape(parts[0]), vd)
    if p.slow_speed_m_s > 0:
        if obstacle_m is None:
            raise ValueError("speed_scale: slow_speed_m_s > 0 needs obstacle_m")
        k = np.clip((obstacle_m - p.slow_near_m) / (p.slow_far_m - p.slow_near_m), 0.0, 1.0)
        v = np.minimum(v, p.slow_speed_m_s + (vd - p.slow_speed_m_s) * k)
    if p.turn_speed_m_s > 0:
        if turning is None:
            raise ValueError("speed_scale: turn_speed_m_s > 0 needs turning")
        v = np.where(turning, np.minimum(v, p.turn_speed_m_s), v)
    if p.wait_slot_error_m > 0:
        if slot_error_m is None:
            raise ValueError("speed_scale: wait_slot_error_m > 0 needs slot_error_m")
        w = p.wait_slot_error_m
        v = np.minimum(v, vd * np.clip(1.0 - (slot_error_m - w) / (2.0 * w), 0.3, 1.0))
    return np.clip(v / vd, MIN_SCALE, 1.0)


def sensed_obstacle_distance(x, y, th, ranges_m, beam_angles_rad, usable_range_m: float, area_origin_xy,
                             area_size_m: float, wall_m: float = 1.0) -> np.ndarray:
    """Nearest distance-fan return per formation (B,) (inf if none). Poses (B, R), ranges (B, R, beams);
    returns that are not finite, not > 0 or not below usable_range_m are ignored, and so are returns
    within wall_m of the border of the formation's square area (origin (B, 2), side area_size_m):
    the GCS knows where the border is, it is not an obstacle."""
    r = np.where(np.isfinite(ranges_m) & (ranges_m > 0) & (ranges_m < usable_range_m), ranges_m, np.inf)
    org = np.asarray(area_origin_xy, dtype=float)
    a = th[:, :, None] + np.asarray(beam_angles_rad)[None, None, :]
    rf = np.where(np.isfinite(r), r, 0.0)
    hx = x[:, :, None] - org[:, :1, None] + rf * np.cos(a)
    hy = y[:, :, None] - org[:, 1:, None] + rf * np.sin(a)
    wall = np.minimum(np.minimum(hx, area_size_m - hx), np.minimum(hy, area_size_m - hy)) < wall_m
    r = np.where(wall, np.inf, r)
    return r.min(axis=(1, 2))


def known_obstacle_distance(x, y, cells: dict, cell_size_m: float) -> np.ndarray:
    """Distance (m) from each rover (x, y) to the edge of its nearest known obstacle cell of the map,
    inf if none. cells: kind -> (cx, cy), the centres of each rover's nearest cell of that kind (same
    shape as x, NaN where the map holds none), e.g. from :func:`gcs.control.brakes.nearest_obstacle_cells`."""
    out = np.full(np.shape(x), np.inf)
    half = 0.5 * cell_size_m
    for cx, cy in cells.values():
        out = np.fmin(out, np.hypot(x - cx, y - cy) - half)
    return out


def slot_errors(x, y, th, offsets_x, offsets_y) -> np.ndarray:
    """(B, R) distance of every rover from its formation slot (offsets (R,) in the leader's frame,
    rover 0 the leader: 0 for it)."""
    c, sn = np.cos(th[:, :1]), np.sin(th[:, :1])
    sx = x[:, :1] + c * offsets_x - sn * offsets_y
    sy = y[:, :1] + sn * offsets_x + c * offsets_y
    return np.hypot(x - sx, y - sy)


def path_turning(paths, s, behind_m: float, ahead_m: float, threshold_rad: float = TURN_THRESHOLD_RAD):
    """(B,) bool: path b turns by more than threshold_rad within [s_b - behind_m, s_b + ahead_m]."""
    return np.array([p.turn_within(si, behind_m, ahead_m) > threshold_rad for p, si in zip(paths, s)])
