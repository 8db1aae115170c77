"""protocols.frames.wrap_angle's shortcut (a + pi in [-2 pi, 4 pi): no np.mod) against np.mod's form, bit for bit,
and sim.kinematics.unicycle_step's arc-only path against the mixed straight / arc one."""

from __future__ import annotations

import numpy as np

from protocols import frames
from protocols.frames import wrap_angle
from sim.kinematics import unicycle_step


def _reference(a):
    """The formula wrap_angle had before the shortcut (and still uses outside it)."""
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)


def _same(a, b):
    return np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))


def _edges(c, rng):
    """c, the 200 doubles either side of it, and 500 values within 1e-9 of it."""
    up, dn, pts = c, c, [c]
    for _ in range(200):
        up, dn = np.nextafter(up, np.inf), np.nextafter(dn, -np.inf)
        pts += [up, dn]
    return np.concatenate([pts, c + rng.uniform(-1e-9, 1e-9, 500)])


def test_shortcut_equals_np_mod_on_the_edges_of_every_range():
    rng = np.random.default_rng(0)
    p = np.pi
    for c in (-3 * p, -2 * p, -p, 0.0, p, 2 * p, 3 * p):  # a + pi at -2 pi, -pi, 0, pi, 2 pi, 3 pi, 4 pi
        pts = _edges(c, rng)
        for sel in (pts, pts[pts >= c], pts[pts < c], pts[(pts + p >= -2 * p) & (pts + p < 4 * p)]):
            assert _same(wrap_angle(sel), _reference(sel)), c
    for lo, hi in ((-3 * p, 3 * p), (-2 * p, 2 * p), (-p, p), (0.0, 2 * p), (-0.05, 0.05), (2.9, 3.3)):
        for _ in range(50):
            a = rng.uniform(lo, hi, (108, 6))
            assert _same(wrap_angle(a), _reference(a))
    with np.errstate(invalid="ignore"):
        _odd_inputs_agree()


def _odd_inputs_agree():
    for odd in (np.array([np.nan, 0.0]), np.array([np.inf, 1.0]), np.array([1e6, -1e6]), np.array([]), np.float64(3.5)):
        assert np.array_equal(wrap_angle(odd), _reference(odd), equal_nan=True)


def test_a_broken_shortcut_is_caught(monkeypatch):
    # the test above can fail: the shortcut with the sign fix skipped (-pi left as -pi) differs at a + pi == 0
    a = np.array([-np.pi, 0.5])
    assert wrap_angle(a)[0] == np.pi
    monkeypatch.setattr(frames, "_NEAR_ZERO", -1.0)  # "nothing to map to pi": wrong at x == 0
    assert not _same(wrap_angle(a), _reference(a))
    monkeypatch.undo()
    monkeypatch.setattr(frames, "_NARROW", np.pi + 1.0)  # the common case's bound too wide: -pi returned as is
    assert not _same(wrap_angle(a), _reference(a))


def test_arc_only_step_equals_the_mixed_step():
    rng = np.random.default_rng(1)
    x, y, th, v = (rng.uniform(-100, 100, (40, 5)), rng.uniform(-100, 100, (40, 5)), rng.uniform(-np.pi, np.pi, (40, 5)),
                   rng.uniform(0, 10, (40, 5)))
    w = rng.uniform(-0.5, 0.5, (40, 5))
    w_mixed = w.copy()
    w_mixed[0, 0] = 0.0  # one rover on a straight step: the where-path
    arc = unicycle_step(x, y, th, v, w, 0.1)
    mixed = unicycle_step(x, y, th, v, w_mixed, 0.1)
    for a, b in zip(arc, mixed):
        assert np.array_equal(a.ravel()[1:], b.ravel()[1:])  # every other rover: the same bits either way
    assert mixed[0][0, 0] == x[0, 0] + v[0, 0] * 0.1 * np.cos(th[0, 0])  # the straight rover: first order
