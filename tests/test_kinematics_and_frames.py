"""Unicycle integration against an analytic reference; angle wrapping and eq. 8 (hypothesis)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import gcs.control.angles
import sim.kinematics
from gcs.control.angles import from_body, to_body
from gcs.control.follower import formation_errors
from protocols.frames import wrap_angle
from sim.kinematics import dynamics, unicycle_step

finite = st.floats(-1e4, 1e4, allow_nan=False)
angle = st.floats(-50, 50, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(angle)
def test_wrap_angle_range(a):
    w = float(wrap_angle(a))
    assert -math.pi < w <= math.pi
    assert abs(math.sin(w) - math.sin(a)) < 1e-9 and abs(math.cos(w) - math.cos(a)) < 1e-9


def test_one_wrap_angle_for_gcs_and_sim():
    assert gcs.control.angles.wrap_angle is wrap_angle
    assert sim.kinematics.wrap_angle is wrap_angle


def test_wrap_angle_arrays_keep_their_shape():
    a = np.array([[-3 * math.pi, -math.pi], [0.5, 7.0]])
    w = wrap_angle(a)
    assert w.shape == a.shape
    np.testing.assert_allclose(w, [[math.pi, math.pi], [0.5, 7.0 - 2 * math.pi]])


def test_wrap_angle_boundaries():
    assert float(wrap_angle(math.pi)) == math.pi
    assert float(wrap_angle(-math.pi)) == math.pi
    assert float(wrap_angle(3 * math.pi)) == math.pi


@settings(max_examples=200, deadline=None)
@given(finite, finite, angle)
def test_body_frame_round_trip(dx, dy, th):
    bx, by = to_body(dx, dy, th)
    rx, ry = from_body(bx, by, th)
    assert abs(rx - dx) < 1e-6 and abs(ry - dy) < 1e-6
    assert abs(math.hypot(bx, by) - math.hypot(dx, dy)) < 1e-6


@settings(max_examples=200, deadline=None)
@given(finite, finite, angle, finite, finite)
def test_eq8_zero_at_slot(x1, y1, th1, dx, dy):
    """A follower exactly at its slot has Ex2 = Ey2 = 0 (eq. 8 written out)."""
    sx = x1 + dx * math.cos(th1) - dy * math.sin(th1)
    sy = y1 + dx * math.sin(th1) + dy * math.cos(th1)
    ex, ey = formation_errors(x1, y1, th1, sx, sy, dx, dy)
    assert abs(ex) < 1e-6 and abs(ey) < 1e-6
    # eq. 8 literally
    ex8 = (sx - x1) * math.cos(th1) + (sy - y1) * math.sin(th1) - dx
    ey8 = -(sx - x1) * math.sin(th1) + (sy - y1) * math.cos(th1) - dy
    assert abs(ex - ex8) < 1e-9 and abs(ey - ey8) < 1e-9


def test_exact_step_matches_analytic_circle():
    v, w, dt = np.array([5.0, 2.0, 3.0]), np.array([0.3, -0.1, 0.0]), 0.7
    x, y, th = np.zeros(3), np.zeros(3), np.array([0.2, -1.0, 2.0])
    for _ in range(50):
        x, y, th = unicycle_step(x, y, th, v, w, dt)
    T = 50 * dt
    th0 = np.array([0.2, -1.0, 2.0])
    ex = np.where(w != 0, v / np.where(w == 0, 1, w) * (np.sin(th0 + w * T) - np.sin(th0)), v * T * np.cos(th0))
    ey = np.where(w != 0, -v / np.where(w == 0, 1, w) * (np.cos(th0 + w * T) - np.cos(th0)), v * T * np.sin(th0))
    np.testing.assert_allclose(x, ex, atol=1e-9)
    np.testing.assert_allclose(y, ey, atol=1e-9)
    np.testing.assert_allclose(np.cos(th), np.cos(th0 + w * T), atol=1e-12)


def test_exact_step_agrees_with_fine_euler_of_dynamics():
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, (20, 3))
    u = np.c_[rng.uniform(0, 5, 20), rng.uniform(-0.5, 0.5, 20)]
    fine = s.copy()
    for _ in range(20000):
        fine = fine + 1e-4 * dynamics(0.0, fine, u)
    x, y, th = unicycle_step(s[:, 0], s[:, 1], s[:, 2], u[:, 0], u[:, 1], 2.0)
    np.testing.assert_allclose(x, fine[:, 0], atol=2e-3)
    np.testing.assert_allclose(y, fine[:, 1], atol=2e-3)
