"""Closed loop: fuzzy controllers + simulated unicycles, measured tracking and formation errors."""

import functools
from pathlib import Path

import numpy as np
import pytest

from gcs.lab.closedloop import run
from gcs.control.formation import BaselineFormationController, FuzzyFormationController, fuzzy_function
from gcs.control.follower import RejoinParams
from gcs.control.fuzzy import SurfaceTable
from gcs.control.gains import DEFAULT_GAINS, Gains, load_gains
from gcs.metrics import summarize
from gcs.scenario import load_scenario
from sim.kinematics import unicycle_step

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "deploy" / "scenarios"
FLEET_GAINS = load_gains(ROOT / "deploy" / "gains" / "fleet.toml")
TUNED_GAINS = load_gains(ROOT / "deploy" / "gains" / "tuned.toml")


def _check(m, sc):
    assert m["leader"]["settled"], m["leader"]
    assert m["leader"]["settling_time_s"] < 0.9 * sc.duration_s
    for name, f in m["followers"].items():
        assert f["formation_rms"] < 0.02 * f["slot_distance"], (name, f)


#: the gain sets each shipped scenario is run with, as one batch per scenario (one closed loop of B
#: formations costs ~1.1x one formation's: the fuzzy engine is vectorised over the batch)
BATCH_GAINS = {"fleet": FLEET_GAINS, "tuned": TUNED_GAINS, "table3": DEFAULT_GAINS}
BATCHES = {"paper": ("fleet", "tuned", "table3"), "arc": ("fleet", "tuned"), "quadrants": ("fleet", "tuned")}


@functools.lru_cache(maxsize=None)
def batched_metrics(scenario: str) -> dict:
    """{gains name: summarize() of that batch row} for one closed loop of the scenario over BATCHES."""
    sc = load_scenario(SCEN / f"{scenario}.toml")
    names = BATCHES[scenario]
    g = Gains.from_vector(np.stack([BATCH_GAINS[n].as_vector() for n in names]))
    traj = run(sc, FuzzyFormationController(sc.formation(), g), batch=len(names))
    return {n: summarize(traj, sc, b) for b, n in enumerate(names)}


@pytest.mark.parametrize("scenario,gains", [pytest.param(s, g, marks=pytest.mark.xdist_group(f"closed-loop-{s}"))
                                            for s in ("paper", "arc", "quadrants") for g in ("fleet", "tuned")])
def test_fuzzy_formation_meets_targets(scenario, gains):
    _check(batched_metrics(scenario)[gains], load_scenario(SCEN / f"{scenario}.toml"))


@pytest.mark.parametrize("scenario", ["paper", "arc", "quadrants"])
def test_baseline_formation_meets_targets(scenario):
    sc = load_scenario(SCEN / f"{scenario}.toml")
    m = summarize(run(sc, BaselineFormationController(sc.formation())), sc)
    _check(m, sc)


@pytest.mark.xdist_group("closed-loop-paper")
def test_table_iii_gains_leader_settles_followers_converge_slowly():
    """With the paper's own factors the leader settles; the followers converge
    but stay above the 2 % target (the README explains why and gives the numbers)."""
    m = batched_metrics("paper")["table3"]
    assert m["leader"]["settled"]
    for f in m["followers"].values():
        assert f["formation_rms"] < 0.15 * f["slot_distance"]


def test_batched_run_equals_single_runs():
    sc = load_scenario(SCEN / "paper.toml")
    g = np.stack([FLEET_GAINS.as_vector(), DEFAULT_GAINS.as_vector()])
    tb = run(sc, FuzzyFormationController(sc.formation(), Gains.from_vector(g)), batch=2, duration_s=60)
    for b, gains in enumerate([FLEET_GAINS, DEFAULT_GAINS]):
        t1 = run(sc, FuzzyFormationController(sc.formation(), gains), duration_s=60)
        np.testing.assert_allclose(tb.x[:, b], t1.x[:, 0], atol=1e-6)
        np.testing.assert_allclose(tb.y[:, b], t1.y[:, 0], atol=1e-6)


def test_surface_fast_path_tracks_like_exact():
    sc = load_scenario(SCEN / "paper.toml")
    m = summarize(run(sc, FuzzyFormationController(sc.formation(), FLEET_GAINS, surface=True)), sc)
    _check(m, sc)


def test_limits_are_respected():
    sc = load_scenario(SCEN / "quadrants.toml")
    tr = run(sc, FuzzyFormationController(sc.formation(), FLEET_GAINS), duration_s=120)
    a = sc.actuator
    assert tr.v.max() <= a.max_speed + 1e-9 and tr.v.min() >= a.min_speed - 1e-9
    assert np.abs(tr.w).max() <= a.max_turn_rate + 1e-9
    dv = np.diff(tr.v, axis=0)
    assert np.abs(dv).max() <= a.max_accel * sc.dt_s + 1e-9


#: The rejoin as it was when the records below were made: closing at v_d (gcs.control.follower.RejoinParams).
V_D_REJOIN = RejoinParams(spare_speed=False)

#: Step 200 (20 s) of the paper and arc runs with fleet.toml gains and the exact engine, recorded from
#: the code before the one formation step (robots paper order): the one step must reproduce them.
RECORDED_EXACT_20S = {
    "paper": {
        "x": (60.53136800438335, -266.6515147755773, -623.2300210416385),
        "y": (178.32019834127127, -215.7987116737408, 831.5794518990455),
        "th": (-0.7873055611472091, -1.650368326594969, -1.4759722655305774),
        "v": (5.0, 6.896388296250636, 6.32181057166657),
        "w": (0.013983748154234046, 0.018018487220468574, 0.010230411552528754),
    },
    "arc": {
        "x": (58.35169935555496, -269.0071833871993, -639.4436908383118),
        "y": (176.60902341345027, -227.9408623380588, 827.8126973095793),
        "th": (-0.796760759247936, -1.6932381144374102, -1.7561584154468013),
        "v": (5.0, 8.722901274073477, 6.756649296988494),
        "w": (0.01716985906006023, 0.02022604172321478, 0.013103438954770216),
    },
}


@pytest.mark.parametrize("scenario", ["paper", "arc"])
def test_one_step_reproduces_the_recorded_exact_engine_runs(scenario):
    sc = load_scenario(SCEN / f"{scenario}.toml")
    # the record predates the rejoin's spare-speed closing (issue 13): replay it with the v_d closing
    tr = run(sc, FuzzyFormationController(sc.formation(), FLEET_GAINS, rejoin=V_D_REJOIN), duration_s=20)
    for k, want in RECORDED_EXACT_20S[scenario].items():
        np.testing.assert_allclose(getattr(tr, k)[200, 0], want, rtol=1e-9, atol=1e-9, err_msg=k)


#: ExploreLoop._governed_step before the one formation step (surface tables, fleet.toml gains, paper
#: scenario, three formations with the leader at 1, 0.5 and 0.2 v_d, each reference point advancing at
#: its leader's speed): v, w, x, y (B, R) at step 200.
RECORDED_GOVERNED_200 = {
    "v": ((5.0, 6.896825153096995, 6.321801945792839), (2.5, 1.5182682304817974, 4.610446267780006), (1.0, 8.062045220313902, 10.0)),
    "w": ((0.013984373287703432, 0.018022478824314424, 0.010313935349247648), (0.005197104739754775, 0.22963859855992497, -0.05270600368376565), (-0.008106722735616719, 0.014110734206594837, -0.014107331538181974)),
    "x": ((60.5295113396169, -266.66137418799934, -623.2000464586007), (31.338818043483258, -272.45765194205393, -557.7526241254637), (14.470699394805218, -282.62661426152334, -525.2055066522591)),
    "y": ((178.31852815637433, -215.76700074899264, 831.6105253085468), (213.2403030470107, -99.10194613789363, 880.9695093553979), (236.64101983964946, -30.203421321879308, 907.1416348157718)),
}


def _governed_run(ctrl, sc, v_lead, shape_of_v_lead, steps=201):
    x0, y0, th0 = sc.start_poses()
    b = len(v_lead)
    x, y, th = (np.tile(a, (b, 1)) for a in (x0, y0, th0))
    st, vp, s0 = ctrl.initial_state(b), np.zeros((b, len(x0))), np.full(b, sc.ref_s0())
    for k in range(steps):
        rx, ry = sc.path.point(s0 + v_lead * k * sc.dt_s)
        v, w, st = ctrl.step(k * sc.dt_s, x, y, th, rx, ry, vp, st, sc.dt_s, v_lead=v_lead.reshape(shape_of_v_lead))
        if k < steps - 1:
            x, y, th = unicycle_step(x, y, th, v, w, sc.dt_s)
            vp = v
    return {"v": v, "w": w, "x": x, "y": y}


@pytest.mark.parametrize("shape", [(-1,), (-1, 1)])
def test_leader_speed_per_formation_reproduces_the_recorded_governed_step(shape):
    sc = load_scenario(SCEN / "paper.toml")
    ctrl = FuzzyFormationController(sc.formation(), FLEET_GAINS, surface=True, rejoin=V_D_REJOIN)  # as recorded
    got = _governed_run(ctrl, sc, sc.v_d * np.array([1.0, 0.5, 0.2]), shape)
    for k, want in RECORDED_GOVERNED_200.items():
        np.testing.assert_allclose(got[k], want, rtol=1e-9, atol=1e-9, err_msg=k)
    np.testing.assert_array_equal(got["v"][:, 0], sc.v_d * np.array([1.0, 0.5, 0.2]))  # leaders at their speed


def test_default_leader_speed_is_the_formations_v_d():
    sc = load_scenario(SCEN / "arc.toml")
    ctrl = FuzzyFormationController(sc.formation(), FLEET_GAINS, surface=True)
    a = run(sc, ctrl, duration_s=30)

    class AtVd:  # the same controller, always told v_lead = v_d explicitly
        def initial_state(self, b):
            return ctrl.initial_state(b)

        def step(self, *args):
            return ctrl.step(*args, v_lead=np.full(1, sc.v_d))

    b = run(sc, AtVd(), duration_s=30)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.w, b.w)


def test_follower_table_equals_the_surface_read_at_the_symmetric_inputs():
    """The symmetrised table (FOLLOWER_SYMMETRY average of the nodes) equals reading the plain
    surface at the four transformed inputs and averaging (docs/symmetry.md)."""
    from gcs.control.formation import FOLLOWER_TABLE_POINTS, group_function
    from gcs.control.follower import FOLLOWER_SYMMETRY

    sc = load_scenario(SCEN / "paper.toml")
    ctrl = FuzzyFormationController(sc.formation(), surface=True)
    four = group_function(fuzzy_function(SurfaceTable(ctrl.follower_engine, FOLLOWER_TABLE_POINTS).evaluate,
                                         ("Ex2", "Ey2", "theta_e2"), ("delta2", "v2")), FOLLOWER_SYMMETRY)
    xs = [np.random.default_rng(i).uniform(-1.2, 1.2, (50, 2)) for i in range(3)]
    for once, two in zip(ctrl.follower_odd(*xs), four(*xs)):
        assert once.shape == (50, 2)
        np.testing.assert_allclose(once, two, rtol=0, atol=1e-7)  # the shipped table's nodes are float32
    assert np.abs(ctrl.follower_odd(*xs)[0]).max() > 0.1  # not trivially zero


def test_rule_base_with_other_variables_is_refused_naming_the_file(tmp_path):
    from gcs.control.formation import RULES_DIR
    from gcs.control.fuzzy import RuleFileError

    p = tmp_path / "follower.toml"
    p.write_text((RULES_DIR / "follower.toml").read_text().replace("Ex2", "Xe2"))
    sc = load_scenario(SCEN / "paper.toml")
    with pytest.raises(RuleFileError, match=r"follower\.toml: a follower rule base needs inputs \['Ex2'"):
        FuzzyFormationController(sc.formation(), follower_rules=p)
