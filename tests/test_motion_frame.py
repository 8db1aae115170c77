"""The follower's errors in its slot's direction of motion (gcs.control.motion_frame).

Pure checks (eq. 8 exactly on a straight path, a rotation that keeps the error's length, mirror symmetry of
the follower step) and one grid case (v7-v5.5-R1000ccw, at the planner's 3.81: its far slots, 1200 units behind
on an arc of radius 1000, move at up to 50 degrees to the leader's heading) that misses 2 % with eq. 8's errors
(5.4 %) and meets it in the motion frame. ~2 s.
"""

from dataclasses import replace

import numpy as np
import pytest

from gcs.control.follower import FollowerState, follower_step
from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import DEFAULT_GAINS, load_gains
from gcs.control.motion_frame import motion_errors
from gcs.data import DEFAULT_GAINS_NAME, gains_path
from gcs.lab.closedloop import run
from gcs.lab.fitness import Case, CaseSet, batch_scenario
from gcs.tuning import grid


def _col(*v):
    return np.array([v], dtype=float)


def test_motion_errors_turn_the_error_and_keep_its_length():
    rng = np.random.default_rng(5)
    ex, ey, dth = rng.normal(0, 50, 100), rng.normal(0, 50, 100), rng.uniform(-3, 3, 100)
    mx, my = motion_errors(ex, ey, dth)
    np.testing.assert_allclose(np.hypot(mx, my), np.hypot(ex, ey), rtol=1e-12)
    np.testing.assert_array_equal(motion_errors(ex, ey, 0.0 * dth), (ex, ey))
    np.testing.assert_allclose(motion_errors(1.0, 0.0, np.pi / 2), (0.0, -1.0), atol=1e-15)  # ahead of the leader = right of a slot moving left


def _step(mirror: bool, motion: bool, w1: float):
    s = -1.0 if mirror else 1.0
    fuzzy = lambda ex, ey, th: [0.1 * ey - 0.2 * th + 1e-3 * ex * ey, -0.05 * ex + 1e-3 * ey * ey]  # noqa: E731  (odd in Ey/theta for delta, even for v)
    pose = (_col(-420.0, -380.0), s * _col(-290.0, 310.0), s * _col(0.1, -0.05))
    args = ((_col(0.0), _col(0.0), _col(0.0)), (_col(5.0), s * _col(w1)), pose,
            (_col(-500.0, -500.0), s * _col(-300.0, 300.0)))
    st = FollowerState.initial((1, 2))
    out = None
    for _ in range(3):
        out = follower_step(*args, st, DEFAULT_GAINS, fuzzy, 5.0, motion_dth=None if not motion else np.arctan2(s * w1 * args[3][0], 5.0 - s * w1 * args[3][1]))
        st = out[3]
    return out


def test_on_a_straight_path_the_motion_frame_is_eq8_bit_for_bit():
    a, b = _step(False, False, 0.0), _step(False, True, 0.0)
    for u, m in zip(a[:3], b[:3]):
        np.testing.assert_array_equal(u, m)


def test_the_mirror_image_of_a_motion_frame_step_is_the_mirrored_step():
    a, b = _step(False, True, 0.004), _step(True, True, 0.004)
    np.testing.assert_allclose(b[0], a[0], rtol=1e-12)  # speed kept
    np.testing.assert_allclose(b[1], -a[1], rtol=1e-12)  # steering flipped
    assert not np.allclose(_step(False, False, 0.004)[1], a[1])  # and the frame does act on an arc


@pytest.fixture(scope="module")
def wide_v_tight_arc():
    specs = grid.grid_specs()
    i = [s.label for s in specs].index("v7-v5.5-R1000ccw")
    g = load_gains(gains_path(DEFAULT_GAINS_NAME))
    out = {}
    for mode in (False, True):
        case = grid.grid_cases(specs, 200.0).cases[i]
        case = Case(case.label, replace(case.scenario, motion_frame=mode), case.start)
        sc, start = batch_scenario(CaseSet((case,), 200.0), 1)
        traj = run(sc, FuzzyFormationController(sc.formation(), g, surface=True), start=start)
        out[mode] = {k: float(v[0]) for k, v in grid.metrics(traj, sc).items()}
    return out


def test_far_slots_on_a_tight_arc_are_held_in_the_motion_frame_but_not_with_eq8(wide_v_tight_arc):
    assert wide_v_tight_arc[False]["rms_pct"] > 2.0
    assert wide_v_tight_arc[True]["rms_pct"] < 2.0
    assert wide_v_tight_arc[True]["min_gap"] > 300.0
