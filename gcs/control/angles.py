"""Angle helpers and the body-frame transform of eq. 8 (pure, vectorised)."""

from __future__ import annotations

import numpy as np


def wrap_angle(a):
    """Wrap to (-pi, pi]."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)


def to_body(dx, dy, theta):
    """World offset (dx, dy) expressed in a body frame with heading theta (eq. 8 without D)."""
    c, s = np.cos(theta), np.sin(theta)
    return dx * c + dy * s, -dx * s + dy * c


def from_body(bx, by, theta):
    """Inverse of :func:`to_body`."""
    c, s = np.cos(theta), np.sin(theta)
    return bx * c - by * s, bx * s + by * c
