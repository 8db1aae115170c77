"""Unicycle kinematics (paper eq. 1 and 6) for N rovers at once.

    x' = v cos(theta),  y' = v sin(theta),  theta' = omega

Integrated exactly over a step for constant (v, omega): the rover moves on a
circle arc of radius v/omega (a straight segment when omega == 0). All
functions take arrays of shape (N,) and return new arrays; nothing here reads
the clock or keeps state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocols.frames import wrap_angle  # the one implementation, shared with gcs

_OMEGA_EPS = 1e-9


@dataclass(frozen=True)
class VehicleLimits:
    """What the vehicle can physically do (the rover's side of the limits).

    Units follow the scenario's world units: speed in units/s, turn rate in
    rad/s, acceleration in units/s^2.
    """

    min_speed: float = 0.0
    max_speed: float = 10.0
    max_turn_rate: float = 0.5
    max_accel: float = 2.0

    def __post_init__(self) -> None:
        if not (self.max_speed >= self.min_speed):
            raise ValueError(f"max_speed {self.max_speed} < min_speed {self.min_speed}")
        if self.max_turn_rate <= 0 or self.max_accel <= 0:
            raise ValueError("max_turn_rate and max_accel must be > 0")


def limit_command(v_cmd, omega_cmd, v_prev, limits: VehicleLimits, dt_s: float):
    """Apply speed, acceleration and turn-rate limits; returns (v, omega)."""
    v_cmd = np.asarray(v_cmd, dtype=float)
    dv_max = limits.max_accel * dt_s
    # np.minimum(np.maximum(x, lo), hi) is np.clip(x, lo, hi) (its definition), at half its cost per call
    v = np.minimum(np.maximum(v_cmd, np.asarray(v_prev) - dv_max), np.asarray(v_prev) + dv_max)
    v = np.minimum(np.maximum(v, limits.min_speed), limits.max_speed)
    omega = np.minimum(np.maximum(np.asarray(omega_cmd, dtype=float), -limits.max_turn_rate), limits.max_turn_rate)
    return v, omega


def unicycle_step(x, y, theta, v, omega, dt_s: float):
    """Exact integration of eq. 1 over dt_s for constant (v, omega).

    Returns new (x, y, theta) arrays; theta is wrapped to (-pi, pi].
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    theta = np.asarray(theta, dtype=float)
    v = np.asarray(v, dtype=float)
    omega = np.asarray(omega, dtype=float)
    dth = omega * dt_s
    th1 = theta + dth
    straight = np.abs(omega) < _OMEGA_EPS
    any_straight = bool(straight.any())
    # Arc: radius v/omega ((-v)/w == -(v/w) and y + (-d) == y - d exactly: one division for both).
    q = v / (np.where(straight, 1.0, omega) if any_straight else omega)
    dx_arc = q * (np.sin(th1) - np.sin(theta))
    dy_arc = q * (np.cos(th1) - np.cos(theta))
    if not any_straight:  # no rover on a straight step: the arc everywhere (the same values as below)
        return x + dx_arc, y - dy_arc, wrap_angle(th1)
    # Straight: first-order (exact for omega == 0); near-straight: the midpoint heading (error O(omega^2 dt^3)).
    mid = theta + 0.5 * dth
    dx_str = v * dt_s * np.cos(mid)
    dy_str = v * dt_s * np.sin(mid)
    nx = x + np.where(straight, dx_str, dx_arc)
    ny = y + np.where(straight, dy_str, -dy_arc)
    return nx, ny, wrap_angle(th1)


def dynamics(t_s: float, state, u, params: VehicleLimits | None = None):
    """Continuous-time right-hand side f(t, x, u) (python-control style).

    state: (N, 3) [x, y, theta]; u: (N, 2) [v, omega]. Returns d(state)/dt.
    Used by tests as the analytic reference for unicycle_step.
    """
    state = np.asarray(state, dtype=float)
    u = np.asarray(u, dtype=float)
    th = state[:, 2]
    return np.stack([u[:, 0] * np.cos(th), u[:, 0] * np.sin(th), u[:, 1]], axis=1)
