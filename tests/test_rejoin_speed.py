"""The follower's rejoin closes on its slot at the vehicle's spare speed, not at v_d (issue 13).

At v_d = 2.2 a follower left 700 units out by the leader's first turn closed at ~2.2 units/s and never
rejoined within a 200 s grid case (docs/generalisation.md, "Why fuzzy lost"). Pure, no simulation.
"""

import math

import numpy as np
import pytest

from gcs.control.follower import FollowerState, RejoinParams, follower_step
from gcs.control.formation import Formation, FuzzyFormationController
from gcs.control.gains import DEFAULT_GAINS
from gcs.tuning.cases import VEHICLE

V_D = 2.2
OUT = 700.0  # units to the right of the slot (the slot is at Dy = 0, Dx = -400)


def _step(rejoin, heading_rad):
    z = lambda v: np.array([[v]], dtype=float)  # noqa: E731
    pose = (z(-400.0), z(-OUT), z(heading_rad))
    state = FollowerState.initial((1, 1))
    zero = lambda *xs: [np.zeros_like(xs[0]), np.zeros_like(xs[0])]  # noqa: E731  (the fuzzy law is not used)
    v2, _, _, st = follower_step((z(0.0), z(0.0), z(0.0)), (z(V_D), z(0.0)), pose, (z(-400.0), z(0.0)), state,
                                 DEFAULT_GAINS, zero, V_D, rejoin)
    assert bool(st.rejoining[0, 0])
    return float(v2[0, 0])


def test_far_follower_closes_at_the_spare_speed():
    vmax = VEHICLE.max_speed
    closing = math.sqrt(vmax ** 2 - V_D ** 2)  # slot velocity (V_D, 0) + closing (0, c): |.| = max speed
    fast = RejoinParams(radius_out=150.0, radius_in=100.0, max_speed=vmax)
    assert _step(fast, math.atan2(closing, V_D)) == pytest.approx(vmax, rel=1e-9)


def test_without_max_speed_it_closes_at_v_d_as_before():
    old = RejoinParams(radius_out=150.0, radius_in=100.0)
    # the old target velocity (V_D, V_D): speed V_D * sqrt(2), far below what the vehicle can do
    assert _step(old, math.atan2(V_D, V_D)) == pytest.approx(V_D * math.sqrt(2.0), rel=1e-9)


def test_the_controller_fills_max_speed_from_its_actuator():
    f = Formation(np.array([0.0, -400.0]), np.array([0.0, 0.0]), V_D, VEHICLE)
    ctl = FuzzyFormationController(f, DEFAULT_GAINS, surface=True)
    assert ctl.rejoin.max_speed == VEHICLE.max_speed
    ctl.rejoin = RejoinParams(max_speed=4.0)  # an explicit one wins
    assert ctl.rejoin.max_speed == 4.0


def test_exploration_keeps_closing_at_v_d():
    f = Formation(np.array([0.0, -400.0]), np.array([0.0, 0.0]), V_D, VEHICLE)
    ctl = FuzzyFormationController(f, DEFAULT_GAINS, surface=True, rejoin=RejoinParams(spare_speed=False))
    assert ctl.rejoin.max_speed is None
