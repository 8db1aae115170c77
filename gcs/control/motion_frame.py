"""The follower's errors in its slot's own direction of motion (pure, vectorised).

Eq. 8 reads a follower's error in the leader's body frame: Ex2 along the leader's heading, Ey2 across it.
Table II's rules are written for a follower that moves roughly the way the leader does: "behind -> faster",
"right -> steer left". On an arc a slot (Dx, Dy) moves at an angle dth = atan2(omega Dx, v - omega Dy) to the
leader's heading (gcs.control.follower.feed_forward); for a far slot of a wide formation on a tight arc that
angle is large (a slot 1200 units behind on an arc of radius 1000 moves at 50 degrees; a slot beyond the arc's
centre moves backwards), so "ahead of the slot along the leader's heading" is partly "beside it along its own
motion": the speed channel then corrects a lateral error and the steering channel an along-track one.

With the motion frame the same error vector is read along and across the slot's velocity:

    Ex_m =  Ex2 cos(dth) + Ey2 sin(dth),   Ey_m = -Ex2 sin(dth) + Ey2 cos(dth)

with dth taken at the path's turn rate omega = v_1 kappa (:func:`path_motion_offset`), not the leader's commanded
one: the leader's transients (its start turn, a lagging plant's weave) do not shake the frame, and on a straight
path the errors are eq. 8's exactly, whatever the leader does. Mirror-symmetric (dth flips sign under the mirror
with Ey2); the heading error theta_e2 is already taken against the slot's direction of motion. On in every scenario file that does not say otherwise (``[scenario]
motion_frame``, default true) and in the generated grid / held-out cases (gcs.tuning.cases.MOTION_FRAME);
``motion_frame = false``: eq. 8 as printed. The paper's run is a straight line, where the two are the same bit
for bit, so ``gcs simulate --gains paper50`` still reproduces it to the digit. ``Formation.motion_frame`` itself
defaults to False (the core law as printed for code that builds a Formation directly).
Measured (docs/generalisation.md, "Errors in the slot's direction of motion"): s_curve with fleet 10.94 / 1.01 ->
1.08 / 0.61 % of slot, grid 173 -> 180 / 189 cases under 2 %, held-out 20 -> 24 / 32.
"""

from __future__ import annotations

import numpy as np


def motion_errors(ex, ey, dth):
    """(Ex, Ey) of eq. 8 turned into the frame of the slot's direction of motion (dth from the leader's heading)."""
    c, s = np.cos(dth), np.sin(dth)
    return ex * c + ey * s, -ex * s + ey * c


def path_motion_offset(v1, ref_curvature, dx, dy):
    """dth of each slot (dx, dy) ((1 or B, F)) of a leader at speed v1 (B, 1) moving along its path's curvature
    ``ref_curvature`` ((B,) or None: a straight path, dth = 0): atan2(omega Dx, v1 - omega Dy), omega = v1 kappa.
    The path's turn rate, not the leader's commanded one: the leader's transients (its start turn, a lagging
    plant's weave) do not shake the frame, and on a straight path the errors are eq. 8's exactly."""
    if ref_curvature is None:
        return None
    w = v1 * np.reshape(np.asarray(ref_curvature, dtype=float), (-1, 1))
    if np.ndim(dx) == 2 and np.shape(dx)[0] == np.shape(w)[0] and np.shape(dx)[1] > 1:
        w_full = np.empty(np.shape(dx))  # w as (B, F): same-shape products, the same values (gcs.control.follower_columns)
        np.copyto(w_full, w)
        w = w_full
    return np.arctan2(w * dx, v1 - w * dy)
