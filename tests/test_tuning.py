"""GA tuning: batched fitness == plain per-solution path, reproducibility, gains files, CLI."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import GAIN_BOUNDS, GAIN_NAMES, TABLE_III, GainsError, dump_gains, load_gains
from gcs.lab.fitness import (
    CRITERIA,
    CaseSet,
    batch_objective,
    bounds_arrays,
    case_set,
    check_criterion,
    gains_matrix,
    plain_objective,
)
from gcs.tuning.ga import tune
from gcs.tuning.sets import load, paper_arc_cases, training_cases

ROOT = Path(__file__).resolve().parents[1]
FLEET = load_gains(ROOT / "deploy" / "gains" / "fleet.toml")


@pytest.fixture(scope="module")
def cases() -> CaseSet:
    # The training set's structure (paper + arc, file starts + seeded jitter) on a short horizon.
    return paper_arc_cases(seed=1, horizon_s=15.0, n_jitter=1)


@pytest.fixture(scope="module")
def template(cases):
    # the records below predate the rejoin's spare-speed closing (issue 13): replay them with the v_d closing
    from gcs.control.follower import RejoinParams

    return FuzzyFormationController(cases.cases[0].scenario.formation(), surface=True,
                                    rejoin=RejoinParams(spare_speed=False))



def test_training_set_mixes_the_line_and_the_arc(cases):
    labels = [c.label for c in cases.cases]
    assert labels == ["paper", "paper#1.0", "arc", "arc#1.0"]
    assert {type(c.scenario.path).__name__ for c in cases.cases} == {"LinePath", "ArcPath"}


#: J of (Table III 50 gen., fleet.toml) on the ``cases`` fixture, recorded from the code before the
#: one formation step (closedloop.run per solution, the follower's surface interpolated at +in and
#: -in, references computed in the loop, gains sliced every step): the one step must agree to rounding.
#: Re-recorded when the follower map became mirror-symmetric (docs/symmetry.md): same harness, new map.
RECORDED_J = {
    "iae": (7692.515122265456, 7692.288548869895),
    "ise": (3536504.7824267764, 3536420.8428656883),
    "itae": (58000.51024862949, 57998.43609144092),
    "itse": (26746680.57651347, 26745915.12017349),
}
#: itae J of five random gain sets (default_rng(7) inside the bounds), recorded the same way.
RECORDED_RANDOM_ITAE = (60910.559913954974, 60473.642430323605, 60100.15078319745, 61500.8850479526, 58963.397751483586)


@pytest.mark.parametrize("criterion", CRITERIA)
def test_batched_fitness_equals_plain_per_solution_path(cases, template, criterion):
    known = [TABLE_III[50], FLEET]
    sol = np.stack([g.as_vector() for g in known])
    plain = np.array([plain_objective(cases, g, criterion, template=template) for g in known])
    # Same harness, all solutions x cases in one gcs.lab.closedloop.run: equal to rounding.
    batched = batch_objective(cases, sol, criterion, controller=template)
    np.testing.assert_allclose(batched, plain, rtol=1e-12)
    # And equal to the numbers of the code before the one formation step (odd-part table: rounding).
    np.testing.assert_allclose(batched, RECORDED_J[criterion], rtol=1e-9)
    assert plain[0] != plain[1]


def test_batched_fitness_with_random_gains_matches_the_recorded_numbers(cases, template):
    lo, hi = bounds_arrays()
    sol = np.random.default_rng(7).uniform(lo, hi, (5, len(GAIN_NAMES)))
    np.testing.assert_allclose(batch_objective(cases, sol, "itae", controller=template), RECORDED_RANDOM_ITAE,
                               rtol=1e-9)


def test_criteria_differ_and_unknown_criterion_is_refused(cases, template):
    vals = {c: batch_objective(cases, [TABLE_III[50].as_vector()], c, controller=template)[0] for c in CRITERIA}
    assert len(set(np.round(list(vals.values()), 6))) == 4
    with pytest.raises(ValueError, match="unknown criterion 'mse'"):
        check_criterion("mse")


def test_jittered_starts_are_seeded():
    sc = load(["paper"])
    a = case_set(sc, 5, 2, 10.0, include_file_starts=False)
    b = case_set(sc, 5, 2, 10.0, include_file_starts=False)
    c = case_set(sc, 6, 2, 10.0, include_file_starts=False)
    for ca, cb in zip(a.cases, b.cases):
        np.testing.assert_array_equal(np.stack(ca.start), np.stack(cb.start))
    assert not np.array_equal(np.stack(a.cases[0].start), np.stack(c.cases[0].start))


def _tiny(seed, template, **kw):
    cs = paper_arc_cases(seed=seed, horizon_s=5.0, n_jitter=1)
    return tune(cs, generations=3, population=4, criterion="itae", seed=seed, controller=template, **kw)


def test_same_seed_reproduces_the_same_best_gains(template):
    a, b = _tiny(3, template), _tiny(3, template)
    np.testing.assert_array_equal(a.best_gains.as_vector(), b.best_gains.as_vector())
    assert a.history_J == b.history_J
    c = _tiny(4, template)
    assert not np.array_equal(a.best_gains.as_vector(), c.best_gains.as_vector())


def test_ga_result_is_consistent_and_inside_the_bounds(template):
    r = _tiny(3, template, snapshot_at=(1, 3))
    assert r.generations_completed == 3 and len(r.history_J) == 4
    assert all(x >= y for x, y in zip(r.history_J, r.history_J[1:]))  # best-so-far never gets worse
    assert r.snapshots[3][1] == r.best_J and r.snapshots[1][1] >= r.best_J
    lo, hi = bounds_arrays()
    v = r.best_gains.as_vector()
    assert np.all(v >= lo) and np.all(v <= hi)
    cs = paper_arc_cases(seed=3, horizon_s=5.0, n_jitter=1)
    assert batch_objective(cs, [v], "itae", controller=template)[0] == pytest.approx(r.best_J, rel=1e-12)


def test_stop_request_keeps_the_best_gains_so_far(template):
    r = _tiny(3, template, should_stop=lambda: True)
    assert r.interrupted and r.generations_completed == 1
    assert np.isfinite(r.best_J)


def test_tuned_gains_file_round_trips(tmp_path, template):
    r = _tiny(3, template)
    p = tmp_path / "tuned.toml"
    p.write_text(dump_gains(r.best_gains, {"criterion": "itae", "seed": 3, "training_J": r.best_J}))
    np.testing.assert_array_equal(load_gains(p).as_vector(), r.best_gains.as_vector())


def _write(tmp_path, gains: dict):
    p = tmp_path / "g.toml"
    p.write_text("[gains]\n" + "".join(f"{k} = {v!r}\n" for k, v in gains.items()))
    return p


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.pop("K_dv"), r"g\.toml: missing key 'gains\.K_dv'"),
        (lambda d: d.__setitem__("K_Ex", -0.01), r"g\.toml: key 'gains\.K_Ex' must be in \[0, 0\.05\], got -0\.01"),
        (lambda d: d.__setitem__("K_v", 1e3), r"g\.toml: key 'gains\.K_v' must be in \[0, 10\], got 1000"),
        (lambda d: d.__setitem__("K_vv", 1.0), r"g\.toml: unknown key 'gains\.K_vv' \(known: K_e, K_de,"),
    ],
)
def test_bad_gains_file_is_refused_naming_the_gain_and_file(tmp_path, change, message):
    d = {k: float(getattr(TABLE_III[50], k)) for k in GAIN_NAMES}
    change(d)
    with pytest.raises(GainsError, match=message):
        load_gains(_write(tmp_path, d))


def test_bounds_hold_the_papers_table_iii():
    for g in TABLE_III.values():
        for k in GAIN_NAMES:
            lo, hi = GAIN_BOUNDS[k]
            assert lo <= getattr(g, k) <= hi


def test_keyboard_interrupt_during_the_run_keeps_the_best_gains_so_far(template):
    def ctrl_c(gen, best_j):
        if gen == 2:
            raise KeyboardInterrupt

    r = _tiny(3, template, on_generation=ctrl_c)
    full = _tiny(3, template)
    assert r.interrupted and r.generations_completed == 2
    assert r.history_J == full.history_J[:3]


def test_committed_tuned_gains_load_and_round_trip(tmp_path):
    g = load_gains(ROOT / "deploy" / "gains" / "tuned.toml")
    p = tmp_path / "again.toml"
    p.write_text(dump_gains(g, {"source": "round trip"}))
    np.testing.assert_array_equal(load_gains(p).as_vector(), g.as_vector())


#: Best gains and J of a short GA (seed 3, 4 generations x 6, itae) on the paper + arc set
#: (paper_arc_cases(3, 20 s, 1 jitter)), recorded before the GA was sped up: every optimisation
#: of the batch must give the same GA result for the same seed.
RECORDED_GA_SEED3 = (
    [0.0029801670176723416, 0.9734602747664127, 0.04856111151134878, 0.01569930010171684, 0.02409231943398525,
     0.029258146994545403, 4.713096651818313, 0.7356933865282459, 0.030346007662471197, 0.7069650956556235],
    79582.04674938563,  # re-recorded with the mirror-symmetric follower map (same best gains)
)


def _eq8_errors(cs: CaseSet) -> CaseSet:
    """The case set with eq. 8's follower errors and no start approach (the records predate the motion frame,
    gcs.control.motion_frame, and the default start approach, gcs.control.approach)."""
    from dataclasses import replace

    return CaseSet(tuple(replace(c, scenario=replace(c.scenario, motion_frame=False, approach=False)) for c in cs.cases),
                   cs.duration_s, cs.moving_start)


def test_ga_result_for_a_seed_is_the_recorded_one(template):
    from gcs.tuning.sets import paper_arc_cases

    cs = _eq8_errors(paper_arc_cases(seed=3, horizon_s=20.0, n_jitter=1))
    r = tune(cs, generations=4, population=6, criterion="itae", seed=3, controller=template)
    np.testing.assert_allclose(r.best_gains.as_vector(), RECORDED_GA_SEED3[0], rtol=0, atol=0)
    assert r.best_J == pytest.approx(RECORDED_GA_SEED3[1], rel=1e-9)


# ---------------------------------------------------------------- the general sets, the batch, the grid

from gcs.tuning import cases as gcases  # noqa: E402
from gcs.tuning import grid, sets  # noqa: E402

MIXED = (gcases.CaseSpec("v", 3, 2.0, None), gcases.CaseSpec("column", 5, 7.0, 2000.0, False),
         gcases.CaseSpec("line", 4, 4.0, 3000.0, True))


def test_mixed_sizes_speeds_and_paths_in_one_batch_equal_one_run_per_case(template):
    # Padding (smaller formations filled with copies of their last follower) and per-row speeds and
    # paths change nothing: the batch gives each case's own J, from rest or from a moving start.
    for moving in (False, True):
        cs = sets.general_cases(MIXED, seed=4, duration_s=4.0)
        cs = CaseSet(cs.cases, cs.duration_s, moving_start=moving)
        known = [TABLE_III[50], FLEET]
        batched = batch_objective(cs, np.stack([g.as_vector() for g in known]), "itae", controller=template)
        plain = [plain_objective(cs, g, "itae", template=template) for g in known]
        np.testing.assert_allclose(batched, plain, rtol=1e-12)


def test_padding_is_left_out_of_the_criteria(template):
    # The same case alone and next to a larger formation (so padded): the same J.
    small = sets.general_cases(MIXED[:1], seed=4, duration_s=4.0)
    mixed = sets.general_cases(MIXED[:2], seed=4, duration_s=4.0)
    sol = [FLEET.as_vector()]
    from gcs.lab.fitness import criteria_from_traj, simulate_cases

    traj, sc, p = simulate_cases(mixed, gains_matrix(sol), controller=template)
    assert sc.real.tolist()[0] == [True] * 3 + [False] * 2
    j_mixed = criteria_from_traj(traj, sc, "itae")["J"][0]
    assert j_mixed == pytest.approx(batch_objective(small, sol, "itae", controller=template)[0], rel=1e-12)
    # counting the padded copies would weigh the duplicated follower three times: a different J
    dist_all = criteria_from_traj(traj, replace(sc, real=np.ones_like(sc.real)), "itae")["J"][0]
    assert dist_all != pytest.approx(j_mixed, rel=1e-6)


def test_training_set_spans_directions_curvatures_speeds_shapes_and_sizes():
    specs = sets.TRAIN_SPECS
    vmax = gcases.VEHICLE.max_speed
    assert {s.ccw for s in specs if s.radius_m} == {True, False} and any(s.radius_m is None for s in specs)
    assert len({s.radius_m for s in specs if s.radius_m}) >= 3
    assert min(s.v_d for s in specs) <= 0.2 * vmax and max(s.v_d for s in specs) >= 0.9 * vmax
    assert {s.shape for s in specs} == {"v", "column", "line"}
    assert min(s.rovers for s in specs) == 3 and max(s.rovers for s in specs) == 7
    assert all(gcases.feasibility(s) == "" for s in specs)


def test_heldout_set_is_larger_and_disjoint_from_training():
    tr, ho = sets.TRAIN_SPECS, sets.heldout_specs()
    assert len(ho) > len(tr)
    for attr in ("shape", "v_d", "radius_m"):
        assert not {getattr(s, attr) for s in tr} & {getattr(s, attr) for s in ho}, attr
    assert {s.ccw for s in ho} == {True, False} and {s.rovers for s in ho} == {3, 4, 5, 6, 7}
    assert all(gcases.feasibility(s) == "" for s in ho)
    starts_tr = {c.label.split("#")[1] for c in sets.training_cases(1, 2.0).cases}
    starts_ho = {c.label.split("#")[1] for c in sets.general_heldout_cases(2.0).cases}
    assert not starts_tr & starts_ho


def test_feasibility_flags_the_issue_arc_of_radius_300():
    # Issue 13: on an arc of radius 300 the paper's V (spacing 500: (-500, +-300)) at v_d 5 needs
    # 13 units/s on the outer slot against a max speed of 10.
    paper_v = gcases.CaseSpec("v", 3, 5.0, 300.0, True)
    assert gcases.slot_speeds(paper_v, spacing=500.0)[0] == pytest.approx(13.02, abs=0.01)
    assert gcases.feasibility(paper_v, spacing=500.0) == "slot f1 needs 13 > max_speed 10"
    assert gcases.feasibility(gcases.CaseSpec("v", 3, 5.0, 3000.0, True), spacing=500.0) == ""
    assert "max_speed" in gcases.feasibility(gcases.CaseSpec("v", 3, 11.0, None))
    with pytest.raises(ValueError, match="unknown formation shape 'x'"):
        gcases.shape_offsets("x", 3)


def test_scenario_grid_reports_every_case_and_flags_infeasible_ones(template):
    specs = [gcases.CaseSpec("line", 3, 8.5, 1000.0, True), gcases.CaseSpec("v", 5, 2.2, None)]
    rows = grid.run_grid(specs, 6.0, template=template, plan=False)  # every case at its v_d
    assert [r["infeasible"] != "" for r in rows] == [True, False]
    for r in rows:
        for ctrl in ("fuzzy", "baseline"):
            m = r[ctrl]
            assert m["rms_pct"] >= m["rms_mean_pct"] > 0 and m["worst_pct"] >= m["rms_pct"]
            assert 100 < m["min_gap"] < 1000  # padded copies (gap 0) are not rovers
    s = grid.summary(rows)
    assert (s["cases"], s["feasible"], s["infeasible"]) == (2, 1, 1)
    md = grid.markdown(rows)
    assert "| line3-v8.5-R1000ccw | 8.50 | slot f" in md and "infeasible |" in md


def test_scenario_grid_runs_each_case_at_the_planners_speed(template):
    # as gcs simulate runs such a scenario: slowed until every slot keeps 20 % of max speed (gcs.control.speed_plan)
    specs = [gcases.CaseSpec("line", 3, 8.5, 1000.0, True), gcases.CaseSpec("v", 5, 2.2, None)]
    rows = grid.run_grid(specs, 6.0, template=template)
    assert [r["infeasible"] for r in rows] == ["", ""]
    assert rows[0]["slowed"] == "slot f1 needs 11.9 at v_d 8.5" and rows[1]["slowed"] == ""
    assert rows[0]["v_run"] == pytest.approx(gcases.planned_speed(specs[0])) and rows[1]["v_run"] == 2.2
    fastest = gcases.slot_speeds(replace(specs[0], v_d=rows[0]["v_run"])).max()
    assert fastest == pytest.approx(0.8 * gcases.VEHICLE.max_speed, rel=1e-12)
    assert gcases.planned_speed(gcases.CaseSpec("line", 7, 8.5, None)) == pytest.approx(8.0)
    assert grid.summary(rows)["speed_planned"] == 1
    assert "| line3-v8.5-R1000ccw | 5.71 (planned: slot f1 needs 11.9 at v_d 8.5) | yes |" in grid.markdown(rows)


#: The same kind of record on the general training set (seed 2, 3 x 4, 4 s): later speed work on the
#: batch (mixed formations, per-row speeds, moving starts) must keep it.
RECORDED_GENERAL_GA_SEED2 = (
    [0.3145, 0.5110659735695771, 0.0019, 0.03877819712363448, 0.0022, 0.04621084482534121, 0.9653091566061256,
     0.69375884220223, 0.12715997170127746, 0.1045435584329415],
    394.2183994067187,  # re-recorded with the mirror-symmetric follower map (same best gains)
)


def test_ga_result_on_the_general_set_for_a_seed_is_the_recorded_one(template):
    r = tune(_eq8_errors(sets.training_cases(seed=2, horizon_s=4.0)), generations=3, population=4, criterion="itae",
             seed=2, controller=template)
    np.testing.assert_allclose(r.best_gains.as_vector(), RECORDED_GENERAL_GA_SEED2[0], rtol=0, atol=0)
    assert r.best_J == pytest.approx(RECORDED_GENERAL_GA_SEED2[1], rel=1e-9)
