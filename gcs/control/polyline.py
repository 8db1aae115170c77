"""Polyline geometry for path following: arc length, points, headings, projection, turns.

Pure and vectorised over query points; no I/O.  A path is a :class:`Polyline` through K >= 2
vertices, parameterised by the arc length ``s`` (m) from its first vertex.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Polyline", "PolylineStack", "splice", "project_each", "points_at"]


class Polyline:
    """A path through K >= 2 vertices; arc length s from the first vertex (vectorised point())."""

    def __init__(self, pts) -> None:
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        keep = np.r_[True, np.hypot(*np.diff(p, axis=0).T) > 1e-9]
        p = p[keep]
        if len(p) < 2:
            raise ValueError("Polyline needs >= 2 distinct vertices")
        self.pts = p
        seg = np.diff(p, axis=0)
        self.seg_len = np.hypot(seg[:, 0], seg[:, 1])
        self.seg_dir = seg / self.seg_len[:, None]
        self.s_at = np.r_[0.0, np.cumsum(self.seg_len)]
        self.length = float(self.s_at[-1])

    def _segment(self, s):
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        k = np.clip(np.searchsorted(self.s_at, s, side="right") - 1, 0, len(self.seg_len) - 1)
        return s, k

    def point(self, s):
        """(x, y) at arc length s (clipped to [0, length]), vectorised."""
        s, k = self._segment(s)
        t = s - self.s_at[k]
        return self.pts[k, 0] + t * self.seg_dir[k, 0], self.pts[k, 1] + t * self.seg_dir[k, 1]

    def heading(self, s):
        """Direction (rad) of the segment at arc length s (vectorised)."""
        _, k = self._segment(s)
        return np.arctan2(self.seg_dir[k, 1], self.seg_dir[k, 0])

    def turn_within(self, s, behind_m: float, ahead_m: float, step_m: float = 2.0) -> float:
        """Largest heading change (rad) of the path within [s - behind_m, s + ahead_m] relative to its
        heading at s."""
        q = s + np.arange(-behind_m, ahead_m + 1e-9, step_m)
        d = np.angle(np.exp(1j * (self.heading(q) - self.heading(s))))
        return float(np.max(np.abs(d)))

    def project_window(self, x, y, s_lo, s_hi):
        """Closest path point with arc length in [s_lo, s_hi] (per point): returns (s, distance)."""
        x = np.asarray(x, dtype=float)[:, None]
        y = np.asarray(y, dtype=float)[:, None]
        a = self.pts[None, :-1]
        t = (x - a[..., 0]) * self.seg_dir[:, 0] + (y - a[..., 1]) * self.seg_dir[:, 1]
        s = self.s_at[None, :-1] + np.clip(t, 0.0, self.seg_len)
        s = np.clip(s, np.asarray(s_lo)[:, None], np.asarray(s_hi)[:, None])
        px, py = self.point(s)
        d = np.hypot(px - x, py - y)
        k = np.argmin(d, axis=1)
        i = np.arange(len(k))
        return s[i, k], d[i, k]

    def distance(self, x, y):
        """Distance from points (N,) to the whole path."""
        n = np.size(x)
        return self.project_window(np.ravel(x), np.ravel(y), np.zeros(n), np.full(n, self.length))[1]


def splice(waypoints, path: Polyline, s_rejoin: float) -> Polyline:
    """The path that follows ``waypoints`` (W, 2), then the vertices of ``path`` beyond arc length
    ``s_rejoin`` (where the waypoints rejoin it)."""
    wps = np.asarray(waypoints, dtype=float)
    tail = path.pts[path.s_at > s_rejoin + 1e-9]
    return Polyline(np.vstack([wps, tail]) if len(tail) else wps)


class PolylineStack:
    """B polylines padded to one vertex count, one query point per polyline, answered at once.

    The arithmetic is :class:`Polyline`'s, element by element (the same floats as calling each
    path's method in a loop); padded segments never win a projection. ``paths`` keeps the source
    objects so a caller can tell when one was replaced (:meth:`holds`).
    """

    def __init__(self, paths) -> None:
        self.paths = tuple(paths)
        B, K = len(self.paths), max(len(p.pts) for p in self.paths)
        self.pts = np.zeros((B, K, 2))
        self.seg_dir = np.zeros((B, K - 1, 2))
        self.seg_len = np.zeros((B, K - 1))
        self.s_at = np.full((B, K), np.inf)       # +inf padding: never counted by the segment search
        self.valid = np.zeros((B, K - 1), dtype=bool)
        for b, p in enumerate(self.paths):
            n = len(p.pts)
            self.pts[b, :n], self.seg_dir[b, :n - 1], self.seg_len[b, :n - 1] = p.pts, p.seg_dir, p.seg_len
            self.s_at[b, :n], self.valid[b, :n - 1] = p.s_at, True
        self.nseg = np.array([len(p.seg_len) for p in self.paths])
        self.length = np.array([p.length for p in self.paths])

    def holds(self, paths) -> bool:
        """True while ``paths`` are (identically) the polylines this stack was built from."""
        return len(paths) == len(self.paths) and all(p is q for p, q in zip(paths, self.paths))

    def point(self, s):
        """(x, y) of polyline b at arc length s[b, ...] (clipped to [0, length[b]]); s: (B,) or (B, M)."""
        s = np.asarray(s, dtype=float)
        col = s.ndim == 1
        s2 = s[:, None] if col else s
        s2 = np.clip(s2, 0.0, self.length[:, None])
        k = np.count_nonzero(self.s_at[:, None, :] <= s2[:, :, None], axis=2) - 1    # searchsorted 'right' - 1
        k = np.clip(k, 0, (self.nseg - 1)[:, None])
        t = s2 - np.take_along_axis(self.s_at, k, axis=1)
        p0x, p0y = np.take_along_axis(self.pts[..., 0], k, axis=1), np.take_along_axis(self.pts[..., 1], k, axis=1)
        ux, uy = np.take_along_axis(self.seg_dir[..., 0], k, axis=1), np.take_along_axis(self.seg_dir[..., 1], k, axis=1)
        px, py = p0x + t * ux, p0y + t * uy
        return (px[:, 0], py[:, 0]) if col else (px, py)

    def project_window(self, x, y, s_lo, s_hi):
        """Per polyline b: the closest point to (x[b], y[b]) with arc length in [s_lo[b], s_hi[b]]:
        (s (B,), distance (B,)), as ``paths[b].project_window`` of that one point."""
        x = np.asarray(x, dtype=float)[:, None]
        y = np.asarray(y, dtype=float)[:, None]
        t = (x - self.pts[:, :-1, 0]) * self.seg_dir[..., 0] + (y - self.pts[:, :-1, 1]) * self.seg_dir[..., 1]
        s = self.s_at[:, :-1] + np.clip(t, 0.0, self.seg_len)
        s = np.where(self.valid, s, 0.0)
        s = np.clip(s, np.asarray(s_lo, dtype=float)[:, None], np.asarray(s_hi, dtype=float)[:, None])
        px, py = self.point(s)
        d = np.where(self.valid, np.hypot(px - x, py - y), np.inf)
        k = np.argmin(d, axis=1)
        i = np.arange(len(k))
        return s[i, k], d[i, k]

    def distance(self, x, y):
        """Distance from point (x[b], y[b]) to the whole polyline b, (B,)."""
        return self.project_window(x, y, np.zeros(len(self.paths)), self.length)[1]


def project_each(paths, x, y, s_lo, s_hi):
    """Per formation b: the closest point of paths[b] to (x[b], y[b]) with arc length in
    [s_lo[b], s_hi[b]]. Returns (s (B,), distance (B,)). ``paths``: a list of :class:`Polyline` or
    a :class:`PolylineStack` of them (reuse one across calls: building it is the loop over paths)."""
    stack = paths if isinstance(paths, PolylineStack) else PolylineStack(paths)
    return stack.project_window(x, y, s_lo, s_hi)


def points_at(paths, s):
    """Per formation b: the point of paths[b] at arc length s[b]. Returns (x (B,), y (B,)); ``paths``
    as for :func:`project_each`."""
    stack = paths if isinstance(paths, PolylineStack) else PolylineStack(paths)
    return stack.point(np.asarray(s, dtype=float).reshape(-1))


def project_each_loop(paths, x, y, s_lo, s_hi):
    """Reference for :func:`project_each`: one :meth:`Polyline.project_window` call per formation."""
    s = np.empty(len(paths))
    d = np.empty(len(paths))
    for b, p in enumerate(paths):
        s[b], d[b] = (a[0] for a in p.project_window(x[b:b + 1], y[b:b + 1], s_lo[b:b + 1], s_hi[b:b + 1]))
    return s, d


def points_at_loop(paths, s):
    """Reference for :func:`points_at`: one :meth:`Polyline.point` call per formation."""
    ref = np.array([p.point(si) for p, si in zip(paths, s)])
    return ref[:, 0], ref[:, 1]
