"""Angle helpers and the body-frame transform of eq. 8 (pure, vectorised)."""

from __future__ import annotations

import numpy as np

from protocols.frames import wrap_angle  # the one implementation, shared with sim

__all__ = ["from_body", "to_body", "wrap_angle"]


def to_body(dx, dy, theta):
    """World offset (dx, dy) expressed in a body frame with heading theta (eq. 8 without D)."""
    c, s = np.cos(theta), np.sin(theta)
    return dx * c + dy * s, -dx * s + dy * c


def from_body(bx, by, theta):
    """Inverse of :func:`to_body`."""
    c, s = np.cos(theta), np.sin(theta)
    return bx * c - by * s, bx * s + by * c
