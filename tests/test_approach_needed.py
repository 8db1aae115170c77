"""gcs.control.approach: the approach is planned only where an unplanned start would sweep the slots out
(approach_needed), the two-pulse profile keeps its curvature within the band and joins tangentially, and a
scenario whose start needs none runs bit for bit as without the approach."""

import dataclasses
import math

import numpy as np

from gcs.control import approach as A
from gcs.control.gains import load_gains
from gcs.control.path import ArcPath, LinePath
from gcs.data import gains_path
from gcs.control.formation import FuzzyFormationController
from gcs.lab.closedloop import run
from gcs.scenario import load_scenario
from gcs.tuning.cases import shape_offsets


def _start(path, e0, psi0_deg, s=100.0):
    s = np.atleast_1d(np.asarray(s, dtype=float))
    px, py = path.point(s)
    hd = path.heading(s)
    return px - e0 * np.sin(hd), py + e0 * np.cos(hd), hd + np.radians(psi0_deg)


def test_small_formation_needs_no_approach_a_far_slot_one_does():
    path = LinePath(0.0, 0.0, 0.0)
    x, y, th = _start(path, 30.0, 12.0)
    lead = np.array([150.0])
    small = (a[None, 1:] for a in shape_offsets("v", 3))
    far = (a[None, 1:] for a in shape_offsets("echelon", 7))
    assert not A.approach_needed(path, x, y, th, np.array([2.2]), *small, 10.0, lead)[0]
    assert A.approach_needed(path, x, y, th, np.array([2.2]), *far, 10.0, lead)[0]
    # on the path and on its heading nothing sweeps, whatever the formation
    x0, y0, th0 = _start(path, 0.0, 0.0)
    assert not A.approach_needed(path, x0, y0, th0, np.array([2.2]),
                                 *(a[None, 1:] for a in shape_offsets("echelon", 7)), 10.0, lead)[0]
    # mirror-symmetric: the mirrored start and formation give the same residual
    ox, oy = shape_offsets("wide_v", 5)
    r = A.unplanned_sweep_pct(path, x, y, th, np.array([3.0]), ox[None, 1:], oy[None, 1:], 10.0, lead)
    rm = A.unplanned_sweep_pct(path, x, -y, -th, np.array([3.0]), ox[None, 1:], -oy[None, 1:], 10.0, lead)
    assert np.allclose(r, rm) and r[0] > 0


def test_pulse_profile_within_band_and_tangent_join():
    rng = np.random.default_rng(7)
    b = 30
    for path in (LinePath(0.0, 0.0, 0.3), ArcPath(0.0, -3000.0, 3000.0, math.pi / 2, False)):
        s = rng.uniform(0.0, 500.0, b)
        x, y, th = _start(path, rng.uniform(-40.0, 40.0, b), rng.uniform(-15.0, 15.0, b), s)
        v = rng.uniform(2.0, 8.0, b)
        dx, dy = (a[None, 1:] for a in shape_offsets("echelon", 5))
        ap = A.plan_approach(path, x, y, th, v, dx, dy, 10.0, np.full(b, 150.0), profile="pulses")
        jx, jy = path.point(ap.s_join)
        assert np.allclose(ap.x[-1], jx, atol=1e-6) and np.allclose(ap.y[-1], jy, atol=1e-6)
        assert np.allclose(np.angle(np.exp(1j * (ap.h[-1] - path.heading(ap.s_join)))), 0.0, atol=2e-3)
        # e'' of the profile itself: within SAFETY x the band, zero at both ends, continuous (finite differences)
        s0 = path.project(x, y)
        k0 = path.curvature(s0)
        lo, hi = A.curvature_band(v, dx, dy, 10.0, k0, A.APPROACH_FORWARD)
        d = ap.s_join - s0
        sig = np.linspace(0.0, 1.0, 4001)[:, None] * d
        e0 = path.cross_track(x, y)
        m0 = np.tan(np.angle(np.exp(1j * (th - path.heading(s0)))))
        floor = A.MIN_SIDE * np.maximum(hi - k0, k0 - lo)   # plan_approach's floor under a pinned side
        lo, hi = np.minimum(lo, k0 - floor), np.maximum(hi, k0 + floor)
        dd, tau = A.pulse_join(e0, m0, A.SAFETY * (k0 - lo), A.SAFETY * (hi - k0), np.full(b, 150.0), 600.0 * v)
        assert np.allclose(dd, d)
        e = A.pulse_offset(sig, e0, m0, d, tau)
        h = sig[1] - sig[0]
        e2 = (e[2:] - 2 * e[1:-1] + e[:-2]) / h ** 2
        capped = d >= 0.999 * 600.0 * v
        span = hi - lo
        ok = (e2.max(axis=0) <= A.SAFETY * (hi - k0) + 1e-3 * span) & (e2.min(axis=0) >= -A.SAFETY * (k0 - lo) - 1e-3 * span)
        assert np.all(ok | capped) and capped.mean() < 0.5
        assert np.allclose(e[-1], 0.0, atol=1e-6) and np.allclose((e[-1] - e[-2]) / h, 0.0, atol=1e-6)
        assert np.all(np.abs(e2[[0, -1]]) < 0.01 * span) and np.all(np.abs(np.diff(e2, axis=0)).max(axis=0) < 0.01 * span)
        # shorter than the quintic where neither is capped
        q = A.plan_approach(path, x, y, th, v, dx, dy, 10.0, np.full(b, 150.0), profile="quintic")
        free = ~capped & (q.length < 0.999 * 600.0 * v)
        ratio = ap.length[free] / q.length[free]  # many rows sit at the look-ahead floor (both 150 units)
        assert np.median(ratio) < 0.95 and ratio.min() < 0.75  # the quintic's D is bisected on its band (join_distance)


def test_paper_scenario_unchanged_bit_for_bit_with_the_approach_on():
    sc = load_scenario("deploy/scenarios/paper.toml")
    ctl = FuzzyFormationController(sc.formation(), load_gains(gains_path("paper50")), surface=True)
    off = run(dataclasses.replace(sc, approach=False), ctl, duration_s=20.0)
    on = run(dataclasses.replace(sc, approach=True), ctl, duration_s=20.0)
    assert np.array_equal(off.x, on.x) and np.array_equal(off.y, on.y) and np.array_equal(off.th, on.th)
    forced = A.NEED_FRACTION
    try:  # the same start with the approach forced on every row does change the run (the check can fail)
        A.NEED_FRACTION = -1.0
        planned = run(dataclasses.replace(sc, approach=True), ctl, duration_s=20.0)
    finally:
        A.NEED_FRACTION = forced
    assert not np.array_equal(off.y, planned.y)


def test_live_mission_reference_starts_on_the_approach_where_needed():
    from gcs.fleet.core import FormationMission
    from gcs.lab.closedloop import start_references
    from gcs.lab.fitness import jittered_start
    from gcs.tuning.cases import CaseSpec, make_scenario

    sc = dataclasses.replace(make_scenario(CaseSpec("echelon", 7, 2.2, 2000.0, True), 120.0), approach=True)
    x, y, th = jittered_start(sc, np.random.default_rng(3), slot_radius=40.0, leader_offset=40.0, heading_deg=15.0)
    ctl = FuzzyFormationController(sc.formation(), load_gains(gains_path("fleet")), surface=True)
    refs = {}
    for on in (False, True):
        m = FormationMission(controller=ctl, path=sc.path, ref_lead=sc.ref_lead, v_d=sc.v_d, limit=sc.actuator.limit)
        m.approach = on
        ones = np.ones(len(x), dtype=bool)
        refs[on] = [m.step(t, x, y, th, np.zeros(len(x)), ones).ref_xy for t in (0.0, 10.0)]
        assert (m._approach is not None) == on
        if on:  # past the join the reference is on the mission path, progress continuous
            t_join = m._approach.join_s / sc.v_d
            before = m.progress(t_join + 5.0)["s_ref"]
            late = m.step(t_join + 5.0, x, y, th, np.zeros(len(x)), ones).ref_xy
            assert m._approach is None and abs(float(sc.path.cross_track(*late))) < 1e-6
            assert abs(m.progress(t_join + 5.0)["s_ref"] - before) < 1e-9
    s0 = sc.path.project(x[:1], y[:1]) + sc.ref_lead
    (rx, ry, _, _, _), need = start_references(sc, x[:1], y[:1], th[:1], s0, 100)
    assert need[0]
    assert np.allclose(refs[True][0], (rx[0, 0], ry[0, 0])) and np.allclose(refs[True][1], (rx[100, 0], ry[100, 0]))
    px, py = sc.path.point(s0)
    assert np.allclose(refs[False][0], (px[0], py[0])) and not np.allclose(refs[True][0], refs[False][0], atol=1.0)
