"""Unit and property tests of the exploration controls in gcs.control: polyline geometry, sweep-path
planning, speed governor, brakes and the detour / stall-escape supervisor table."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.control import supervisor as sv
from gcs.control.brakes import (BRAKE_ACCEL_SHARE, nearest_obstacle_cells, obstacle_brake_cap,
                                rover_brake_cap)
from gcs.control.avoidance import build_field
from gcs.control.detour import local_obstacle_distance, path_blocked
from gcs.control.governor import (GovernorParams, known_obstacle_distance, path_turning,
                                  sensed_obstacle_distance, slot_errors, speed_scale)
from gcs.control.lawnmower import fillet, lawnmower, sweep_path
from gcs.control.polyline import Polyline, splice

coord = st.floats(-100.0, 100.0, allow_nan=False)
vertices = st.lists(st.tuples(coord, coord), min_size=2, max_size=8).filter(
    lambda v: np.all(np.hypot(*np.diff(np.array(v), axis=0).T) > 0.1))


# --------------------------------------------------------------------------- polyline

@settings(max_examples=150, deadline=None)
@given(vertices, coord, coord)
def test_projection_is_the_closest_point_of_the_path(v, x, y):
    p = Polyline(v)
    s, d = p.project_window(np.array([x]), np.array([y]), np.array([0.0]), np.array([p.length]))
    assert 0.0 <= s[0] <= p.length
    px, py = p.point(s)
    assert math.hypot(px[0] - x, py[0] - y) == pytest.approx(d[0], abs=1e-9)
    q = np.linspace(0.0, p.length, 2001)
    qx, qy = p.point(q)
    assert d[0] <= np.hypot(qx - x, qy - y).min() + 1e-9         # no sampled point is closer
    assert d[0] == pytest.approx(p.distance(np.array([x]), np.array([y]))[0])


@settings(max_examples=100, deadline=None)
@given(vertices, st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_projection_respects_its_window_and_finds_points_on_the_path(v, a, lo, hi):
    p = Polyline(v)
    s_lo, s_hi = sorted((lo * p.length, hi * p.length))
    x, y = p.point(np.array([a * p.length]))
    s, d = p.project_window(x, y, np.array([s_lo]), np.array([s_hi]))
    assert s_lo - 1e-9 <= s[0] <= s_hi + 1e-9
    s_all, d_all = p.project_window(x, y, np.array([0.0]), np.array([p.length]))
    assert d_all[0] == pytest.approx(0.0, abs=1e-7)
    assert d[0] >= d_all[0] - 1e-12


def test_polyline_heading_turn_and_degenerate_input():
    p = Polyline([(0, 0), (10, 0), (10, 0), (10, 10)])       # the repeated vertex is dropped
    assert len(p.pts) == 3
    assert p.heading(np.array([5.0]))[0] == pytest.approx(0.0)
    assert p.heading(np.array([15.0]))[0] == pytest.approx(math.pi / 2)
    assert p.turn_within(5.0, 0.0, 4.0) == pytest.approx(0.0)
    assert p.turn_within(5.0, 0.0, 6.0) == pytest.approx(math.pi / 2)
    with pytest.raises(ValueError):
        Polyline([(1, 1), (1, 1)])


def test_splice_follows_the_waypoints_then_the_rest_of_the_path():
    p = Polyline([(0, 0), (10, 0), (20, 0), (30, 0)])
    q = splice([(2, 0), (6, 4), (12, 0)], p, 12.0)
    assert np.array_equal(q.pts, [(2, 0), (6, 4), (12, 0), (20, 0), (30, 0)])
    q = splice([(2, 0), (6, 4), (30, 0)], p, 30.0)             # rejoins at the end: no tail
    assert np.array_equal(q.pts, [(2, 0), (6, 4), (30, 0)])


# --------------------------------------------------------------------------- sweep paths

@pytest.mark.parametrize("perimeter,radius", [(False, 0.0), (True, 0.0), (True, 7.0), (False, 7.0)])
def test_sweep_path_stays_inside_the_area_and_covers_it(perimeter, radius):
    area, swath, overlap = (0.0, 0.0, 120.0, 90.0), 18.0, 0.2
    pts = sweep_path(area, swath, overlap, 7.0, (10.0, 10.0), perimeter=perimeter, corner_radius_m=radius)
    assert np.all(pts[:, 0] >= area[0]) and np.all(pts[:, 0] <= area[2])
    assert np.all(pts[:, 1] >= area[1]) and np.all(pts[:, 1] <= area[3])
    p = Polyline(pts)
    gx, gy = np.meshgrid(np.arange(25.0, 96.0, 3.0), np.arange(1.0, 90.0, 3.0))  # away from the corners
    assert p.distance(gx.ravel(), gy.ravel()).max() <= swath / 2 + 1e-6          # every point in a swath


def test_fillet_keeps_the_ends_and_bounds_the_turn_per_vertex():
    pts = lawnmower((0, 0, 100, 60), 20.0, 0.0)
    f = fillet(pts, 10.0)
    assert np.array_equal(f[0], pts[0]) and np.array_equal(f[-1], pts[-1])
    seg = np.diff(Polyline(f).pts, axis=0)                     # (two arcs meet in one point at radius = spacing / 2)
    h = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(h))))
    assert turn.max() <= math.radians(10.0) + 1e-9              # arcs sampled every 10 deg, no sharp corner
    assert np.array_equal(fillet(pts, 0.0), pts)


# --------------------------------------------------------------------------- brakes

dist = st.floats(0.0, 50.0, allow_nan=False)
pos = st.floats(0.01, 50.0, allow_nan=False)        # (coincident points have no direction: no cap)


@settings(max_examples=200, deadline=None)
@given(pos, pos, st.floats(-math.pi, math.pi), st.floats(0.1, 5.0))
def test_obstacle_brake_cap_is_monotone_in_distance(d1, d2, bearing, accel):
    lo, hi = sorted((d1, d2))
    caps = [obstacle_brake_cap(np.zeros(1), np.zeros(1), np.zeros(1), np.array([d * math.cos(bearing)]),
                               np.array([d * math.sin(bearing)]), stop_m=1.5, max_accel_m_s2=accel, dt_s=0.1)[0]
            for d in (lo, hi)]
    assert caps[0] <= caps[1]
    assert caps[0] >= 0.0


@settings(max_examples=200, deadline=None)
@given(st.floats(2.0, 50.0), st.floats(0.1, 5.0))
def test_obstacle_brake_head_on_cap_stops_short(d, accel):
    cap = obstacle_brake_cap(np.zeros(1), np.zeros(1), np.zeros(1), np.array([d]), np.array([0.0]),
                             stop_m=1.5, max_accel_m_s2=accel, dt_s=0.1)[0]
    a = BRAKE_ACCEL_SHARE * accel
    assert cap ** 2 / (2 * a) <= max(d - 1.5, 0.0) + 1e-9      # braking at a from the cap stops before d - stop


def test_obstacle_brake_ignores_obstacles_behind_and_missing():
    x = np.zeros(3)
    cap = obstacle_brake_cap(x, x, x, np.array([-5.0, np.nan, 0.0]), np.array([0.0, np.nan, 5.0]),
                             stop_m=1.0, max_accel_m_s2=2.0, dt_s=0.1)
    assert np.all(np.isinf(cap))


@settings(max_examples=200, deadline=None)
@given(pos, pos, st.floats(0.0, 4.0))
def test_rover_brake_cap_is_monotone_in_gap_and_in_the_other_rovers_speed_away(d1, d2, v_other):
    lo, hi = sorted((d1, d2))

    def cap(d, v):
        x, y, th = np.array([[0.0, d]]), np.zeros((1, 2)), np.zeros((1, 2))
        return rover_brake_cap(x, y, th, np.array([[0.0, v]]), rover_radius_m=0.5, gap_m=0.5,
                               max_accel_m_s2=2.0, dt_s=0.1)[0, 0]
    assert cap(lo, v_other) <= cap(hi, v_other)
    assert cap(hi, 0.0) <= cap(hi, v_other)                      # the other one driving away allows more


def test_rover_brake_only_limits_rovers_heading_towards_another():
    x, y = np.array([[0.0, 3.0, 0.0]]), np.array([[0.0, 0.0, 20.0]])
    th = np.array([[0.0, 0.0, math.pi / 2]])                      # rover 1 drives away from rover 0
    cap = rover_brake_cap(x, y, th, np.zeros((1, 3)), rover_radius_m=0.5, gap_m=0.5, max_accel_m_s2=2.0,
                          dt_s=0.1)
    a = BRAKE_ACCEL_SHARE * 2.0
    assert cap[0, 0] == pytest.approx(math.sqrt(2 * a * (3.0 - 1.0 - 0.5)) - a * 0.1)   # head-on towards 1
    assert np.isinf(cap[0, 1]) and np.isinf(cap[0, 2])            # nobody ahead of them
    x[0, 1] = 1.5                                                 # already inside the gap: stop
    assert rover_brake_cap(x, y, th, np.zeros((1, 3)), rover_radius_m=0.5, gap_m=0.5, max_accel_m_s2=2.0,
                           dt_s=0.1)[0, 0] == 0.0
    assert cap.shape == (1, 3)


def _field(rock_cells=(), mine_cells=(), n=40):
    rock = np.zeros((n, n), np.uint8)
    mine = np.zeros((n, n), np.uint8)
    for r, c in rock_cells:
        rock[r, c] = 1
    for r, c in mine_cells:
        mine[r, c] = 1
    return build_field(rock, mine, np.zeros_like(rock), 1.0, (0.0, 0.0), area_size_m=float(n))


def test_nearest_obstacle_cells_and_known_distance():
    f = _field(rock_cells=[(10, 20)], mine_cells=[(30, 5)])
    x, y = np.array([20.5, 5.5]), np.array([5.5, 25.5])
    cells = nearest_obstacle_cells(f, x, y)
    assert set(cells) == {"rock", "mine"}
    assert np.allclose(cells["rock"][0], 20.5) and np.allclose(cells["rock"][1], 10.5)
    d = known_obstacle_distance(x, y, cells, 1.0)
    assert d == pytest.approx([4.5, 4.5])
    assert "mine" not in nearest_obstacle_cells(_field(rock_cells=[(1, 1)]), x, y)
    nan = np.full(2, np.nan)
    assert np.all(np.isinf(known_obstacle_distance(x, y, {"rock": (nan, nan)}, 1.0)))


# --------------------------------------------------------------------------- governor

GP = GovernorParams(slow_speed_m_s=1.0, slow_near_m=8.0, slow_far_m=20.0, turn_speed_m_s=2.0,
                    wait_slot_error_m=3.0)


def test_speed_scale_parts():
    far, none = np.array([100.0]), np.array([False])
    assert speed_scale(4.0, GP, obstacle_m=far, turning=none, slot_error_m=np.zeros(1))[0] == 1.0
    assert speed_scale(4.0, GP, obstacle_m=np.array([5.0]), turning=none, slot_error_m=np.zeros(1))[0] == 0.25
    assert speed_scale(4.0, GP, obstacle_m=np.array([14.0]), turning=none,
                       slot_error_m=np.zeros(1))[0] == pytest.approx(2.5 / 4)
    assert speed_scale(4.0, GP, obstacle_m=far, turning=np.array([True]), slot_error_m=np.zeros(1))[0] == 0.5
    assert speed_scale(4.0, GP, obstacle_m=far, turning=none, slot_error_m=np.array([6.0]))[0] == pytest.approx(0.5)
    assert speed_scale(4.0, GP, obstacle_m=far, turning=none, slot_error_m=np.array([60.0]))[0] == pytest.approx(0.3)
    with pytest.raises(ValueError):
        speed_scale(4.0, GP, obstacle_m=far, turning=none)       # wait_slot_error_m on, no slot errors
    off = GovernorParams()
    assert not off.active and GP.active
    assert speed_scale(4.0, GovernorParams(slow_speed_m_s=0.1), obstacle_m=np.zeros(1))[0] == 0.05


@settings(max_examples=100, deadline=None)
@given(dist, dist)
def test_speed_scale_is_monotone_in_obstacle_distance(d1, d2):
    lo, hi = sorted((d1, d2))
    p = GovernorParams(slow_speed_m_s=1.0)
    a, b = (speed_scale(4.0, p, obstacle_m=np.array([d]))[0] for d in (lo, hi))
    assert 0.05 <= a <= b <= 1.0


def test_sensed_obstacle_distance_ignores_the_area_border_and_bad_ranges():
    x, y, th = np.array([[50.0]]), np.array([[50.0]]), np.array([[0.0]])
    beams = np.array([-0.5, 0.0, 0.5])
    r = np.array([[[np.nan, 7.0, -1.0]]])
    assert sensed_obstacle_distance(x, y, th, r, beams, 14.0, np.zeros((1, 2)), 100.0)[0] == 7.0
    r = np.array([[[30.0, 49.5, 15.0]]])          # beam 1 hits the east wall (x = 99.5), beam 2 beyond usable
    assert sensed_obstacle_distance(x, y, th, r, beams, 14.0, np.zeros((1, 2)), 100.0)[0] == np.inf
    assert sensed_obstacle_distance(x, y, th, np.array([[[13.0, 49.5, 15.0]]]), beams, 14.0, np.zeros((1, 2)),
                                    100.0)[0] == 13.0


def test_slot_errors_and_turning():
    th = np.array([[math.pi / 2, 0.0, 0.0]])
    x, y = np.array([[0.0, 6.0, -7.0]]), np.array([[0.0, -5.0, -5.0]])
    e = slot_errors(x, y, th, np.array([0.0, -5.0, -5.0]), np.array([0.0, -6.0, 6.0]))
    assert e == pytest.approx(np.array([[0.0, 0.0, 1.0]]))
    paths = [Polyline([(0, 0), (50, 0)]), Polyline([(0, 0), (10, 0), (10, 40)])]
    assert path_turning(paths, [5.0, 5.0], 2.0, 20.0).tolist() == [False, True]


# --------------------------------------------------------------------------- detour helpers

def test_local_obstacle_distance_and_path_blocked():
    rock = np.zeros((100, 100), np.uint8)
    rock[50, 60] = 1
    mine = np.zeros_like(rock)
    near = local_obstacle_distance(rock, mine, 1.0, (50.0, 50.0), 20.0)
    far = local_obstacle_distance(rock, mine, 1.0, (10.0, 10.0), 20.0)
    assert near.any and not far.any                            # the window around (10, 10) misses the rock
    line = Polyline([(0, 50.5), (100, 50.5)])
    assert path_blocked(near, line.point, 50.0, 20.0, 0.5, 3.0)
    assert not path_blocked(near, line.point, 70.0, 20.0, 0.5, 3.0)


# --------------------------------------------------------------------------- supervisor

def test_supervisor_every_pair_is_in_the_table_or_stops():
    pairs = list(itertools.product(sv.Mode, sv.Event))
    act, nxt = sv.transition([m for m, _ in pairs], [e for _, e in pairs])
    for (m, e), a, n in zip(pairs, act, nxt):
        assert (a, n) == sv.TABLE.get((m, e), (sv.Action.STOP, sv.Mode.HOLD)), (m, e)
    assert all(m != sv.Mode.HOLD for m, _ in sv.TABLE)          # nothing leaves HOLD
    assert (sv.Mode.FOLLOW, sv.Event.ESCAPE_DONE) not in sv.TABLE
    a, n = sv.transition([7, -1, 0], [0, 0, 99])                 # codes outside the enums
    assert a.tolist() == [sv.Action.STOP] * 3 and n.tolist() == [sv.Mode.HOLD] * 3


def test_supervisor_main_transitions():
    a, n = sv.transition([sv.Mode.FOLLOW, sv.Mode.FOLLOW, sv.Mode.ESCAPE, sv.Mode.ESCAPE],
                         [sv.Event.BLOCKED, sv.Event.STALLED, sv.Event.BLOCKED, sv.Event.ESCAPE_DONE])
    assert a.tolist() == [sv.Action.PLAN_DETOUR, sv.Action.PLAN_ESCAPE, sv.Action.PLAN_DETOUR, sv.Action.NONE]
    assert n.tolist() == [sv.Mode.FOLLOW, sv.Mode.ESCAPE, sv.Mode.FOLLOW, sv.Mode.FOLLOW]


def test_stall_events():
    kw = dict(stall_s=6.0, stall_progress_m=1.0, escape_horizon_m=40.0)
    s_main = np.array([10.0, 10.0, 10.0, 85.0, 12.0])
    prog_s = np.array([10.0, 10.0, 10.0, 85.0, 10.0])
    prog_t = np.array([0.0, 5.0, 0.0, 0.0, 0.0])
    fin = np.array([False, False, True, False, False])
    ev, ps, pt = sv.stall_events(s_main, prog_s, prog_t, 7.0, fin, np.full(5, 100.0), **kw)
    assert ev.tolist() == [sv.Event.STALLED, sv.Event.NONE, sv.Event.NONE, sv.Event.STALLED_AT_END, sv.Event.NONE]
    assert pt.tolist() == [7.0, 5.0, 7.0, 7.0, 7.0] and ps.tolist() == s_main.tolist()
    ev, _, _ = sv.stall_events(s_main, prog_s, prog_t, 7.0, fin, np.full(5, 100.0), escape=False, **kw)
    assert not ev.any()


def test_check_and_escape_end_events():
    ev, look = sv.check_events(np.array([5.0, 5.0, 5.0, 90.0]), np.array([-np.inf, 4.0, 2.0, 0.0]),
                               np.full(4, 100.0), check_every_m=2.0, horizon_m=30.0)
    assert look.tolist() == [True, False, True, False]
    assert ev.tolist() == [sv.Event.NONE, sv.Event.NONE, sv.Event.NONE, sv.Event.CLEAR]
    ev = sv.escape_end_events([sv.Mode.ESCAPE, sv.Mode.ESCAPE, sv.Mode.FOLLOW], np.array([9.6, 9.4, 50.0]),
                              np.array([10.0, 10.0, np.inf]))
    assert ev.tolist() == [sv.Event.ESCAPE_DONE, sv.Event.NONE, sv.Event.NONE]


def test_escape_push_share_and_goal_heading():
    mode = np.array([sv.Mode.FOLLOW, sv.Mode.ESCAPE])
    share = sv.obstacle_push_share(mode, 3)
    assert share.tolist() == [[1.0, 1.0, 1.0], [sv.ESCAPE_PUSH_SHARE, 1.0, 1.0]]
    x, y = np.zeros((2, 3)), np.zeros((2, 3))
    goal = sv.escape_goal_heading(mode, x, y, np.array([5.0, 0.0]), np.array([0.0, 5.0]))
    assert goal[1, 0] == pytest.approx(math.pi / 2)
    assert np.isnan(goal[0]).all() and np.isnan(goal[1, 1:]).all()
    assert sv.escape_goal_heading(np.array([sv.Mode.FOLLOW] * 2), x, y, np.zeros(2), np.zeros(2)) is None


def test_project_each_and_points_at_use_each_formations_own_path():
    from gcs.control.polyline import points_at, project_each

    paths = [Polyline([(0, 0), (100, 0)]), Polyline([(0, 0), (0, 100)])]
    s, d = project_each(paths, np.array([10.0, 3.0]), np.array([2.0, 20.0]), np.zeros(2), np.array([50.0, 15.0]))
    assert s.tolist() == [10.0, 15.0] and d == pytest.approx([2.0, math.hypot(3.0, 5.0)])
    x, y = points_at(paths, np.array([7.0, 9.0]))
    assert x.tolist() == [7.0, 0.0] and y.tolist() == [0.0, 9.0]
