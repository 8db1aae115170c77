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
