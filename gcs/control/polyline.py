"""Polyline geometry for path following: arc length, points, headings, projection, turns.

Pure and vectorised over query points; no I/O.  A path is a :class:`Polyline` through K >= 2
vertices, parameterised by the arc length ``s`` (m) from its first vertex.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Polyline", "splice", "project_each", "points_at"]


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


def project_each(paths, x, y, s_lo, s_hi):
    """Per formation b: the closest point of paths[b] to (x[b], y[b]) with arc length in
    [s_lo[b], s_hi[b]]. Returns (s (B,), distance (B,))."""
    s = np.empty(len(paths))
    d = np.empty(len(paths))
    for b, p in enumerate(paths):
        s[b], d[b] = (a[0] for a in p.project_window(x[b:b + 1], y[b:b + 1], s_lo[b:b + 1], s_hi[b:b + 1]))
    return s, d


def points_at(paths, s):
    """Per formation b: the point of paths[b] at arc length s[b]. Returns (x (B,), y (B,))."""
    ref = np.array([p.point(si) for p, si in zip(paths, s)])
    return ref[:, 0], ref[:, 1]
