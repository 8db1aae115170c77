"""Stopping-distance speed caps: no rover drives towards another rover, or towards the nearest rock
or mine cell of the map, faster than it can stop short of it.

The cap on a rover's speed along its heading is ``sqrt(2 a gap) - a dt`` on the speed *towards* the
obstacle (divided by the cosine between heading and obstacle direction), with ``a`` a share
(:data:`BRAKE_ACCEL_SHARE`) of the vehicle's max acceleration and ``gap`` the distance left before the
stop distance.  Pure and vectorised: poses are arrays (..., R) (e.g. (B, R) for B formations of R
rovers), caps come back with the same shape (``inf`` where nothing limits).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BRAKE_ACCEL_SHARE", "MIN_COS", "rover_brake_cap", "obstacle_brake_cap", "nearest_obstacle_cells"]

#: Share of the vehicle's max acceleration the brakes count on.
BRAKE_ACCEL_SHARE = 0.8
#: Obstacles less than ~87 deg off the heading count (and the cosine divisor stays finite).
MIN_COS = 0.05


def rover_brake_cap(x, y, th, v, *, rover_radius_m: float, gap_m: float, max_accel_m_s2: float,
                    dt_s: float) -> np.ndarray:
    """Speed cap (..., R) of each rover so that its closing speed on every other rover of its formation
    ahead of it stays below sqrt(2 a (distance - 2 rover_radius_m - gap_m)), counting the other rover's
    current speed ``v`` away from it."""
    x, y, th, v = (np.asarray(a, dtype=float) for a in (x, y, th, v))
    a = BRAKE_ACCEL_SHARE * max_accel_m_s2
    dx = x[..., None, :] - x[..., :, None]          # [..., i, j]: from i to j
    dy = y[..., None, :] - y[..., :, None]
    d = np.hypot(dx, dy)
    dn = np.where(d > 0, d, 1.0)
    ux, uy = dx / dn, dy / dn
    cos_i = np.cos(th)[..., :, None] * ux + np.sin(th)[..., :, None] * uy   # i's heading towards j
    away_j = v[..., None, :] * (np.cos(th)[..., None, :] * ux + np.sin(th)[..., None, :] * uy)
    gap = d - 2 * rover_radius_m - gap_m
    allowed = np.sqrt(2 * a * np.maximum(gap, 0.0)) - a * dt_s + away_j     # i's speed towards j
    cap = np.where((cos_i > MIN_COS) & (d > 0), np.maximum(allowed, 0.0) / np.maximum(cos_i, MIN_COS), np.inf)
    n = x.shape[-1]
    cap[..., np.arange(n), np.arange(n)] = np.inf
    return cap.min(axis=-1)


def obstacle_brake_cap(x, y, th, obstacle_x, obstacle_y, *, stop_m: float, max_accel_m_s2: float,
                       dt_s: float) -> np.ndarray:
    """Speed cap of each rover (same shape as x) so that its speed towards its obstacle point
    (obstacle_x, obstacle_y; NaN: none) stays below sqrt(2 a (distance - stop_m))."""
    x, y, th = (np.asarray(a, dtype=float) for a in (x, y, th))
    a = BRAKE_ACCEL_SHARE * max_accel_m_s2
    dx = np.asarray(obstacle_x, dtype=float) - x
    dy = np.asarray(obstacle_y, dtype=float) - y
    d = np.hypot(dx, dy)
    with np.errstate(invalid="ignore"):
        cos_i = (np.cos(th) * dx + np.sin(th) * dy) / np.where(d > 0, d, 1.0)
        allowed = np.maximum(np.sqrt(2 * a * np.maximum(d - stop_m, 0.0)) - a * dt_s, 0.0)
        return np.where(cos_i > MIN_COS, allowed / np.maximum(cos_i, MIN_COS), np.inf)


def nearest_obstacle_cells(field, x, y) -> dict:
    """Centre (x, y) of the nearest rock cell and of the nearest mine cell of an avoidance field
    (:func:`gcs.control.avoidance.build_field`, i.e. the GCS map) to each point, by kind
    ("rock", "mine"); a kind the field holds none of is absent. Points outside the field use the
    nearest border cell's answer."""
    out = {}
    c = field.cell_size_m
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    col = np.clip(np.floor((x - field.origin_x_m) / c), 0, field.shape[1] - 1).astype(np.intp)
    row = np.clip(np.floor((y - field.origin_y_m) / c), 0, field.shape[0] - 1).astype(np.intp)
    for kind, idx in (("rock", field.rock_idx), ("mine", field.mine_idx)):
        if idx is not None:
            out[kind] = (field.origin_x_m + (idx[1, row, col] + 0.5) * c, field.origin_y_m + (idx[0, row, col] + 0.5) * c)
    return out
