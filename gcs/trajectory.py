"""Recorded fleet trajectories (in-process simulation or received telemetry)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    t: np.ndarray  # (T,)
    x: np.ndarray  # (T, B, R)
    y: np.ndarray
    th: np.ndarray
    v: np.ndarray  # commanded speed applied over [t, t+dt)
    w: np.ndarray
    ref_x: np.ndarray  # (T, B)
    ref_y: np.ndarray
    names: tuple[str, ...]
