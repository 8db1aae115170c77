"""Fuzzy leader controller, paper eq. 2-5 (pure, vectorised over rovers).

A reference point (x_d1, y_d1) moves along the desired path at v_d (the
caller advances it: see gcs.control.formation). Errors (eq. 2):

    x_e1 = x_d1 - x_1,  y_e1 = y_d1 - y_1
    theta_d1 = atan2(y_e1, x_e1)

Eq. 3 writes theta_d1 = arcsin(y_e1 / sqrt(x_e1^2 + y_e1^2)); arcsin only
returns angles in [-pi/2, pi/2], so a reference point behind the robot
(x_e1 < 0) would give the mirror heading. atan2 keeps the quadrant.

    theta_e1(k)  = wrap(theta_d1(k) - theta_1(k))        in (-pi, pi]
    dtheta_e1(k) = wrap(theta_e1(k) - theta_e1(k-1))     per control step (eq. 4)
    u_1          = Fuzzy(K_e*theta_e1, K_de*dtheta_e1)   (eq. 5, Table I)
    delta_1      = K_delta*u_1 + K_ddelta*(u_1(k) - u_1(k-1))

On the first step the change of error is taken as 0.

Curved paths (not in the paper, which only runs straight lines): with path
curvature kappa at the reference point, two terms are added so that a leader
on the path has zero error: the chord from the robot to a reference point
L_d ahead on a circle leans asin(kappa*L_d/2) inside the tangent, so that
angle is subtracted from theta_d1; and the steering feed-forward
atan(wheelbase*kappa) is added to delta_1. Both are 0 on a straight path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .angles import wrap_angle
from .fuzzy import MamdaniEngine


#: The fuzzy surface's inputs and output, in the order :func:`leader_step` passes them.
LEADER_INPUTS = ("angle_error", "change_of_error")
LEADER_OUTPUTS = ("actuator_angle",)


@dataclass(frozen=True)
class LeaderState:
    prev_error: np.ndarray
    prev_u: np.ndarray
    started: bool  # False before the first step (all formations of a batch start together)

    @classmethod
    def initial(cls, shape) -> "LeaderState":
        return cls(np.zeros(shape), np.zeros(shape), False)


def heading_error(x, y, theta, ref_x, ref_y, ref_curvature=None):
    """Eq. 2-3 (with the curved-path lean); ``ref_curvature`` None means a straight path
    (zeros give the same result, with a few more operations)."""
    ex, ey = np.asarray(ref_x) - x, np.asarray(ref_y) - y
    theta_d = np.arctan2(ey, ex)
    if ref_curvature is not None:
        theta_d = theta_d - np.arcsin(np.minimum(np.maximum(ref_curvature * np.hypot(ex, ey) / 2.0, -1.0), 1.0))
    return wrap_angle(theta_d - theta)


def leader_step(x, y, theta, ref_x, ref_y, state: LeaderState, gains, fuzzy, ref_curvature=None,
                wheelbase: float = 1.0):
    """Returns (delta_1 [rad], new_state).

    ``fuzzy(angle_error, change_of_error) -> [u]``: the Table I surface on arrays
    of the poses' shape (a SurfaceTable's interpolate, or the exact engine through
    gcs.control.formation.fuzzy_function). ``gains``: floats or (B, 1) columns;
    ``ref_curvature`` None (straight path) or broadcastable to the poses."""
    e = heading_error(x, y, theta, ref_x, ref_y, ref_curvature)
    if state.started:
        de = wrap_angle(e - state.prev_error)
        (u,) = fuzzy(gains.K_e * e, gains.K_de * de)
        delta = gains.K_delta * u + gains.K_ddelta * (u - state.prev_u)
    else:  # first step: no change of error yet
        (u,) = fuzzy(gains.K_e * e, gains.K_de * np.zeros_like(e))
        delta = gains.K_delta * u
    if ref_curvature is not None:
        delta = delta + np.arctan(wheelbase * np.asarray(ref_curvature))
    return delta, LeaderState(e, u, True)
