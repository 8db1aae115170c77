"""Slot frames (gcs.control.slot_frame): a frame that turns no faster than its slot can be followed.

Pure checks of the frame step, and one grid case (column7-v5.5-line: tail slot 2400 units behind) where
the leader's start transient sweeps the far slots out of reach in the leader's body frame (eq. 8) but
not in the slot frames. ~2 s.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.control.follower import FollowerState, follower_step
from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import DEFAULT_GAINS, load_gains
from gcs.control.slot_frame import frame_step, sweep_bounds
from gcs.lab.closedloop import run
from gcs.lab.fitness import Case, CaseSet, batch_scenario
from gcs.data import DEFAULT_GAINS_NAME, gains_path
from gcs.tuning import grid

DT = 0.1
VMAX = 10.0


def _col(*v):
    return np.array([v], dtype=float)


def test_within_the_bound_the_frame_is_the_leaders_body_frame_bit_for_bit():
    dx, dy = _col(-400.0, -2400.0), _col(300.0, 0.0)
    pose, cmd = (_col(1.0), _col(2.0), _col(0.3)), (_col(5.0), _col(0.001))
    th_f, w_f, v, dth = frame_step(pose, cmd, (dx, dy), np.full((1, 2), 0.3 - 0.0001), True, VMAX, DT)
    assert np.array_equal(th_f, np.full((1, 2), 0.3)) and np.array_equal(w_f, np.full((1, 2), 0.001))
    from gcs.control.follower import feed_forward
    v0, d0 = feed_forward(_col(5.0), _col(0.001), dx, dy)
    np.testing.assert_array_equal(v, v0)
    np.testing.assert_array_equal(dth, d0)


def test_a_fast_leader_turn_moves_a_far_frame_by_at_most_the_sweep_bound():
    dx, dy = _col(-400.0, -2400.0), _col(0.0, 0.0)
    lo, hi = sweep_bounds(dx, dy, VMAX)
    np.testing.assert_allclose(hi, [[VMAX / 400.0, VMAX / 2400.0]])
    prev = np.zeros((1, 2))
    # the leader turned 0.002 rad in one step (0.02 rad/s): within the near slot's bound 0.025, beyond the far one's
    th_f, w_f, _, _ = frame_step((_col(0.0), _col(0.0), _col(0.002)), (_col(5.0), _col(0.02)), (dx, dy), prev,
                                 True, VMAX, DT)
    np.testing.assert_allclose(th_f, [[0.002, VMAX / 2400.0 * DT]], rtol=1e-12)  # the near frame follows, the far lags
    np.testing.assert_allclose(w_f, [[0.02, VMAX / 2400.0]], rtol=1e-12)  # and keeps turning at its bound


def test_mirror_image_of_a_frame_step_is_the_mirrored_step():
    dx, dy = _col(-800.0, -1200.0), _col(480.0, -720.0)
    prev = _col(0.01, -0.02)
    a = frame_step((_col(0.0), _col(0.0), _col(0.04)), (_col(5.5), _col(0.3)), (dx, dy), prev, True, VMAX, DT)
    b = frame_step((_col(0.0), _col(0.0), _col(-0.04)), (_col(5.5), _col(-0.3)), (dx, -dy), -prev, True, VMAX, DT)
    for u, m, sign in zip(a, b, (-1, -1, 1, -1)):
        np.testing.assert_allclose(m, sign * u, rtol=0, atol=1e-15)


def test_follower_step_without_lag_is_unchanged_by_the_frame():
    fuzzy = lambda ex, ey, th: [0.1 * ey - 0.2 * th, -0.05 * ex]  # noqa: E731  (any map will do)
    pose = (_col(-420.0, -380.0), _col(-290.0, 310.0), _col(0.1, -0.05))
    args = ((_col(0.0), _col(0.0), _col(0.02)), (_col(5.0), _col(0.002)), pose,
            (_col(-500.0, -500.0), _col(-300.0, 300.0)))
    sa = sb = FollowerState.initial((1, 2))
    for _ in range(3):
        a = follower_step(*args, sa, DEFAULT_GAINS, fuzzy, 5.0)
        b = follower_step(*args, sb, DEFAULT_GAINS, fuzzy, 5.0, frame=(VMAX, DT))
        for u, m in zip(a[:3], b[:3]):
            np.testing.assert_array_equal(np.broadcast_to(u, np.shape(m)), m)
        sa, sb = a[3], b[3]
        assert sb.frame_th is not None and sa.frame_th is None


@pytest.fixture(scope="module")
def far_column():
    """column7-v5.5-line of the grid, from the grid's own seeded start, 200 s, in both frames: metrics."""
    specs = grid.grid_specs()
    i = [s.label for s in specs].index("column7-v5.5-line")
    out = {}
    for mode in (False, True):
        case = grid.grid_cases(specs, 200.0).cases[i]
        case = Case(case.label, replace(case.scenario, slot_frame=mode, approach=False), case.start)  # an unplanned start
        sc, start = batch_scenario(CaseSet((case,), 200.0), 1)
        ctl = FuzzyFormationController(sc.formation(), load_gains(gains_path(DEFAULT_GAINS_NAME)), surface=True)
        traj = run(sc, ctl, start=start)
        out[mode] = {k: float(v[0]) for k, v in grid.metrics(traj, sc).items()}
    return out


def test_far_slots_are_held_in_slot_frames_but_not_in_the_leaders_body_frame(far_column):
    assert far_column[False]["rms_pct"] > 2.0  # the leader's start turn sweeps the tail slots out of reach
    assert far_column[True]["rms_pct"] < 1.0
    assert far_column[True]["min_gap"] > 300.0


def test_a_scenario_file_turns_slot_frames_on_and_rejects_a_non_boolean(tmp_path):
    import tomllib

    from gcs.errors import UserError
    from gcs.scenario import load_scenario, scenario_from_dict

    paper = Path(__file__).resolve().parents[1] / "deploy" / "scenarios" / "paper.toml"
    assert load_scenario(paper).formation().slot_frame is False  # the paper's eq. 8, as printed
    data = tomllib.loads(paper.read_text())
    data["scenario"]["slot_frame"] = True
    assert scenario_from_dict(data, "x.toml").formation().slot_frame is True
    data["scenario"]["slot_frame"] = "yes"
    with pytest.raises(UserError, match="x.toml.*slot_frame"):
        scenario_from_dict(data, "x.toml")
