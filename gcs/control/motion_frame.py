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

which is eq. 8 exactly on a straight path (dth = 0), mirror-symmetric (dth flips sign under the mirror with
Ey2), and consistent with the heading error theta_e2, which is already taken against the slot's direction of
motion (th_ref = theta_1 + dth). Off by default (``Formation.motion_frame`` False: eq. 8 as printed).
"""

from __future__ import annotations

import numpy as np


def motion_errors(ex, ey, dth):
    """(Ex, Ey) of eq. 8 turned into the frame of the slot's direction of motion (dth from the leader's heading)."""
    c, s = np.cos(dth), np.sin(dth)
    return ex * c + ey * s, -ex * s + ey * c
