"""The planned start approach is the default (issue 13): scenario files, generated cases and the benches'
flags have it on, `approach = false` turns it off, Table III's paper start needs none (so the paper
reproduction is unchanged), and the grid report says per case whether a leader that has not settled is on
its planned approach. Pure, no closed loop."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from gcs.control.approach import plan_start_approach
from gcs.data import scenario_path
from gcs.scenario import ScenarioError, load_scenario, scenario_from_dict
from gcs.tuning import cases, grid

PAPER = scenario_path("paper")
QUADRANTS = Path(__file__).resolve().parents[1] / "deploy" / "scenarios" / "quadrants.toml"


def _paper_dict(extra: str = "") -> dict:
    import tomllib

    text = PAPER.read_text()
    return tomllib.loads(text.replace("[scenario]\n", "[scenario]\n" + extra, 1))


def test_scenario_files_have_the_approach_on_unless_they_say_false():
    assert load_scenario(PAPER).approach
    assert not scenario_from_dict(_paper_dict("approach = false\n"), "paper-off.toml").approach
    with pytest.raises(ScenarioError, match="approach"):
        scenario_from_dict(_paper_dict('approach = "yes"\n'), "paper-bad.toml")


def test_generated_cases_and_bench_flags_default_on_no_approach_turns_it_off():
    assert cases.make_scenario(cases.CaseSpec("v", 3, 2.2, None), 10.0).approach
    ap = argparse.ArgumentParser()
    cases.add_variant_flags(ap)
    assert ap.parse_args([]).approach and ap.parse_args(["--approach"]).approach
    assert not ap.parse_args(["--no-approach"]).approach


def test_paper_start_needs_no_approach_a_far_slot_start_does():
    sc = load_scenario(PAPER)
    x, y, th = sc.start_poses()
    f = sc.formation()
    ap, note = plan_start_approach(sc.path, x[0], y[0], th[0], sc.v_d, f.offsets_x, f.offsets_y,
                                   sc.actuator.max_speed, sc.ref_lead)
    assert ap is None and "not needed" in note
    far = load_scenario(QUADRANTS)
    x, y, th = far.start_poses()
    f = far.formation()
    ap, note = plan_start_approach(far.path, x[0], y[0], th[0], far.v_d, f.offsets_x, f.offsets_y,
                                   far.actuator.max_speed, far.ref_lead)
    assert ap is not None and "planned" in note and "joins the path after" in note


def _row(case, join_s, settle_s, on):
    m = {"settling_s": settle_s, "rms_pct": 0.5, "rms_mean_pct": 0.4, "worst_pct": 1.0, "min_gap": 300.0,
         "leader_off_end": 50.0 if on else 1.5, "leader_off_max": 60.0}
    return {"case": case, "v_d": 2.2, "v_run": 2.2, "slowed": "", "infeasible": "", "approach_join_s": join_s,
            "on_approach_at_end": on, "fuzzy": m, "baseline": dict(m)}


def test_grid_report_says_whether_an_unsettled_leader_is_on_its_approach():
    rows = [_row("a", 400.0, None, True), _row("b", None, None, False), _row("c", None, 90.0, False)]
    s = grid.summary(rows)
    assert (s["approach_planned"], s["on_approach_at_end"], s["fuzzy_not_settled"],
            s["fuzzy_not_settled_off_approach"]) == (1, 1, 2, 1)
    assert s["fuzzy_leader_off_end_max"] == 50.0
    table = grid.markdown(rows).splitlines()
    cells = {ln.split("|")[1].strip(): [c.strip() for c in ln.split("|")[1:-1]] for ln in table if ln.startswith("| ")}
    assert cells["a"][3:5] == ["400", "on its approach"] and cells["b"][3:5] == ["-", "not settled"]
    assert cells["c"][3:5] == ["-", "90.0"]
    assert "Start approach planned on 1 cases" in table[0]
    assert np.isclose(s["approach_join_s_median"], 400.0)


def test_join_distance_is_bisected_to_the_band_edge():
    from gcs.control import approach as A

    rng = np.random.default_rng(5)
    b = 40
    e0, m0 = rng.uniform(-40.0, 40.0, b), np.tan(np.radians(rng.uniform(-15.0, 15.0, b)))
    dk_lo, dk_hi = rng.uniform(1e-5, 1e-3, b), rng.uniform(1e-5, 1e-3, b)
    d_min, d_max = np.full(b, 150.0), np.full(b, 1e6)
    d = A.join_distance(e0, m0, dk_lo, dk_hi, d_min, d_max)
    steps = A.BISECT_STEPS
    try:
        A.BISECT_STEPS = 0
        coarse = A.join_distance(e0, m0, dk_lo, dk_hi, d_min, d_max)
    finally:
        A.BISECT_STEPS = steps
    assert np.all(d <= coarse) and np.median(d / coarse) < 0.97      # shorter than the geometric set's
    assert A._within_band(e0, m0, d[None, :], dk_lo, dk_hi).all()   # still within the band ...
    free = d > 1.001 * d_min
    assert not A._within_band(e0[free], m0[free], 0.995 * d[None, free], dk_lo[free], dk_hi[free]).any()  # ... at its edge


def test_a_planned_start_kept_between_runs_is_the_one_planned_afresh():
    """The GA runs the same cases once per generation: the memo gives the references start_references plans
    (copies: the loop writes into kappa), and other start poses are planned afresh."""
    from gcs.lab import closedloop as C

    sc = load_scenario(QUADRANTS)
    x, y, th = (np.tile(a[:1], 3) for a in sc.start_poses())
    x = x + np.array([0.0, 5.0, 0.0])
    s0 = sc.path.project(x, y) + sc.ref_lead
    C._START_MEMO.clear()
    fresh, need = C.start_references(sc, x, y, th, s0, 40)
    first, need1 = C.memo_start_references(sc, x, y, th, s0, 40)
    first[2][:] = 99.0  # what the loop may do to kappa
    again, need2 = C.memo_start_references(sc, x, y, th, s0, 40)
    assert need.any() and len(C._START_MEMO) == 1
    for a, b in zip(fresh, again):
        assert (a is None and b is None) or np.array_equal(a, b)
    assert np.array_equal(need, need2)
    other, _ = C.memo_start_references(sc, x + 1.0, y, th, s0, 40)
    assert len(C._START_MEMO) == 2 and not np.array_equal(other[0], fresh[0])
