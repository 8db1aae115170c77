"""Simulated rover sensors, vectorised over rovers: a distance fan and a mine detector.

Frames and conventions
----------------------
* World frame: x east, y north, heading ``theta`` counter-clockwise from +x (as
  in :mod:`sim.kinematics`).
* Fan beam angles (``DistanceFan.beam_angles_rad``) are body-frame angles,
  counter-clockwise positive from the rover's forward axis, ordered **left to
  right** (index 0 is the leftmost beam at +fov/2).  That is the order of
  MAVLink OBSTACLE_DISTANCE ``distances[]`` whose ``angle_offset`` is clockwise
  positive: ``angle_offset = -fov/2`` in degrees and ``increment_f = fov/(B-1)``
  degrees (see :meth:`DistanceFan.obstacle_distance_layout`).
* Ranges are metres (world units) in float64.  A reading equal to
  ``max_range_m`` means "nothing within range" (OBSTACLE_DISTANCE encodes that
  as ``max_distance + 1`` cm; the MAVLink shell converts).
* Mine detections are in the body frame (forward, right) metres, the frame of
  the project's MINE_DETECTOR message (``forward_m``, ``right_m``).

Everything is pure: inputs are arrays, outputs are new arrays; noise comes only
from a passed ``numpy.random.Generator``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from sim.world import World, signed_distance

__all__ = [
    "DistanceFan",
    "MineDetector",
    "MineDetections",
    "cast_rays",
    "cast_fans",
    "fan_scan",
    "detect_mines",
    "nearest_mine_reports",
]


@dataclass(frozen=True)
class DistanceFan:
    """A fan of range beams.

    fov_rad: total field of view (rad, 0 < fov <= 2 pi); beam_count: B >= 1;
    max_range_m: readings are clipped to this (== "nothing");
    noise_std_m: Gaussian noise on real returns (metres);
    outlier_prob: chance per beam of a spurious return uniform in [0, max_range)
    (models glints and ground strikes; this is what map hit-thresholds are for);
    min_range_m: readings below are clipped up to it.
    """

    fov_rad: float = np.deg2rad(120.0)
    beam_count: int = 15
    max_range_m: float = 20.0
    noise_std_m: float = 0.0
    outlier_prob: float = 0.0
    min_range_m: float = 0.0

    def __post_init__(self) -> None:
        if not (0 < self.fov_rad <= 2 * np.pi):
            raise ValueError(f"fov_rad must be in (0, 2pi], got {self.fov_rad}")
        if self.beam_count < 1:
            raise ValueError(f"beam_count must be >= 1, got {self.beam_count}")
        if not (self.max_range_m > self.min_range_m >= 0):
            raise ValueError("need max_range_m > min_range_m >= 0")
        if self.noise_std_m < 0 or not (0 <= self.outlier_prob <= 1):
            raise ValueError("noise_std_m must be >= 0 and outlier_prob in [0, 1]")

    @property
    def beam_angles_rad(self) -> np.ndarray:
        """(B,) body-frame angles, CCW positive, left to right."""
        if self.beam_count == 1:
            return np.zeros(1)
        if self.fov_rad >= 2 * np.pi - 1e-12:   # full circle: do not duplicate the back beam
            return np.pi - np.arange(self.beam_count) * (2 * np.pi / self.beam_count)
        return np.linspace(self.fov_rad / 2, -self.fov_rad / 2, self.beam_count)

    def obstacle_distance_layout(self) -> tuple[float, float]:
        """(angle_offset_deg, increment_deg) for MAVLink OBSTACLE_DISTANCE (clockwise positive)."""
        a = self.beam_angles_rad
        inc = float(np.rad2deg(a[0] - a[1])) if self.beam_count > 1 else 0.0
        return float(np.rad2deg(-a[0])), inc


def _border_edges(size: float) -> np.ndarray:
    s = float(size)
    return np.array([[0, 0, s, 0], [s, 0, s, s], [s, s, 0, s], [0, s, 0, 0]], dtype=float)


def cast_rays(world: World, ox, oy, angle_world, max_range_m, *, include_border: bool = True,
              chunk_elems: int = 1 << 21) -> np.ndarray:
    """Exact first-hit distance of rays against circles, polygon edges and the border.

    ox, oy, angle_world: (R,) ray origins and world-frame directions;
    max_range_m: scalar or (R,). Returns (R,) distances, ``max_range_m`` where
    nothing is hit within range; 0 for a ray whose origin is inside a rock.
    """
    ox = np.asarray(ox, dtype=float).ravel()
    oy = np.asarray(oy, dtype=float).ravel()
    ang = np.asarray(angle_world, dtype=float).ravel()
    if not (ox.shape == oy.shape == ang.shape):
        raise ValueError(f"cast_rays: ox {ox.shape}, oy {oy.shape}, angle {ang.shape} must match")
    R = ox.size
    rmax = np.broadcast_to(np.asarray(max_range_m, dtype=float), (R,))
    dx, dy = np.cos(ang), np.sin(ang)
    best = rmax.copy()
    edges = world.edges
    if include_border:
        edges = np.vstack([edges, _border_edges(world.size)])
    C, E = len(world.circles), len(edges)
    step = max(1, chunk_elems // max(1, C + E))
    for s in range(0, R, step):
        sl = slice(s, s + step)
        cx, cy, cdx, cdy = ox[sl, None], oy[sl, None], dx[sl, None], dy[sl, None]
        t_best = best[sl]
        if C:
            c = world.circles
            fx, fy = cx - c[:, 0], cy - c[:, 1]
            b = fx * cdx + fy * cdy
            cc = fx * fx + fy * fy - c[:, 2] ** 2
            disc = b * b - cc
            with np.errstate(invalid="ignore"):
                t = -b - np.sqrt(disc)
            t = np.where(cc <= 0, 0.0, t)                   # origin inside the circle
            t = np.where((disc >= 0) & (t >= 0), t, np.inf)
            t_best = np.minimum(t_best, t.min(axis=1))
        if E:
            x0, y0 = edges[:, 0], edges[:, 1]
            ex, ey = edges[:, 2] - x0, edges[:, 3] - y0
            denom = cdx * ey - cdy * ex
            qx, qy = x0 - cx, y0 - cy
            ok = np.abs(denom) > 1e-15
            dn = np.where(ok, denom, 1.0)
            t = (qx * ey - qy * ex) / dn
            u = (qx * cdy - qy * cdx) / dn
            hit = ok & (t >= 0) & (u >= 0) & (u <= 1)
            t_best = np.minimum(t_best, np.where(hit, t, np.inf).min(axis=1))
        best[sl] = t_best
    if len(world.polygons):
        inside = signed_distance(world, ox, oy) <= 0
        best[inside] = 0.0
    return np.minimum(best, rmax)


def _ray_circle_t(ox, oy, dx, dy, cx, cy, cr):
    """First hit t >= 0 of rays against circles (broadcasting); inf where missed, 0 if inside."""
    fx, fy = ox - cx, oy - cy
    b = fx * dx + fy * dy
    cc = fx * fx + fy * fy - cr * cr
    disc = b * b - cc
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    t = np.where(cc <= 0, 0.0, t)
    return np.where((disc >= 0) & (t >= 0), t, np.inf)


def _ray_segment_t(ox, oy, dx, dy, x0, y0, x1, y1):
    """First hit t >= 0 of rays against segments (broadcasting); inf where missed."""
    ex, ey = x1 - x0, y1 - y0
    denom = dx * ey - dy * ex
    qx, qy = x0 - ox, y0 - oy
    ok = np.abs(denom) > 1e-15
    dn = np.where(ok, denom, 1.0)
    t = (qx * ey - qy * ex) / dn
    u = (qx * dy - qy * dx) / dn
    return np.where(ok & (t >= 0) & (u >= 0) & (u <= 1), t, np.inf)


def cast_fans(world: World, x, y, angles_world, max_range_m: float, *, include_border: bool = True) -> np.ndarray:
    """First-hit distances for N fans at once, culling rocks out of reach with a KD-tree.

    x, y: (N,); angles_world: (N, B); returns (N, B), ``max_range_m`` where nothing
    is hit, 0 for a rover inside a rock. Same result as :func:`cast_rays`, but the
    cost grows with the rocks within reach of each rover rather than all rocks.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    a = np.asarray(angles_world, dtype=float)
    N, B = a.shape
    dx, dy = np.cos(a), np.sin(a)
    best = np.full((N, B), float(max_range_m))
    pts = np.stack([x, y], axis=1)
    if len(world.circles):
        c = world.circles
        tree = cKDTree(c[:, :2])
        lists = tree.query_ball_point(pts, max_range_m + float(c[:, 2].max()))
        ri = np.repeat(np.arange(N), [len(v) for v in lists])
        if ri.size:
            cj = np.concatenate([np.asarray(v, dtype=np.intp) for v in lists])
            t = _ray_circle_t(x[ri, None], y[ri, None], dx[ri], dy[ri], c[cj, 0, None], c[cj, 1, None],
                              c[cj, 2, None])
            np.minimum.at(best, ri, t)
    e = world.edges
    if len(e):
        mid = 0.5 * (e[:, :2] + e[:, 2:])
        half = 0.5 * np.hypot(e[:, 2] - e[:, 0], e[:, 3] - e[:, 1])
        lists = cKDTree(mid).query_ball_point(pts, max_range_m + float(half.max()))
        ri = np.repeat(np.arange(N), [len(v) for v in lists])
        if ri.size:
            ej = np.concatenate([np.asarray(v, dtype=np.intp) for v in lists])
            t = _ray_segment_t(x[ri, None], y[ri, None], dx[ri], dy[ri], *(e[ej, k, None] for k in range(4)))
            np.minimum.at(best, ri, t)
    if include_border:
        for b in _border_edges(world.size):
            best = np.minimum(best, _ray_segment_t(x[:, None], y[:, None], dx, dy, *b))
    if len(world.polygons):
        best[signed_distance(world, x, y) <= 0] = 0.0
    return np.minimum(best, max_range_m)


def fan_scan(world: World, fan: DistanceFan, x, y, theta, rng: np.random.Generator | None = None,
             *, include_border: bool = True) -> np.ndarray:
    """One scan of every rover's fan. x, y, theta: (N,). Returns ranges (N, B) metres.

    Noise (Gaussian on real returns, outliers on any beam) needs ``rng``;
    with ``noise_std_m == outlier_prob == 0`` the result is exact and rng may be None.
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    theta = np.asarray(theta, dtype=float).ravel()
    if not (x.shape == y.shape == theta.shape):
        raise ValueError(f"fan_scan: x {x.shape}, y {y.shape}, theta {theta.shape} must match")
    N, B = x.size, fan.beam_count
    a = theta[:, None] + fan.beam_angles_rad[None, :]
    r = cast_fans(world, x, y, a, fan.max_range_m, include_border=include_border).reshape(N, B)
    noisy = fan.noise_std_m > 0 or fan.outlier_prob > 0
    if noisy:
        if rng is None:
            raise ValueError("fan_scan: a noisy fan needs a numpy Generator (rng)")
        ret = r < fan.max_range_m
        if fan.noise_std_m > 0:
            r = np.where(ret, r + rng.normal(0.0, fan.noise_std_m, r.shape), r)
        if fan.outlier_prob > 0:
            out = rng.uniform(size=r.shape) < fan.outlier_prob
            r = np.where(out, rng.uniform(0.0, fan.max_range_m, r.shape), r)
    return np.clip(r, fan.min_range_m, fan.max_range_m)


@dataclass(frozen=True)
class MineDetector:
    """A short-range mine detector: radius_m (m); optional Gaussian position noise (m)."""

    radius_m: float = 1.5
    position_noise_std_m: float = 0.0

    def __post_init__(self) -> None:
        if not self.radius_m > 0 or self.position_noise_std_m < 0:
            raise ValueError("MineDetector: radius_m must be > 0 and position_noise_std_m >= 0")


@dataclass(frozen=True, eq=False)
class MineDetections:
    """All (rover, mine) detections of one step, K rows: rover (K,) int, mine (K,) int
    (index into ``world.mines``), forward_m (K,), right_m (K,) in the rover body frame."""

    rover: np.ndarray
    mine: np.ndarray
    forward_m: np.ndarray
    right_m: np.ndarray


def detect_mines(world: World, det: MineDetector, x, y, theta, rng: np.random.Generator | None = None,
                 *, chunk: int = 4096) -> MineDetections:
    """Mines within ``det.radius_m`` of each rover (N,), in body frame (forward, right)."""
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    theta = np.asarray(theta, dtype=float).ravel()
    if not (x.shape == y.shape == theta.shape):
        raise ValueError("detect_mines: x, y, theta must have the same shape")
    mines = world.mines
    rov, mi = [], []
    if len(mines):
        for s in range(0, x.size, chunk):
            d = np.hypot(x[s:s + chunk, None] - mines[:, 0], y[s:s + chunk, None] - mines[:, 1])
            r_i, m_i = np.nonzero(d <= det.radius_m)
            rov.append(r_i + s)
            mi.append(m_i)
    rover = np.concatenate(rov) if rov else np.zeros(0, dtype=np.intp)
    mine = np.concatenate(mi) if mi else np.zeros(0, dtype=np.intp)
    ddx = mines[mine, 0] - x[rover] if len(mine) else np.zeros(0)
    ddy = mines[mine, 1] - y[rover] if len(mine) else np.zeros(0)
    c, s_ = np.cos(theta[rover]), np.sin(theta[rover])
    fwd = ddx * c + ddy * s_
    right = ddx * s_ - ddy * c
    if det.position_noise_std_m > 0 and len(mine):
        if rng is None:
            raise ValueError("detect_mines: position noise needs a numpy Generator (rng)")
        fwd = fwd + rng.normal(0, det.position_noise_std_m, fwd.shape)
        right = right + rng.normal(0, det.position_noise_std_m, right.shape)
    return MineDetections(rover=rover, mine=mine, forward_m=fwd, right_m=right)


def nearest_mine_reports(dets: MineDetections, n_rovers: int):
    """One MINE_DETECTOR-shaped report per rover: (detected (N,) uint8, forward_m (N,), right_m (N,)).

    The nearest detected mine per rover; forward/right are NaN where detected == 0.
    """
    detected = np.zeros(n_rovers, dtype=np.uint8)
    fwd = np.full(n_rovers, np.nan)
    right = np.full(n_rovers, np.nan)
    if len(dets.rover):
        d2 = dets.forward_m ** 2 + dets.right_m ** 2
        order = np.lexsort((d2, dets.rover))            # by rover, then nearest first
        r_sorted = dets.rover[order]
        first = order[np.r_[True, r_sorted[1:] != r_sorted[:-1]]]
        detected[dets.rover[first]] = 1
        fwd[dets.rover[first]] = dets.forward_m[first]
        right[dets.rover[first]] = dets.right_m[first]
    return detected, fwd, right
