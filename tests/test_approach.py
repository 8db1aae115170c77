"""gcs.control.approach: the planned start approach keeps within the formation's curvature band, joins the
path with position, heading and curvature continuous, and meets 2 % on a far-slot case the plain start misses."""

import dataclasses
import math

import numpy as np
import pytest

from gcs.control.approach import APPROACH_FORWARD, SAFETY, curvature_band, plan_approach
from gcs.control.path import ArcPath, LinePath, waypoint_path
from gcs.lab.fitness import CaseSet, simulate_cases
from gcs.tuning.cases import shape_offsets
from gcs.tuning.grid import metrics
from gcs.tuning.sets import general_heldout_cases
from gcs.control.gains import load_gains
from gcs.data import gains_path


def _curvature(x, y):
    """Discrete curvature of a sampled curve (N, B) from its turning per arc length."""
    hd = np.unwrap(np.arctan2(np.diff(y, axis=0), np.diff(x, axis=0)), axis=0)
    ds = np.hypot(np.diff(x, axis=0), np.diff(y, axis=0))
    return np.diff(hd, axis=0) / (0.5 * (ds[1:] + ds[:-1]))


@pytest.mark.parametrize("path", [LinePath(0.0, 0.0, 0.3), ArcPath(0.0, 1500.0, 1500.0, -math.pi / 2, True),
                                  ArcPath(0.0, -3000.0, 3000.0, math.pi / 2, False),
                                  waypoint_path([(0, 0), (4000, 0), (8000, 3000)], 1500.0)])
def test_curvature_within_band_and_tangent_join(path):
    rng = np.random.default_rng(4)
    b = 40
    s = rng.uniform(0.0, 500.0, b)
    px, py = path.point(s)
    hd = path.heading(s)
    e = rng.uniform(-40.0, 40.0, b)
    x, y = px - e * np.sin(hd), py + e * np.cos(hd)
    th = hd + np.radians(rng.uniform(-15.0, 15.0, b))
    v = rng.uniform(2.0, 8.0, b)
    dx, dy = (a[None, 1:] for a in shape_offsets("echelon", 5))
    ap = plan_approach(path, x, y, th, v, dx, dy, 10.0, np.full(b, 150.0))
    # starts at the leader, joins the path at s_join: position and heading continuous
    assert np.allclose(ap.x[0], x, atol=1e-6) and np.allclose(ap.y[0], y, atol=1e-6)
    jx, jy = path.point(ap.s_join)
    assert np.allclose(ap.x[-1], jx, atol=1e-6) and np.allclose(ap.y[-1], jy, atol=1e-6)
    assert np.allclose(np.angle(np.exp(1j * (ap.h[-1] - path.heading(ap.s_join)))), 0.0, atol=2e-3)
    q = np.linspace(-50.0, 50.0, 201)[:, None] + ap.length[None, :]   # across the join
    qx, qy, qh = ap.pose(q)
    assert np.max(np.hypot(np.diff(qx, axis=0), np.diff(qy, axis=0))) < 0.5 + 1e-3
    assert np.max(np.abs(np.angle(np.exp(1j * np.diff(qh, axis=0))))) < 1e-3
    # curvature within the band round the path's (a margin for the sampling and the offset-curve terms)
    k = _curvature(ap.x, ap.y)[2:-2]
    k0 = path.curvature(path.project(x, y))
    lo, hi = curvature_band(v, dx, dy, 10.0, k0, APPROACH_FORWARD)
    capped = ap.length >= 0.999 * 600.0 * v     # hit the length cap: no bound promised
    pad = 0.25 * (hi - lo)
    dev = k - path.curvature(path.project(ap.x[3:-3], ap.y[3:-3]))   # the approach's curvature over the path's
    smooth = np.abs(np.diff(path.curvature(path.project(ap.x, ap.y)), axis=0))[3:-2] < 1e-12  # off a fillet joint
    dev = np.where(smooth, dev, 0.0)
    ok = (dev.max(axis=0) <= hi - k0 + pad) & (dev.min(axis=0) >= lo - k0 - pad)
    assert np.all(ok | capped) and capped.mean() < 0.5
    # at the join the curvature is the path's (e'' = 0 there)
    assert np.allclose(k[-1], path.curvature(ap.s_join - 1.0), atol=0.2 * np.abs(hi - lo).max() + 1e-5)
    assert SAFETY < 1


def test_band_contains_path_curvature_and_slot_speeds_hold():
    dx, dy = (a[None, 1:] for a in shape_offsets("wide_v", 6))
    v = np.array([2.2, 5.5])
    k0 = np.array([1 / 2000.0, -1 / 4000.0])
    lo, hi = curvature_band(v, dx, dy, 10.0, k0, APPROACH_FORWARD)
    assert np.all(lo <= k0) and np.all(k0 <= hi) and np.all(hi > lo)
    for kk in (lo, hi):   # at either edge every slot within 10 (or its on-path speed)
        w = (v * kk)[:, None]
        sp = np.hypot(v[:, None] - w * dy, w * dx)
        w0 = (v * k0)[:, None]
        assert np.all(sp <= np.maximum(10.0, np.hypot(v[:, None] - w0 * dy, w0 * dx)) + 1e-9)


def test_far_slot_case_meets_2pct_with_the_approach_only():
    held = general_heldout_cases()
    case = next(c for c in held.cases if c.label.startswith("echelon7-v2.2-R2000ccw"))
    gains = load_gains(gains_path("fleet"))
    rms = {}
    for on in (False, True):
        c = dataclasses.replace(case, scenario=dataclasses.replace(case.scenario, approach=on))
        traj, sc, _ = simulate_cases(CaseSet((c,), held.duration_s, held.moving_start), gains)
        rms[on] = float(metrics(traj, sc)["rms_pct"][0])
    assert rms[True] < 2.0 < rms[False], rms
