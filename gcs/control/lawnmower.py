"""Sweep-path planning for an exploration mission: lane spacing from the formation's swath, a
boustrophedon (lawnmower) over the area of interest, an optional perimeter lap, filleted corners.

Pure geometry in the world frame (m); returns vertex arrays (K, 2) for :class:`gcs.control.polyline.Polyline`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["formation_swath", "lawnmower", "fillet", "sweep_path"]


def formation_swath(offsets_y, detector_radius_m: float) -> float:
    """Width swept by the formation's mine detectors across its direction of travel (contiguous discs)."""
    oy = np.sort(np.asarray(offsets_y, dtype=float))
    gaps = np.diff(oy)
    if np.any(gaps > 2 * detector_radius_m):
        # discs do not overlap: only the widest contiguous band counts
        return 2 * detector_radius_m
    return float(oy[-1] - oy[0] + 2 * detector_radius_m)


def lawnmower(area, swath_m: float, overlap: float, turn_margin_m: float = 0.0) -> np.ndarray:
    """Boustrophedon waypoints over area (x0, y0, x1, y1): lanes along x, spacing swath*(1 - overlap)."""
    x0, y0, x1, y1 = area
    spacing = swath_m * (1.0 - overlap)
    h = y1 - y0
    n = max(1, int(math.ceil((h - swath_m) / spacing)) + 1) if h > swath_m else 1
    ys = y0 + swath_m / 2 + np.arange(n) * spacing
    ys = np.minimum(ys, y1 - swath_m / 2) if h > swath_m else np.full(n, (y0 + y1) / 2)
    pts = []
    xa, xb = x0 + turn_margin_m, x1 - turn_margin_m
    for i, yl in enumerate(ys):
        a, b = (xa, xb) if i % 2 == 0 else (xb, xa)
        pts += [(a, yl), (b, yl)]
    return np.array(pts)


def fillet(pts, radius_m: float, step_rad: float = math.radians(10.0)) -> np.ndarray:
    """Replace every interior corner of a polyline by a circular arc of radius_m (clipped to half the
    shorter adjacent segment), sampled every step_rad. A lawnmower's two 90 deg corners a lane spacing
    apart become a semicircle when radius_m >= spacing / 2."""
    p = np.asarray(pts, dtype=float)
    if radius_m <= 0 or len(p) < 3:
        return p
    out = [p[0]]
    for i in range(1, len(p) - 1):
        a, b, c = p[i - 1], p[i], p[i + 1]
        u, w = b - a, c - b
        lu, lw = np.hypot(*u), np.hypot(*w)
        if lu < 1e-9 or lw < 1e-9:
            continue
        u, w = u / lu, w / lw
        turn = math.atan2(u[0] * w[1] - u[1] * w[0], u @ w)
        if abs(turn) < 1e-6:
            out.append(b)
            continue
        half = abs(turn) / 2
        r = min(radius_m, 0.5 * min(lu, lw) / math.tan(half))
        t = r * math.tan(half)                       # tangent length from the corner
        p0 = b - u * t
        side = 1.0 if turn > 0 else -1.0
        ctr = p0 + side * r * np.array([-u[1], u[0]])
        a0 = math.atan2(p0[1] - ctr[1], p0[0] - ctr[0])
        n = max(2, int(math.ceil(abs(turn) / step_rad)) + 1)
        ang = a0 + side * np.linspace(0.0, abs(turn), n)
        out.extend(np.stack([ctr[0] + r * np.cos(ang), ctr[1] + r * np.sin(ang)], axis=1))
    out.append(p[-1])
    return np.array(out)


def sweep_path(area, swath_m: float, overlap: float, turn_margin_m: float, start_xy, *,
               perimeter: bool = True, corner_radius_m: float = 0.0) -> np.ndarray:
    """The exploration path: from start_xy, one counter-clockwise lap half a swath inside the area's
    border (it sweeps the band the lane turn-arounds cannot), then a lawnmower over the area left
    inside that band, every corner filleted with corner_radius_m. Vertices (K, 2)."""
    x0, y0, x1, y1 = area
    if not perimeter:
        wps = lawnmower(area, swath_m, overlap, turn_margin_m=turn_margin_m)
        return fillet(np.vstack([start_xy, wps]), corner_radius_m)
    h = swath_m / 2
    band = swath_m * (1.0 - overlap)
    inner = (x0 + band, y0 + band, x1 - band, y1 - band)
    wps = lawnmower(inner, swath_m, overlap, turn_margin_m=turn_margin_m)
    sx, sy = start_xy
    lap = [(sx, sy), (max(sx, x0 + h) + h, y0 + h), (x1 - h, y0 + h), (x1 - h, y1 - h), (x0 + h, y1 - h),
           (x0 + h, wps[0, 1])]
    return fillet(np.vstack([lap, wps]), corner_radius_m)
