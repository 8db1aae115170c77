"""Desired paths: a straight line or a circle arc (pure geometry, vectorised)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LinePath:
    x0: float
    y0: float
    heading_rad: float

    def point(self, s):
        s = np.asarray(s, dtype=float)
        return self.x0 + s * math.cos(self.heading_rad), self.y0 + s * math.sin(self.heading_rad)

    def heading(self, s):
        return np.full(np.shape(s), self.heading_rad)

    def curvature(self, s):
        return np.zeros(np.shape(s))

    def project(self, x, y):
        """Arc length of the closest path point."""
        c, sn = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return (np.asarray(x) - self.x0) * c + (np.asarray(y) - self.y0) * sn

    def cross_track(self, x, y):
        """Signed distance to the path, > 0 to the left of the direction of travel."""
        c, sn = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return -(np.asarray(x) - self.x0) * sn + (np.asarray(y) - self.y0) * c


@dataclass(frozen=True)
class ArcPath:
    cx: float
    cy: float
    radius: float
    start_angle_rad: float
    ccw: bool = True

    @property
    def _dir(self) -> float:
        return 1.0 if self.ccw else -1.0

    def _phi(self, s):
        return self.start_angle_rad + self._dir * np.asarray(s, dtype=float) / self.radius

    def point(self, s):
        phi = self._phi(s)
        return self.cx + self.radius * np.cos(phi), self.cy + self.radius * np.sin(phi)

    def heading(self, s):
        return self._phi(s) + self._dir * math.pi / 2

    def curvature(self, s):
        return np.full(np.shape(s), self._dir / self.radius)

    def project(self, x, y):
        phi = np.arctan2(np.asarray(y) - self.cy, np.asarray(x) - self.cx)
        d = np.mod(self._dir * (phi - self.start_angle_rad), 2 * math.pi)
        return d * self.radius

    def cross_track(self, x, y):
        r = np.hypot(np.asarray(x) - self.cx, np.asarray(y) - self.cy)
        return self._dir * (self.radius - r)


# --------------------------------------------------------------------------- paths made of segments


class PathGeometryError(ValueError):
    """A path that cannot be built (a fillet that does not fit, a too short leg); names the corner."""


@dataclass(frozen=True, eq=False)
class SegmentPath:
    """A path made of line and arc segments joined with a continuous heading, parameterised by the
    arc length s from the start of its first segment (cumulative across segments).

    Segment i starts at (x0[i], y0[i]) with heading h0[i], has length length[i] and constant curvature
    kappa[i] (0: a line; > 0 turns left). Before s = 0 the first segment and beyond the end the last one
    extend (a line goes on straight, an arc goes on round its circle), as the one-segment
    :class:`LinePath` / :class:`ArcPath` do. Every lookup is vectorised over s (any shape)."""

    x0: np.ndarray
    y0: np.ndarray
    h0: np.ndarray
    seg_length: np.ndarray
    kappa: np.ndarray
    names: tuple[str, ...] = ()   # per segment, for messages ("segment 2 (arc r=300)", "corner 3")

    def __post_init__(self) -> None:
        s_at = np.r_[0.0, np.cumsum(self.seg_length)]
        object.__setattr__(self, "s_at", s_at)
        if not self.names:
            object.__setattr__(self, "names", tuple(_seg_name(i, k) for i, k in enumerate(self.kappa)))

    @classmethod
    def build(cls, start_xy, heading_rad: float, pieces, names=()) -> "SegmentPath":
        """From a start pose and pieces (length, curvature), each starting where the last ended."""
        x, y, h = float(start_xy[0]), float(start_xy[1]), float(heading_rad)
        rows = []
        for length, k in pieces:
            rows.append((x, y, h, float(length), float(k)))
            x, y = (float(v) for v in _advance(x, y, h, k, float(length)))
            h = h + k * length
        a = np.array(rows, dtype=float).reshape(-1, 5)
        return cls(a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy(), a[:, 3].copy(), a[:, 4].copy(), tuple(names))

    def __eq__(self, other) -> bool:
        return isinstance(other, SegmentPath) and all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in ("x0", "y0", "h0", "seg_length", "kappa"))

    __hash__ = None

    @property
    def length(self) -> float:
        return float(self.s_at[-1])

    def segment_index(self, s):
        """Index of the segment holding arc length s (the first / last beyond the ends)."""
        s = np.asarray(s, dtype=float)
        return np.clip(np.searchsorted(self.s_at, s, side="right") - 1, 0, len(self.seg_length) - 1)

    def _local(self, s):
        s = np.asarray(s, dtype=float)
        i = self.segment_index(s)
        return i, s - self.s_at[i]

    def point(self, s):
        i, t = self._local(s)
        return _advance(self.x0[i], self.y0[i], self.h0[i], self.kappa[i], t)

    def heading(self, s):
        i, t = self._local(s)
        return self.h0[i] + self.kappa[i] * t

    def curvature(self, s):
        i, _ = self._local(s)
        return self.kappa[i]

    def project(self, x, y):
        """Arc length of the closest path point (vectorised over points)."""
        return self._nearest(x, y)[0]

    def cross_track(self, x, y):
        """Signed distance to the closest path point, > 0 to the left of the direction of travel."""
        s = self._nearest(x, y)[0]
        px, py = self.point(s)
        h = self.heading(s)
        return -(np.asarray(x) - px) * np.sin(h) + (np.asarray(y) - py) * np.cos(h)

    def distance_to(self, x, y):
        """Distance from points to the closest path point (vectorised)."""
        return self._nearest(x, y)[1]

    def _nearest(self, x, y):
        """(s, distance) of the closest point, over every segment (clamped to it; the first and last
        segments extend beyond the ends)."""
        shape = np.shape(np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))[0])
        qx = np.ravel(np.broadcast_to(np.asarray(x, dtype=float), shape))[:, None]
        qy = np.ravel(np.broadcast_to(np.asarray(y, dtype=float), shape))[:, None]
        t = _local_param(self.x0, self.y0, self.h0, self.kappa, self.seg_length, qx, qy)
        lo = np.where(np.arange(len(self.seg_length)) == 0, -np.inf, 0.0)
        hi = np.where(np.arange(len(self.seg_length)) == len(self.seg_length) - 1, np.inf, self.seg_length)
        t = np.clip(t, lo, hi)
        px, py = _advance(self.x0, self.y0, self.h0, self.kappa, t)
        d = np.hypot(px - qx, py - qy)
        j = np.argmin(d, axis=1)
        r = np.arange(len(j))
        s = self.s_at[j] + t[r, j]
        return s.reshape(shape), d[r, j].reshape(shape)


def _seg_name(i: int, k: float) -> str:
    return f"segment {i + 1} (line)" if k == 0 else f"segment {i + 1} (arc r={1 / abs(k):g})"


def _advance(x0, y0, h0, k, t):
    """The point at distance t along a line (k = 0) or arc (curvature k) from pose (x0, y0, h0)."""
    k = np.asarray(k, dtype=float)
    t = np.asarray(t, dtype=float)
    small = np.abs(k * t) < 1e-9
    ks = np.where(k == 0, 1.0, k)
    h1 = h0 + k * t
    ax = np.where(small, t * np.cos(h0 + 0.5 * k * t), (np.sin(h1) - np.sin(h0)) / ks)
    ay = np.where(small, t * np.sin(h0 + 0.5 * k * t), -(np.cos(h1) - np.cos(h0)) / ks)
    return x0 + ax, y0 + ay


def _local_param(x0, y0, h0, k, length, qx, qy):
    """Per segment (columns), the local arc length of the point closest to each query (rows), not clamped
    for lines; for arcs the angle round the centre from the start, the nearer end where it falls outside."""
    c, sn = np.cos(h0), np.sin(h0)
    t_line = (qx - x0) * c + (qy - y0) * sn
    arc = k != 0
    if not arc.any():
        return t_line
    ks = np.where(arc, k, 1.0)
    cx, cy = x0 - sn / ks, y0 + c / ks
    a0 = np.arctan2(y0 - cy, x0 - cx)
    phi = np.arctan2(qy - cy, qx - cx)
    sign = np.sign(ks)
    d = np.mod(sign * (phi - a0), 2 * math.pi)        # [0, 2 pi) ahead of the start
    t_arc = d / np.abs(ks)
    over = t_arc > length                            # outside the arc: the nearer end (start = t 0 or -back)
    back = (2 * math.pi - d) / np.abs(ks)
    t_arc = np.where(over, np.where(back < t_arc - length, -back, t_arc), t_arc)
    return np.where(arc, t_arc, t_line)


def waypoint_path(points, radius, names_prefix: str = "corner") -> SegmentPath:
    """A polyline through ``points`` (K >= 2, (K, 2)) whose K - 2 corners are filleted with circle arcs of
    ``radius`` (a number, or one per corner): lines tangent to arcs, heading continuous. A fillet that does
    not fit its legs raises PathGeometryError naming the corner."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(p) < 2:
        raise PathGeometryError("a waypoint path needs >= 2 points")
    legs = np.diff(p, axis=0)
    leg_len = np.hypot(legs[:, 0], legs[:, 1])
    if np.any(leg_len < 1e-9):
        i = int(np.argmin(leg_len))
        raise PathGeometryError(f"waypoints {i + 1} and {i + 2} are the same point")
    r = np.broadcast_to(np.asarray(radius, dtype=float), (max(len(p) - 2, 0),))
    hd = np.arctan2(legs[:, 1], legs[:, 0])
    turn = np.angle(np.exp(1j * np.diff(hd)))           # signed turn at each inner waypoint
    if np.any(np.abs(turn) > math.radians(179.0)):
        i = int(np.argmax(np.abs(turn)))
        raise PathGeometryError(f"waypoint {i + 2}: the route turns back on itself ({math.degrees(turn[i]):.0f} deg)")
    tan_d = r * np.tan(np.abs(turn) / 2)                # distance from the corner to each tangent point
    used_in = np.r_[0.0, tan_d]                          # leg i loses used_in[i] at its start, used_out at its end
    used_out = np.r_[tan_d, 0.0]
    for i in range(len(legs)):
        if used_in[i] + used_out[i] > leg_len[i] + 1e-9:
            raise PathGeometryError(
                f"leg {i + 1} (waypoint {i + 1} -> {i + 2}, {leg_len[i]:.4g} units) is too short for its fillets "
                f"({used_in[i] + used_out[i]:.4g} units at radius {r[min(i, len(r) - 1)]:.4g}); lower the fillet "
                "radius or move the waypoints")
    pieces, names = [], []
    for i in range(len(legs)):
        straight = leg_len[i] - used_in[i] - used_out[i]
        if straight > 1e-9:
            pieces.append((straight, 0.0))
            names.append(f"leg {i + 1} (waypoint {i + 1} -> {i + 2})")
        if i < len(turn) and abs(turn[i]) > 1e-12:
            pieces.append((r[i] * abs(turn[i]), math.copysign(1.0 / r[i], turn[i])))
            names.append(f"{names_prefix} {i + 2} (arc r={r[i]:g})")
    return SegmentPath.build(p[0], hd[0], pieces, names)


def reference_curvature(path, s_ref, window_m: float, s_lead=None):
    """The curvature the leader controller's lean and feed-forward use for a reference point at s_ref
    (gcs.control.leader: the lean is asin(kappa * L / 2) for a chord of length L).

    On a one-segment path (a line or an arc) the path's curvature there: exact, unchanged. On a path made
    of segments the curvature of the circle tangent to the path at the leader's arc length ``s_lead``
    (default s_ref - window_m, where it is meant to be) and through the reference point:
    kappa = 2 sin(lean) / L, with lean the angle between the chord and the path's heading at s_lead.
    On an arc this is the arc's curvature; through a change of curvature it turns the lean as the chord
    does, instead of jumping when the reference crosses the joint ahead of the leader. Give ``s_lead``
    (the leader's projection) when the leader may lag its nominal place: the lean is then exact for a
    leader on the path."""
    if not isinstance(path, SegmentPath) or window_m <= 0:
        return path.curvature(s_ref)
    s_ref = np.asarray(s_ref, dtype=float)
    s_b = s_ref - window_m if s_lead is None else np.minimum(np.asarray(s_lead, dtype=float), s_ref - 1e-6)
    bx, by = path.point(s_b)
    ax, ay = path.point(s_ref)
    lean = np.angle(np.exp(1j * (np.arctan2(ay - by, ax - bx) - path.heading(s_b))))
    return 2.0 * np.sin(lean) / np.maximum(np.hypot(ax - bx, ay - by), 1e-9)


def leader_progress(path, x, y, s_ref, window_m: float):
    """The leader's arc length for :func:`reference_curvature`: its projection on the path, searched
    within [s_ref - 4 window_m, s_ref] (a path that comes back near itself cannot capture it)."""
    s = path.project(x, y)
    return np.clip(s, np.asarray(s_ref) - 4.0 * window_m, np.asarray(s_ref))
