"""Closed loop: fuzzy controllers + simulated unicycles, measured tracking and formation errors."""

from pathlib import Path

import numpy as np
import pytest

from gcs.lab.closedloop import run
from gcs.control.formation import BaselineFormationController, FuzzyFormationController
from gcs.control.gains import DEFAULT_GAINS, Gains, load_gains
from gcs.metrics import summarize
from gcs.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "deploy" / "scenarios"
FLEET_GAINS = load_gains(ROOT / "deploy" / "gains" / "fleet.toml")
TUNED_GAINS = load_gains(ROOT / "deploy" / "gains" / "tuned.toml")


def _check(m, sc):
    assert m["leader"]["settled"], m["leader"]
    assert m["leader"]["settling_time_s"] < 0.9 * sc.duration_s
    for name, f in m["followers"].items():
        assert f["formation_rms"] < 0.02 * f["slot_distance"], (name, f)


@pytest.mark.parametrize("gains", ["fleet", "tuned"])
@pytest.mark.parametrize("scenario", ["paper", "arc", "quadrants"])
def test_fuzzy_formation_meets_targets(scenario, gains):
    sc = load_scenario(SCEN / f"{scenario}.toml")
    g = FLEET_GAINS if gains == "fleet" else TUNED_GAINS
    m = summarize(run(sc, FuzzyFormationController(sc.formation(), g)), sc)
    _check(m, sc)


@pytest.mark.parametrize("scenario", ["paper", "arc", "quadrants"])
def test_baseline_formation_meets_targets(scenario):
    sc = load_scenario(SCEN / f"{scenario}.toml")
    m = summarize(run(sc, BaselineFormationController(sc.formation())), sc)
    _check(m, sc)


def test_table_iii_gains_leader_settles_followers_converge_slowly():
    """With the paper's own factors the leader settles; the followers converge
    but stay above the 2 % target (the README explains why and gives the numbers)."""
    sc = load_scenario(SCEN / "paper.toml")
    m = summarize(run(sc, FuzzyFormationController(sc.formation(), DEFAULT_GAINS)), sc)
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
