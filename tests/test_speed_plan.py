"""Feasibility and speed planning (gcs.control.speed_plan): the issue's arc of radius 300, whose outer
slot needs 13 units/s against max_speed 10 at v_d = 5, is flagged and the planned profile keeps every
slot within the limits; where no speed helps the scenario is refused naming the segment and the slot."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from gcs.control.path import SegmentPath
from gcs.control.speed_plan import (HEADROOM, InfeasiblePath, VehicleBounds, min_feasible_radius, plan_speed,
                                    slot_factors)
from gcs.data import data_dir
from gcs.scenario import ScenarioError, scenario_from_dict

ARC = (data_dir() / "scenarios" / "arc.toml").read_text()


def arc300(**vehicle) -> dict:
    d = tomllib.loads(ARC)
    d["path"].update(center=[0.0, 300.0], radius=300.0)
    d["vehicle"].update(vehicle)
    return d


def _slot_speeds(sc, s, v):
    f = slot_factors(sc.path.curvature(s), [r.offset[0] for r in sc.robots], [r.offset[1] for r in sc.robots])
    return v[:, None] * f


def test_the_arc_of_radius_300_is_flagged_and_the_plan_keeps_every_slot_within_the_limits():
    sc = scenario_from_dict(arc300(), "arc300")
    a = sc.actuator
    s = np.linspace(0.0, 2000.0, 201)
    # without a plan (the old behaviour: v_d all along) the outer slot needs 13 units/s > max_speed 10
    at_v_d = _slot_speeds(sc, s, np.full_like(s, sc.v_d))
    assert at_v_d[:, 1].max() == pytest.approx(13.017, abs=1e-3) and at_v_d.max() > a.max_speed
    plan = sc.speed_plan
    assert plan is not None and len(plan.stretches) == 1
    st = plan.stretches[0]
    assert st.slot == "right" and st.segment == "the arc (r=300)"
    assert st.slot_speed_at_v_d == pytest.approx(13.017, abs=1e-3)
    planned = _slot_speeds(sc, s, plan.speed(s))
    assert planned.max() <= HEADROOM * a.max_speed + 1e-9
    assert np.all(plan.speed(s) * abs(1 / 300) <= HEADROOM * a.max_turn_rate + 1e-12)
    assert plan.speed(s).min() == pytest.approx(HEADROOM * a.max_speed / (13.017 / 5), rel=1e-3)


def test_the_baseline_holds_the_outer_slot_with_the_plan_and_loses_it_without():
    """Closed loop (the cheap classical baseline, 500 s): with the plan the outer slot is held; at v_d
    (the plan dropped) the follower saturates at max_speed and falls behind."""
    from gcs.control.formation import BaselineFormationController
    from gcs.lab.closedloop import run
    from gcs.metrics import summarize

    d = arc300()
    d["scenario"]["duration_s"] = 500.0
    sc = scenario_from_dict(d, "arc300")
    rms = {}
    for name, s in (("planned", sc), ("v_d", dataclasses.replace(sc, speed_plan=None))):
        m = summarize(run(s, BaselineFormationController(s.formation())), s)
        rms[name] = m["followers"]["right"]["formation_rms_pct_of_slot"]
    assert rms["planned"] < 2.0 < 20.0 < rms["v_d"], rms


def test_the_plan_ramps_within_the_acceleration_limit_and_advance_integrates_it():
    path = SegmentPath.build((0.0, 0.0), 0.0, [(1000.0, 0.0), (600.0, 1 / 300), (1000.0, 0.0)])
    lim = VehicleBounds(0.0, 10.0, 0.5, 0.05, 2.0, math.radians(35))
    dx, dy = [0.0, -500.0, -500.0], [0.0, -300.0, 300.0]
    plan = plan_speed(path, dx, dy, ["leader", "right", "left"], 5.0, lim, 0.0, 2600.0)
    v, s = plan.v, plan.s
    assert v[0] == 5.0 and v[-1] == 5.0 and v.min() < 4.0
    fmax = slot_factors(path.curvature(s), dx, dy).max()
    accel = np.diff(v**2) / (2 * np.diff(s))             # dv/dt = v dv/ds
    assert np.abs(accel).max() <= lim.max_accel / fmax + 1e-9
    assert s[np.argmax(v < 5.0 - 1e-9)] < 1000.0          # slows before the arc begins
    t = np.linspace(0.0, 600.0, 6001)                     # explicit Euler of ds/dt = v(s)
    se = np.empty_like(t)
    se[0] = 100.0
    for k in range(1, len(t)):
        se[k] = se[k - 1] + plan.speed(se[k - 1]) * (t[k] - t[k - 1])
    np.testing.assert_allclose(plan.advance(100.0, t), se, atol=0.5)


def test_a_turn_no_speed_can_make_is_refused_naming_the_segment_and_the_slot():
    # min_speed 2 but max_turn_rate 0.005 on radius 300: the formation must go <= 1.5
    with pytest.raises(ScenarioError, match=r"arc300: \[path\] infeasible: the arc \(r=300\) at s = -?\d+: slot "
                                            r"\w+ .*min_speed 2.*max_turn_rate 0.005"):
        scenario_from_dict(arc300(min_speed=2.0, max_turn_rate=0.005), "arc300")
    d = arc300()
    d["followers"][1]["offset"] = [0.0, 300.0]             # a slot at the arc's centre would spin in place
    with pytest.raises(ScenarioError, match=r"the arc \(r=300\) .*slot left \(0, 300\) .*steering"):
        scenario_from_dict(d, "arc300")
    with pytest.raises(InfeasiblePath, match="above the vehicle max_speed"):
        plan_speed(SegmentPath.build((0, 0), 0, [(10.0, 0.0)]), [0.0], [0.0], ["l"], 11.0,
                   VehicleBounds(0.0, 10.0, 0.5, 2.0, 2.0, 0.6), 0.0, 10.0)


def test_gcs_simulate_refuses_an_infeasible_path_in_one_line(tmp_path):
    text = ARC.replace("radius = 2000.0", "radius = 300.0").replace("center = [0.0, 2000.0]", "center = [0.0, 300.0]")
    text = text.replace("min_speed = 0.0", "min_speed = 2.0").replace("max_turn_rate = 0.5", "max_turn_rate = 0.005")
    f = tmp_path / "tight.toml"
    f.write_text(text)
    r = subprocess.run([sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main())", "simulate",
                        "--scenario", str(f), "--out", str(tmp_path / "o"), "--no-figures"],
                       capture_output=True, text=True, timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "tight.toml" in lines[0] and "the arc (r=300)" in lines[0] and "slot " in lines[0]


def test_the_default_fillet_radius_is_the_smallest_the_plan_keeps_v_d_on():
    lim = VehicleBounds(0.0, 10.0, 0.5, 2.0, 2.0, math.radians(35))
    dx, dy = [0.0, -500.0, -500.0], [0.0, -300.0, 300.0]
    r = min_feasible_radius(dx, dy, 5.0, lim)
    for radius, slowed in ((r, False), (0.98 * r, True)):
        path = SegmentPath.build((0.0, 0.0), 0.0, [(500.0, 0.0), (radius * math.pi / 2, -1 / radius)])
        plan = plan_speed(path, dx, dy, ["leader", "right", "left"], 5.0, lim, 0.0, 500.0 + radius * 1.5)
        assert (not plan.constant) == slowed, radius


def test_the_mission_of_gcs_run_moves_its_reference_at_the_planned_speed():
    """gcs.fleet.core.FormationMission (what `gcs run` steps each tick) follows the scenario's speed plan:
    its reference advances as SpeedPlan.advance says (and at v_d without the plan)."""
    from gcs.control.formation import FuzzyFormationController
    from gcs.fleet.core import FormationMission

    sc = scenario_from_dict(arc300(), "arc300")
    x, y, th = (np.asarray(a, dtype=float) for a in sc.start_poses())
    ref = {}
    for name, plan in (("planned", sc.speed_plan), ("v_d", None)):
        m = FormationMission(controller=FuzzyFormationController(sc.formation(), surface=False), path=sc.path,
                             ref_lead=sc.ref_lead, v_d=sc.v_d, limit=sc.actuator.limit, speed_plan=plan)
        ref[name] = [m.step(k * 0.1, x, y, th, np.zeros(3), np.ones(3, bool)).ref_xy for k in range(151)]
    s = sc.path.project(*np.array(ref["planned"]).T)
    want = sc.speed_plan.advance(sc.ref_s0() - sc.ref_lead, np.arange(151) * 0.1) + sc.ref_lead
    np.testing.assert_allclose(s, want, atol=0.05)
    s_vd = sc.path.project(*np.array(ref["v_d"]).T)
    np.testing.assert_allclose(s_vd, sc.ref_s0() + sc.v_d * np.arange(151) * 0.1, atol=1e-6)
    assert s_vd[-1] - s[-1] > 20.0                               # 15 s at 3.1 instead of 5 units/s


def _bands_per_sample(kappa, offsets_x, offsets_y, v_d, lim, headroom=1.0):
    """The bands as before session 4: (M, R) matrices over every sample and slot (the reference)."""
    f = slot_factors(kappa, offsets_x, offsets_y)
    k = np.abs(np.asarray(kappa, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        k_slot = np.where(f > 0, k[:, None] / f, np.inf)
        hi = np.min(np.where(f > 0, lim.max_speed / f, np.inf), axis=1)
        hi = np.minimum(hi, np.where(k > 0, lim.max_turn_rate / k, np.inf))
        hi = np.minimum(v_d, headroom * hi)
        lo = np.max(np.where(f > 0, lim.min_speed / f, np.where(lim.min_speed > 0, np.inf, 0.0)), axis=1)
    steer_bad = np.arctan(lim.wheelbase * k_slot) > lim.max_steer_rad + 1e-12
    return f, np.arange(len(k)), lo, hi, steer_bad


def _plan_or_refusal(*args):
    try:
        p = plan_speed(*args)
    except InfeasiblePath as exc:
        return str(exc)
    return p.s, p.v, [st.as_dict() for st in p.stretches]


def test_the_plan_per_distinct_curvature_equals_the_plan_per_sample_on_random_formations(monkeypatch):
    """The bands are computed once per distinct curvature of the path (start-up at 1000+ rovers): the
    plans, their stretches and their refusals are exactly those of the per-sample matrices."""
    import gcs.control.speed_plan as sp

    rng = np.random.default_rng(15)
    outcomes = set()
    for case in range(40):
        lim = VehicleBounds(float(rng.choice([0.0, 0.2, 3.0])), 10.0, float(rng.choice([0.5, 0.02])), 2.0, 2.0, 0.6)
        r = int(rng.integers(1, 60))
        ox, oy = rng.uniform(-120, 40, r), rng.uniform(-150, 150, r)
        ox[0] = oy[0] = 0.0
        pieces = [(float(rng.uniform(50, 600)), float(rng.choice([0.0, 1.0, -1.0]) / rng.uniform(150, 3000)))
                  for _ in range(int(rng.integers(1, 6)))]
        path = SegmentPath.build((0.0, 0.0), 0.0, pieces)
        args = (path, ox, oy, [f"s{j}" for j in range(r)], float(rng.uniform(2, 9)), lim, -20.0,
                path.length + 50.0, float(rng.choice([0.5, 1.0])))
        new = _plan_or_refusal(*args)
        with monkeypatch.context() as m:
            m.setattr(sp, "_bands", _bands_per_sample)
            old = _plan_or_refusal(*args)
        outcomes.add("refused" if isinstance(new, str) else "slowed" if new[2] else "constant")
        if isinstance(old, str):
            assert new == old, case
        else:
            np.testing.assert_array_equal(new[0], old[0])
            np.testing.assert_array_equal(new[1], old[1])
            assert new[2] == old[2], case
    assert outcomes == {"refused", "slowed", "constant"}  # every branch compared
