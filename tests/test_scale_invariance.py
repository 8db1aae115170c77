"""Scale invariance (issue 9 item 2): one gains file for the paper's 583-unit formation and a 7 m
formation of small rovers; the paper's numbers unchanged; no weave against a lagging plant."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import load_gains
from gcs.control.scale import PAPER_LENGTH_SCALE, formation_length_scale, length_ratio
from gcs.lab.closedloop import references, run, vehicle_limits
from gcs.metrics import summarize
from gcs.scenario import load_scenario, scenario_from_dict
from sim.kinematics import limit_command, unicycle_step

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "deploy" / "scenarios"
TUNED = load_gains(ROOT / "deploy" / "gains" / "tuned.toml")


def _pct(m):
    return [f["formation_rms_pct_of_slot"] for f in m["followers"].values()]


def test_identity_at_the_papers_scale():
    for name in ("paper", "arc", "arc_cw", "quadrants"):
        sc = load_scenario(SCEN / f"{name}.toml")
        assert sc.formation().length_ratio == 1.0 and sc.ref_lead == 150.0
        assert FuzzyFormationController(sc.formation()).rejoin.radius_out == 150.0
    assert length_ratio(PAPER_LENGTH_SCALE) == 1.0


def test_length_scale_defaults_follow_the_formation():
    sc = load_scenario(SCEN / "sitl_line.toml")
    ls = formation_length_scale(sc.formation().offsets_x, sc.formation().offsets_y)
    assert ls == pytest.approx(np.hypot(6, 4))
    assert sc.ref_lead == pytest.approx(150.0 * ls / PAPER_LENGTH_SCALE)
    assert FuzzyFormationController(sc.formation()).rejoin.radius_in == pytest.approx(100.0 * ls / PAPER_LENGTH_SCALE)


def test_bad_length_scale_is_refused_naming_the_key():
    from gcs.scenario import ScenarioError
    import tomllib

    data = tomllib.loads((SCEN / "sitl_line.toml").read_text())
    data["scenario"]["length_scale"] = -1.0
    with pytest.raises(ScenarioError, match="length_scale"):
        scenario_from_dict(data, "x.toml")


@pytest.fixture(scope="module")
def metre_runs():
    """tuned.toml in-process on the metre-scale line and arc, and on the line without normalisation."""
    out = {}
    for name in ("sitl_line", "sitl_arc"):
        # scale invariance on the ideal unicycle (the bundled scenarios simulate the firmware's loops,
        # plant = "ardupilot": robustness to those is a separate matter, docs/sitl.md)
        sc = replace(load_scenario(SCEN / f"{name}.toml"), plant="unicycle")
        out[name] = summarize(run(sc, FuzzyFormationController(sc.formation(), TUNED)), sc)
    sc = replace(load_scenario(SCEN / "sitl_line.toml"), plant="unicycle")
    raw = replace(sc.formation(), length_scale=PAPER_LENGTH_SCALE)  # gains per world unit, as before
    out["unnormalised"] = summarize(run(sc, FuzzyFormationController(raw, TUNED)), sc)
    return out


@pytest.mark.parametrize("name", ["sitl_line", "sitl_arc"])
def test_one_gains_file_holds_a_metre_scale_formation(metre_runs, name):
    assert max(_pct(metre_runs[name])) < 2.0, metre_runs[name]["followers"]


def test_without_normalisation_the_metre_formation_barely_reacts(metre_runs):
    assert min(_pct(metre_runs["unnormalised"])) > 5.0  # 9.3 % (fleet.toml: ~69 %, issue 9), metre_runs["unnormalised"]["followers"]


def run_lagged(sc, ctrl, tau_s=0.5, delay_s=0.15):
    """A stand-in for a firmware-like plant (engineer `plant` builds the real one): the setpoints
    reach the unicycle after ``delay_s`` through a first-order lag ``tau_s`` on speed and turn rate.
    Returns the formation-RMS % of slot per follower over the second half and the speed commands."""
    dt = sc.dt_s
    n = int(round(sc.duration_s / dt))
    x, y, th = (np.array(a, float)[None, :] for a in sc.start_poses())
    r = x.shape[1]
    st, v_prev = ctrl.initial_state(1), np.zeros((1, r))
    rx, ry, kappa = references(sc, np.full(1, sc.ref_s0()), n)[:3]
    queue = [(np.zeros((1, r)), np.zeros((1, r)))] * int(round(delay_s / dt))
    va, wa, a = np.zeros((1, r)), np.zeros((1, r)), 1.0 - np.exp(-dt / tau_s)
    poses, cmds = [], []
    for k in range(n + 1):
        v, w, st = ctrl.step(k * dt, x, y, th, rx[k], ry[k], va, st, dt, None if kappa is None else kappa[k])
        v, w = limit_command(v, w, v_prev, vehicle_limits(sc), dt)
        v_prev = v
        poses.append((x[0], y[0], th[0]))
        cmds.append(v[0])
        queue.append((v, w))
        vc, wc = queue.pop(0)
        va, wa = va + a * (vc - va), wa + a * (wc - wa)
        x, y, th = unicycle_step(x, y, th, va, wa, dt)
    p = np.array(poses)  # (T, 3, R)
    f = sc.formation()
    c, s = np.cos(p[:, 2, :1]), np.sin(p[:, 2, :1])
    sx = p[:, 0, :1] + f.offsets_x * c - f.offsets_y * s
    sy = p[:, 1, :1] + f.offsets_x * s + f.offsets_y * c
    d = np.hypot(p[:, 0] - sx, p[:, 1] - sy)[:, 1:]
    h = len(d) // 2
    pct = 100 * np.sqrt((d[h:] ** 2).mean(axis=0)) / np.hypot(f.offsets_x[1:], f.offsets_y[1:])
    return pct, np.array(cmds)[:, 1:]


@pytest.mark.parametrize("name", ["sitl_line", "sitl_arc"])
def test_no_weave_against_a_lagging_plant(name):
    sc = load_scenario(SCEN / f"{name}.toml")
    assert sc.damping_horizon_s > 0
    pct, v = run_lagged(sc, FuzzyFormationController(sc.formation(), TUNED))
    last = v[-300:]  # the last 30 s
    assert pct.max() < 2.0 and (last.max(axis=0) - last.min(axis=0)).max() < 0.1, (pct, np.ptp(last, axis=0))
    if name == "sitl_line":  # the same without the damping horizon weaves (issue 9's ~12 s period)
        undamped = replace(sc.formation(), damping_horizon_s=0.0)
        pct0, v0 = run_lagged(sc, FuzzyFormationController(undamped, TUNED))
        assert pct0.min() > 5.0 and np.ptp(v0[-300:], axis=0).min() > 0.3, (pct0, np.ptp(v0[-300:], axis=0))


def test_tuned_ardupilot_holds_the_firmware_like_plant():
    """deploy/gains/tuned_ardupilot.toml on sitl_line as shipped (plant = "ardupilot", sim/plant.py):
    0.04 % of slot, speed command flat over the last 30 s; tuned.toml without the along-track horizon
    (the state before) limit-cycles along track: 17.5 % of slot, speed command 3 m/s peak to peak."""
    sc = load_scenario(SCEN / "sitl_line.toml")
    assert sc.plant == "ardupilot" and sc.along_damping_horizon_s > 0
    n = int(round(30.0 / sc.dt_s))

    def held(scn, gains):
        tr = run(scn, FuzzyFormationController(scn.formation(), gains))
        return np.array(_pct(summarize(tr, scn))), np.ptp(tr.v[-n:, 0, 1:], axis=0)

    pct, ptp = held(sc, load_gains(ROOT / "deploy" / "gains" / "tuned_ardupilot.toml"))
    assert pct.max() < 1.0 and ptp.max() < 0.1, (pct, ptp)
    pct0, ptp0 = held(replace(sc, along_damping_horizon_s=0.0), TUNED)
    assert pct0.min() > 10.0 and ptp0.min() > 1.0, (pct0, ptp0)
