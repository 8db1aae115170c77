"""Actuator model and command limits: how delta drives the rover.

The controllers output an actuator (steering) angle delta [rad] and a forward
speed v [units/s]. The rover is commanded with speed + turn rate (what MAVLink
SET_POSITION_TARGET_LOCAL_NED carries as vx and yaw_rate), using the bicycle
relation

    omega = v * tan(delta) / wheelbase

with delta clipped to +-max_steer_rad. Limits are then applied in this order:
speed to [min_speed, max_speed], speed change to +-max_accel*dt per step,
turn rate to +-max_turn_rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ActuatorModel:
    wheelbase: float = 2.0  # units
    max_steer_rad: float = 0.6
    min_speed: float = 0.0  # units/s
    max_speed: float = 10.0  # units/s
    max_turn_rate: float = 0.5  # rad/s
    max_accel: float = 2.0  # units/s^2

    def __post_init__(self):
        for k in ("wheelbase", "max_steer_rad", "max_turn_rate", "max_accel"):
            if not getattr(self, k) > 0:
                raise ValueError(f"actuator {k} must be > 0, got {getattr(self, k)}")
        if self.max_speed < self.min_speed:
            raise ValueError("actuator max_speed < min_speed")

    # np.minimum(np.maximum(x, lo), hi) is np.clip(x, lo, hi) (lo <= hi), at half its cost per call:
    # these run every control step of every formation (the GA's inner loop).

    def turn_rate(self, v, delta):
        d = np.minimum(np.maximum(delta, -self.max_steer_rad), self.max_steer_rad)
        return np.asarray(v) * np.tan(d) / self.wheelbase

    def limit(self, v_cmd, omega_cmd, v_prev, dt_s: float):
        """Clip (v, omega) to the limits; returns new arrays."""
        v = np.minimum(np.maximum(v_cmd, self.min_speed), self.max_speed)
        dv = self.max_accel * dt_s
        v_prev = np.asarray(v_prev)
        v = np.minimum(np.maximum(v, v_prev - dv), v_prev + dv)
        omega = np.minimum(np.maximum(omega_cmd, -self.max_turn_rate), self.max_turn_rate)
        return v, omega
