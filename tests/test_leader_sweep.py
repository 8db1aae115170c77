"""The leader's sweep limit (gcs.control.leader_sweep) and the span-scaled look-ahead of the generated cases.

Pure checks of the turn-rate windows (their edges hold the slot speed limit exactly, they are mirror-symmetric,
they always contain the path's own turn rate) and one held-out case (echelon7-v2.2-R2000ccw: farthest slot 2800
units out) where the leader's start turn sweeps the far slots out of reach without the limit, but not with it.
~2 s.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import load_gains
from gcs.control.leader_sweep import FORWARD_FRACTION, forward_window, limit_turn_rate, turn_rate_window
from gcs.data import DEFAULT_GAINS_NAME, gains_path
from gcs.lab.closedloop import run
from gcs.lab.fitness import CaseSet, batch_scenario
from gcs.tuning import cases, grid
from gcs.tuning.sets import general_heldout_cases

RNG = np.random.default_rng(1301)


def _slots(n=6):
    return RNG.uniform(-2400, 2400, (1, n)), RNG.uniform(-1500, 1500, (1, n))


def _speeds(v1, w, dx, dy):
    return np.hypot(v1 - w * dy, w * dx)


def test_the_windows_edges_hold_the_slot_speed_limit_exactly():
    for _ in range(50):
        dx, dy = _slots()
        v1 = np.array([[RNG.uniform(1.0, 6.0)]])
        lo, hi = turn_rate_window(v1, dx, dy, 10.0)
        assert lo[0, 0] < hi[0, 0]
        for w in (lo, hi):
            np.testing.assert_allclose(_speeds(v1, w, dx, dy).max(), 10.0, rtol=1e-9)
        for w in (lo - 1e-6, hi + 1e-6):
            assert _speeds(v1, w, dx, dy).max() > 10.0
        assert _speeds(v1, 0.5 * (lo + hi), dx, dy).max() <= 10.0


def test_no_slot_moves_backwards_inside_the_forward_window():
    dx, dy = _slots()
    v1 = np.array([[3.0]])
    lo, hi = forward_window(v1, dy, FORWARD_FRACTION * v1)
    for w in (lo, hi, 0.5 * (lo + hi)):
        assert (v1 - w * dy).min() >= FORWARD_FRACTION * 3.0 - 1e-9
    assert (v1 - (hi + 1e-6) * dy).min() < FORWARD_FRACTION * 3.0


def test_the_windows_of_a_mirrored_formation_are_the_negated_windows():
    dx, dy = _slots()
    v1 = np.array([[4.0]])
    lo, hi = turn_rate_window(v1, dx, dy, 9.0)
    mlo, mhi = turn_rate_window(v1, dx, -dy, 9.0)
    np.testing.assert_allclose((mlo, mhi), (-hi, -lo), rtol=1e-12)
    w = np.array([[0.03]])
    np.testing.assert_allclose(limit_turn_rate(-w, v1, -0.001, dx, -dy, 9.0), -limit_turn_rate(w, v1, 0.001, dx, dy, 9.0),
                               rtol=1e-12)


def test_the_leader_may_always_turn_at_the_paths_own_rate():
    dx, dy = np.array([[-2400.0, 0.0]]), np.array([[0.0, 1200.0]])
    v1 = np.array([[8.0]])
    for rate in (0.0, 0.004, -0.004, 0.02):  # 0.02: a slot beyond the arc's centre, far above the limit
        r = np.array([[rate]])
        assert limit_turn_rate(r, v1, r, dx, dy, 8.0)[0, 0] == rate
    assert abs(limit_turn_rate(np.array([[0.5]]), v1, np.array([[0.0]]), dx, dy, 10.0)[0, 0]) < 0.01


@pytest.fixture(scope="module")
def far_echelon():
    """echelon7-v2.2-R2000ccw of the held-out set (120 s, its own seeded start): formation RMS % with the limit off / on."""
    held = general_heldout_cases()
    case = next(c for c in held.cases if c.label.startswith("echelon7-v2.2-R2000ccw"))
    g = load_gains(gains_path(DEFAULT_GAINS_NAME))
    out = {}
    for sweep in (None, 1.0):
        c = replace(case, scenario=replace(case.scenario, leader_sweep=sweep, approach=False))  # an unplanned start
        sc, start = batch_scenario(CaseSet((c,), held.duration_s, moving_start=True), 1)
        from gcs.lab.fitness import start_speeds

        traj = run(sc, FuzzyFormationController(sc.formation(), g, surface=True), start=start,
                   duration_s=held.duration_s, v0=start_speeds(sc, start))
        out[sweep] = {k: float(v[0]) for k, v in grid.metrics(traj, sc).items()}
    return out


def test_the_far_slots_are_held_when_the_leader_turns_no_faster_than_they_can_follow(far_echelon):
    assert far_echelon[None]["rms_pct"] > 5.0  # the leader's start turn sweeps the tail slots out of reach
    assert far_echelon[1.0]["rms_pct"] < 2.0
    assert far_echelon[1.0]["min_gap"] > 300.0


def test_off_by_default_and_a_scenario_file_turns_it_on_and_rejects_out_of_range(tmp_path):
    import tomllib

    from gcs.errors import UserError
    from gcs.scenario import load_scenario, scenario_from_dict

    assert cases.LEADER_SWEEP is None and cases.LEAD_SPAN == 0.0
    paper = Path(__file__).resolve().parents[1] / "deploy" / "scenarios" / "paper.toml"
    assert load_scenario(paper).formation().leader_sweep is None  # the paper's eq. 2-5, as printed
    data = tomllib.loads(paper.read_text())
    data["scenario"]["leader_sweep"] = 1.0
    assert scenario_from_dict(data, "x.toml").formation().leader_sweep == 1.0
    data["scenario"]["leader_sweep"] = 1.5
    with pytest.raises(UserError, match="x.toml.*leader_sweep"):
        scenario_from_dict(data, "x.toml")
