"""sim/plant.py: the firmware-like plant (ArduPilot Rover GUIDED loops + the SITL rover model).

Its step responses meet the numbers docs/plant.md states, its limits hold, it is vectorised over
(B, R) and over world units; plant = "unicycle" is the ideal unicycle bit for bit; and the project's
closed loop with it reproduces the weave issue 9 saw against SITL at paper-sized units.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import load_gains
from gcs.lab import closedloop
from gcs.metrics import summarize
from gcs.scenario import ScenarioError, scenario_from_dict
from protocols import profile as P
from sim.kinematics import VehicleLimits, limit_command, unicycle_step
from sim.plant import ArduPilotParams, Plant, ardupilot_step, check_plant, initial_state

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from plant_identify import STEPS, program_log, simulate, step_metrics, x80_scenario  # noqa: E402

# docs/plant.md, "Identification": SITL's measured step responses (bench/plant_identify.py, 04:05 UTC run,
# docs/plant-sitl-log.npz): dead time to 10 %, 10-90 % rise, overshoot %, value at the end of the window
SITL_MEASURED = {
    "speed 0->1": (0.47, 0.84, 29.1, 1.00),
    "speed 1->2": (0.43, 0.88, 29.5, 2.00),
    "turn 0->+0.3": (0.11, 0.12, -0.9, 0.289),
    "turn 0->+0.8": (0.16, 0.32, -4.9, 0.755),
}


@pytest.fixture(scope="module")
def model_response():
    return simulate(program_log(), ArduPilotParams(), dt_s=0.02)


@pytest.mark.parametrize("name", sorted(SITL_MEASURED))
def test_step_responses_meet_the_fitted_sitl_numbers(model_response, name):
    t, v, w = model_response
    _, t0, q, a, b, win = next(s for s in STEPS if s[0] == name)
    m = step_metrics(t, v if q == "v" else w, t0, a, b, win)
    dead, rise, over, final = SITL_MEASURED[name]
    assert m["dead_s"] == pytest.approx(dead, abs=0.06)
    assert m["rise_10_90_s"] == pytest.approx(rise, abs=0.05)
    assert m["overshoot_pct"] == pytest.approx(over, abs=2.5)
    assert m["final"] == pytest.approx(final, abs=0.01)


def _drive(p, v_cmd, w_cmd, n, dt=0.02, shape=(1,)):
    st = initial_state(shape, p, dt)
    x = y = th = np.zeros(shape)
    rows = []
    for _ in range(n):
        x, y, th, st = ardupilot_step(x, y, th, np.full(shape, v_cmd), np.full(shape, w_cmd), st, p, dt)
        rows.append((st.v_des.copy(), st.v.copy(), st.w.copy()))
    return [np.array(c) for c in zip(*rows)], (x, y, th)


def test_limits_accel_ramp_wp_speed_and_full_lock():
    p = ArduPilotParams(delay_s=0.0)
    (v_des, v, w), _ = _drive(p, 9.0, 5.0, 600)  # 12 s: beyond WP_SPEED 5 m/s, far beyond any turn rate
    assert np.max(np.diff(v_des[:, 0])) <= p.accel_max_m_s2 * 0.02 + 1e-12  # ATC_ACCEL_MAX ramp
    assert np.max(v_des) == pytest.approx(p.speed_max_m_s)                 # clipped to WP_SPEED
    full_lock = 2.0 * np.abs(v) / p.sim_turning_circle_m                    # SITL turning circle at full lock
    assert np.all(np.abs(w) <= full_lock + 1e-9)
    assert np.max(np.abs(w)) <= p.turn_rate_max_rad_s + 1e-9
    # against the ideal unicycle the same command is the motion at once: the plant must lag it
    assert v[10, 0] < 0.25 * p.speed_max_m_s


def test_input_delay_shifts_the_response():
    p0, p3 = ArduPilotParams(delay_s=0.0), ArduPilotParams(delay_s=0.3)
    (_, v0, _), _ = _drive(p0, 1.0, 0.0, 200)
    (_, v3, _), _ = _drive(p3, 1.0, 0.0, 200)
    np.testing.assert_allclose(v3[15:], v0[:-15], atol=1e-12)
    assert np.all(v3[:15] == 0.0)


def test_vectorised_over_batch_and_rovers_and_over_units():
    p = ArduPilotParams(delay_s=0.1)
    rng = np.random.default_rng(3)
    vc, wc = rng.uniform(0, 3, (6, 3, 4)), rng.uniform(-1, 1, (6, 3, 4))
    xs, ys, ths = rng.normal(size=(3, 3, 4))
    st = initial_state((3, 4), p, 0.1)
    x, y, th = xs, ys, ths
    for k in range(6):
        x, y, th, st = ardupilot_step(x, y, th, vc[k], wc[k], st, p, 0.1)
    assert x.shape == y.shape == th.shape == st.v.shape == (3, 4)
    for b, r in [(0, 0), (2, 3), (1, 2)]:
        s1 = initial_state((1,), p, 0.1)
        x1, y1, t1 = xs[b, r:r + 1], ys[b, r:r + 1], ths[b, r:r + 1]
        for k in range(6):
            x1, y1, t1, s1 = ardupilot_step(x1, y1, t1, vc[k, b, r:r + 1], wc[k, b, r:r + 1], s1, p, 0.1)
        np.testing.assert_allclose([x1[0], y1[0], t1[0]], [x[b, r], y[b, r], th[b, r]], rtol=0, atol=1e-12)
    # the same firmware in paper-sized units (1 unit = 1/80 m): positions x80, turn rates equal
    m = 1 / 80
    s_u, s_m = initial_state((2,), p, 0.1), initial_state((2,), p, 0.1)
    pu = pm = (np.zeros(2), np.zeros(2), np.zeros(2))
    for k in range(30):
        *pu, s_u = ardupilot_step(*pu, vc[k % 6, 0, :2] / m, wc[k % 6, 0, :2], s_u, p, 0.1, metres_per_unit=m)
        *pm, s_m = ardupilot_step(*pm, vc[k % 6, 0, :2], wc[k % 6, 0, :2], s_m, p, 0.1)
    np.testing.assert_allclose(np.array(pu[:2]) * m, np.array(pm[:2]), atol=1e-9)
    np.testing.assert_allclose(pu[2], pm[2], atol=1e-12)


def test_unicycle_plant_is_the_ideal_unicycle_bit_for_bit():
    lim = VehicleLimits(max_speed=3.0, max_turn_rate=1.0, max_accel=1.0)
    plant = Plant("unicycle", (2, 3), lim, dt_s=0.1)
    rng = np.random.default_rng(0)
    x = y = th = np.zeros((2, 3))
    xr, yr, thr, vr = x, y, th, np.zeros((2, 3))
    for _ in range(50):
        vc, wc = rng.uniform(-1, 4, (2, 3)), rng.uniform(-2, 2, (2, 3))
        x, y, th, v, w = plant.step(x, y, th, vc, wc, 0.1)
        vr, wr = limit_command(vc, wc, vr, lim, 0.1)
        xr, yr, thr = unicycle_step(xr, yr, thr, vr, wr, 0.1)
        assert np.array_equal(x, xr) and np.array_equal(y, yr) and np.array_equal(th, thr) and np.array_equal(v, vr)
    with pytest.raises(ValueError, match="plant must be one of"):
        check_plant("bicycle")


def _x80(plant: str) -> dict:
    return x80_scenario(plant)


def test_scenario_plant_key_is_checked():
    assert scenario_from_dict(_x80("ardupilot")).plant == "ardupilot"
    d = _x80("unicycle")
    del d["vehicle"]["plant"], d["vehicle"]["plant_metres_per_unit"]
    assert scenario_from_dict(d).plant == "unicycle"  # the default: the paper scenarios stay ideal
    with pytest.raises(ScenarioError, match="plant"):
        scenario_from_dict(_x80("bicycle"))


@pytest.fixture(scope="module")
def weave():
    gains = load_gains(ROOT / "deploy/gains/fleet.toml")
    out = {}
    for plant in ("unicycle", "ardupilot"):
        sc = scenario_from_dict(_x80(plant))
        tr = closedloop.run(sc, FuzzyFormationController(sc.formation(), gains))
        out[plant] = (summarize(tr, sc), tr)
    return out


def test_the_firmware_like_plant_shows_what_the_ideal_unicycle_hides(weave):
    """Issue 9's x80 geometry with fleet.toml. Before the follower became mirror-symmetric and
    scale-invariant the firmware-like plant reproduced SITL's weave (29 % each, speed command
    0.09..3 m/s, docs/plant.md); with the merged controller the loop no longer cycles, but the plant
    still costs the formation several times what the ideal unicycle shows (6.6 % against 1.5 %)."""
    ideal, _ = weave["unicycle"]
    firm, tr = weave["ardupilot"]
    assert all(f["formation_rms_pct_of_slot"] < 3.0 for f in ideal["followers"].values())
    worst_ideal = max(f["formation_rms_pct_of_slot"] for f in ideal["followers"].values())
    assert all(f["formation_rms_pct_of_slot"] > 3 * worst_ideal for f in firm["followers"].values())
    half = len(tr.t) // 2
    v_m_s = tr.v[half:, 0, 1:] / 80.0
    assert np.ptp(v_m_s) < 0.5  # no limit cycle: the speed command stays near v_d (1.5 m/s)


def test_sim_rover_endpoint_runs_the_plant():
    from test_sim_rover_endpoint import Pair, arm_guided

    lim = VehicleLimits(max_speed=5.0, max_accel=100.0)
    speeds = {}
    for plant in ("unicycle", "ardupilot"):
        p = Pair(starts=[(0.0, 0.0, math.pi / 2)], limits=lim, plant=plant)
        arm_guided(p)
        p.run(1.0, every=lambda pp: pp.send(pp.gcs.setpoint(target_system=1, forward_m_s=2.0, yaw_rate_rad_s=0.0)))
        speeds[plant] = float(p.fleet.v[0])
        assert p.fleet.state_of(1) == (P.RoverMode.GUIDED, True)
    assert speeds["unicycle"] == pytest.approx(2.0)
    assert 0.2 < speeds["ardupilot"] < 1.2  # ATC_ACCEL_MAX 1 m/s^2 and the speed PI: ~0.6 m/s after 1 s


def test_sim_rover_process_takes_the_plant_option():
    from sim.rover import build_endpoint, parse_args

    cfg, _ = parse_args(["--fleet", "sim", "--count", "2", "--insecure", "--plant", "ardupilot",
                         "--metres-per-unit", "0.0125"])
    fleet, _ = build_endpoint(cfg, 0.0)
    assert fleet.plant.name == "ardupilot" and fleet.plant.metres_per_unit == 0.0125
    cfg, _ = parse_args(["--fleet", "sim", "--count", "2", "--insecure"])
    assert build_endpoint(cfg, 0.0)[0].plant is None  # the ideal unicycle unless asked
    with pytest.raises(SystemExit):
        parse_args(["--fleet", "sim", "--count", "2", "--insecure", "--plant", "bicycle"])


def test_closed_loop_batches_formations_through_the_plant():
    """The GA evaluates B formations in one run: each row must be the B = 1 run."""
    sc = scenario_from_dict(x80_scenario("ardupilot", duration_s=10.0))
    gains = load_gains(ROOT / "deploy/gains/fleet.toml")
    one = closedloop.run(sc, FuzzyFormationController(sc.formation(), gains))
    two = closedloop.run(sc, FuzzyFormationController(sc.formation(), gains), batch=2)
    for b in range(2):
        np.testing.assert_allclose(two.x[:, b], one.x[:, 0], atol=1e-9)
        np.testing.assert_allclose(two.v[:, b], one.v[:, 0], atol=1e-9)
