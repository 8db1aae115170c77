import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_array_equal

from gcs.mapping import CellChanges, GridSpec, MapParams, OccupancyMap
from gcs.mapping import occupancy as occ
from protocols import mapwire as mw
from sim.sensors import DistanceFan, MineDetector, detect_mines, fan_scan, nearest_mine_reports
from sim.world import RandomWorldSpec, World, random_world, signed_distance


# ------------------------------------------------------------------ grid indexing

@settings(max_examples=200, deadline=None)
@given(area=st.floats(1.0, 1000.0), cell=st.floats(0.05, 50.0), ox=st.floats(-1e3, 1e3), oy=st.floats(-1e3, 1e3),
       u=st.floats(0.0, 1.0), v=st.floats(0.0, 1.0))
def test_cell_of_inside_points_is_a_valid_cell_containing_the_point(area, cell, ox, oy, u, v):
    g = GridSpec(area, cell, ox, oy)
    x, y = ox + u * area, oy + v * area
    row, col, inside = g.cell_of(np.array([x]), np.array([y]))
    assert inside[0]
    assert 0 <= row[0] < g.n and 0 <= col[0] < g.n
    cx, cy = g.cell_center(row, col)
    tol = 1e-9 * max(1.0, abs(ox) + abs(oy) + area)
    assert abs(x - cx[0]) <= cell / 2 + tol and abs(y - cy[0]) <= cell / 2 + tol


@settings(max_examples=200, deadline=None)
@given(area=st.floats(1.0, 1000.0), cell=st.floats(0.05, 50.0), d=st.floats(1e-6, 1e3), side=st.integers(0, 3))
def test_points_outside_are_not_inside(area, cell, d, side):
    g = GridSpec(area, cell)
    x, y = [(-d, area / 2), (area + d * (1 + 1e-9) + 1e-9, area / 2), (area / 2, -d),
            (area / 2, area + d * (1 + 1e-9) + 1e-9)][side]
    _, _, inside = g.cell_of(np.array([x]), np.array([y]))
    assert not inside[0]


def test_grid_edges_exact():
    g = GridSpec(10.0, 1.0)
    row, col, inside = g.cell_of(np.array([0.0, 10.0, 9.999, 0.999, np.nan]), np.array([0.0, 10.0, 0.0, 5.0, 1.0]))
    assert list(inside) == [True, True, True, True, False]
    assert list(col[:4]) == [0, 9, 9, 0] and list(row[:4]) == [0, 9, 0, 5]
    assert GridSpec(10.5, 1.0).n == 11 and GridSpec(10.0, 1.0).n == 10 and GridSpec(1.0, 3.0).n == 1


def test_gridspec_rejects_bad_values():
    for args in [(0.0, 1.0), (10.0, 0.0), (math.nan, 1.0), (10.0, -1.0), (1e6, 1.0)]:
        with pytest.raises(ValueError):
            GridSpec(*args)


# ------------------------------------------------------------------ fan updates and counters

def fresh(params=None, area=100.0, cell=1.0):
    return OccupancyMap(GridSpec(area, cell), params or MapParams(hit_threshold=1, free_weight=0.0))


def test_fan_hit_marks_cell_and_reports_change():
    m = fresh()
    ch = m.update_fan([10.0], [10.5], [0.0], [[5.2]], [0.0], 20.0)
    assert list(zip(ch.rows, ch.cols)) == [(10, 15)] and list(ch.values) == [mw.BIT_ROCK]
    assert m.T[10, 15] == 1 and m.seq == 1
    ch = m.update_fan([10.0], [10.5], [0.0], [[5.3]], [0.0], 20.0)    # same cell again: no change
    assert len(ch) == 0 and m.seq == 1


@pytest.mark.parametrize("kwargs, reason, counter", [
    (dict(x=[np.nan]), occ.R_NAN_POSE, "rejected"),
    (dict(theta=[np.inf]), occ.R_NAN_POSE, "rejected"),
    (dict(ranges=[[np.nan]]), occ.R_NAN_RANGE, "rejected"),
    (dict(ranges=[[np.inf]]), occ.R_NAN_RANGE, "rejected"),
    (dict(ranges=[[-0.5]]), occ.R_NEGATIVE_RANGE, "rejected"),
    (dict(ranges=[[25.0]]), occ.R_BEYOND_MAX_RANGE, "rejected"),
    (dict(max_range=np.nan), occ.R_BAD_MAX_RANGE, "rejected"),
    (dict(max_range=0.0, ranges=[[0.0]]), occ.R_BAD_MAX_RANGE, "rejected"),
    (dict(x=[2.0], theta=[np.pi], ranges=[[5.0]]), occ.R_OUT_OF_AREA, "rejected"),
    (dict(ranges=[[20.0]]), occ.I_NO_RETURN, "ignored"),
    (dict(ranges=[[19.8]]), occ.I_NO_RETURN, "ignored"),             # within max_range_margin
    (dict(x=[95.0], ranges=[[5.0]]), occ.I_BORDER_RETURN, "ignored"),  # hit exactly on the border
    (dict(x=[95.0], ranges=[[5.1]]), occ.I_BORDER_RETURN, "ignored"),  # noisy border return, just outside
])
def test_fan_bad_input_counted_never_written(kwargs, reason, counter):
    m = fresh()
    a = dict(x=[50.0], y=[50.0], theta=[0.0], ranges=[[5.0]], angles=[0.0], max_range=20.0)
    a.update(kwargs)
    ch = m.update_fan(a["x"], a["y"], a["theta"], a["ranges"], a["angles"], a["max_range"])
    assert len(ch) == 0 and m.T.sum() == 0 and m.rock_hits.sum() == 0 and m.seq == 0
    assert getattr(m, counter) == {reason: 1}


def test_fan_counts_each_beam_and_mixes_good_and_bad():
    m = fresh()
    ranges = np.array([[5.0, np.nan, -1.0, 30.0, 20.0], [3.0, 3.0, 3.0, 3.0, 3.0]])
    angles = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    ch = m.update_fan([50.0, np.nan], [50.0, 50.0], [0.0, 0.0], ranges, angles, 20.0)
    assert len(ch) == 1 and m.T[50, 55] == 1
    assert m.rejected == {occ.R_NAN_RANGE: 1, occ.R_NEGATIVE_RANGE: 1, occ.R_BEYOND_MAX_RANGE: 1,
                          occ.R_NAN_POSE: 5}
    assert m.ignored == {occ.I_NO_RETURN: 1}


def test_fan_shape_errors_are_our_bugs():
    m = fresh()
    with pytest.raises(ValueError, match="angles_rad"):
        m.update_fan([1.0], [1.0], [0.0], [[1.0, 2.0]], [0.0, 1.0, 2.0], 20.0)
    with pytest.raises(ValueError, match="x shape"):
        m.update_fan([1.0, 2.0, 3.0], [1.0], [0.0], [[1.0], [1.0]], [0.0], 20.0)


def test_hit_threshold_requires_repeats():
    m = fresh(MapParams(hit_threshold=3, free_weight=0.0))
    for k in range(2):
        assert len(m.update_fan([10.0], [10.5], [0.0], [[5.2]], [0.0], 20.0)) == 0
    assert len(m.update_fan([10.0], [10.5], [0.0], [[5.4]], [0.0], 20.0)) == 1


def test_free_passes_veto_an_outlier_in_observed_free_space():
    m = fresh(MapParams(hit_threshold=2, free_weight=0.25))
    for _ in range(12):                          # cell (10, 15) is seen free 12 times
        m.update_fan([10.0], [10.5], [0.0], [[20.0]], [0.0], 20.0)
    assert m.free_passes[10, 15] == 12 and m.rock_hits.sum() == 0
    for _ in range(4):                           # 4 spurious returns: 4 - 0.25 * 12 = 1 < 2
        m.update_fan([10.0], [10.5], [0.0], [[5.2]], [0.0], 20.0)
    assert m.rock[10, 15] == 0
    m.update_fan([10.0], [10.5], [0.0], [[5.2]], [0.0], 20.0)  # 5th: 5 - 3 = 2 -> rock
    assert m.rock[10, 15] == 1


# ------------------------------------------------------------------ detector updates

def test_detector_marks_mine_and_sweeps_disc():
    m = fresh()
    ch = m.update_detector([20.5], [30.5], [np.pi / 2], [1], [1.0], [1.0], 1.5)
    # facing north: forward 1 -> y + 1, right 1 -> x + 1
    assert m.mine[31, 21] == 1 and m.T[31, 21] == 1
    # swept: centres within 1.5 of (20.5, 30.5): the 3x3 block (dist <= 1.414) but not the 5x5 corners
    assert m.swept[29:32, 19:22].all() and m.swept[30, 18] == 0 and m.swept.sum() == 9
    assert len(ch) == 9 and m.seq == 1
    v = dict(zip(zip(ch.rows.tolist(), ch.cols.tolist()), ch.values.tolist()))
    assert v[(31, 21)] == mw.BIT_MINE | mw.BIT_SWEPT and v[(30, 20)] == mw.BIT_SWEPT


def test_detector_nothing_found_still_sweeps():
    m = fresh()
    ch = m.update_detector([50.0], [50.0], [0.0], [0], [np.nan], [np.nan], 1.0)
    assert m.mine.sum() == 0 and m.swept.sum() == 4 and len(ch) == 4 and not m.rejected


@pytest.mark.parametrize("kwargs, reason, swept", [
    (dict(x=[np.nan]), occ.R_NAN_POSE, 0),
    (dict(detected=[2]), occ.R_BAD_DETECTED_FLAG, 0),
    (dict(detected=[np.nan]), occ.R_BAD_DETECTED_FLAG, 0),
    (dict(radius=np.nan), occ.R_BAD_DETECTOR_RADIUS, 0),
    (dict(radius=-1.0), occ.R_BAD_DETECTOR_RADIUS, 0),
    (dict(fwd=[np.nan]), occ.R_NAN_DETECTION, 0),
    (dict(fwd=[1.5], right=[1.5]), occ.R_BEYOND_DETECTOR_RADIUS, 0),
    (dict(x=[0.5], y=[0.5], theta=[np.pi], fwd=[1.0], right=[0.0]), occ.R_OUT_OF_AREA, 1),
])
def test_detector_bad_input_counted_never_written(kwargs, reason, swept):
    m = fresh()
    a = dict(x=[50.0], y=[50.0], theta=[0.0], detected=[1], fwd=[1.0], right=[0.0], radius=1.5)
    a.update(kwargs)
    m.update_detector(a["x"], a["y"], a["theta"], a["detected"], a["fwd"], a["right"], a["radius"])
    assert m.mine.sum() == 0 and m.rejected == {reason: 1}
    assert (m.swept.sum() > 0) == bool(swept)


# ------------------------------------------------------------------ changes == diff

def test_changes_are_exactly_the_diff_and_replay_on_a_subscriber():
    rng = np.random.default_rng(11)
    world = random_world(RandomWorldSpec(size=60, rock_density_per_km2=3000, mine_count=15), rng)
    fan = DistanceFan(beam_count=11, max_range_m=15, noise_std_m=0.05, outlier_prob=0.02)
    det = MineDetector(2.0)
    m = OccupancyMap(GridSpec(60, 1.0))
    sub = [np.zeros((60, 60), np.uint8) for _ in range(3)]
    sub_seq = 0
    x = rng.uniform(5, 55, 6)
    y = rng.uniform(5, 55, 6)
    th = rng.uniform(-np.pi, np.pi, 6)
    for step in range(40):
        before = m.values_at(*np.indices((60, 60)))
        r = fan_scan(world, fan, x, y, th, rng)
        ch1 = m.update_fan(x, y, th, r, fan.beam_angles_rad, fan.max_range_m)
        d, f, rr = nearest_mine_reports(detect_mines(world, det, x, y, th), 6)
        ch2 = m.update_detector(x, y, th, d, f, rr, det.radius_m)
        after = m.values_at(*np.indices((60, 60)))
        merged = CellChanges.merge([ch1, ch2])
        diff = np.argwhere(before != after)
        assert_array_equal(np.c_[merged.rows, merged.cols], diff)
        for ch in (ch1, ch2):
            if len(ch):
                wire = mw.encode_delta(m.seq if ch is ch2 else m.seq - (1 if len(ch2) else 0),
                                       m.grid.shape, ch.rows, ch.cols, ch.values)
                sub_seq = mw.apply_delta(*sub, sub_seq, mw.decode_delta(wire))
        th = th + rng.normal(0, 0.3, 6)
        x = np.clip(x + np.cos(th), 3, 57)
        y = np.clip(y + np.sin(th), 3, 57)
    assert sub_seq == m.seq > 0
    assert_array_equal(sub[0], m.rock)
    assert_array_equal(sub[1], m.mine)
    assert_array_equal(sub[2], m.swept)
    snap = mw.decode_snapshot(mw.encode_snapshot(m.seq, 1.0, 0.0, 0.0, m.rock, m.mine, m.swept))
    assert_array_equal(snap.T, m.T)


# ------------------------------------------------------------------ accuracy against ground truth

def false_rock_cells(world: World, m: OccupancyMap, noise_std_m: float) -> int:
    """Mapped rock cells whose centre is farther from every rock than half a cell diagonal + 3 sigma."""
    rows, cols = np.nonzero(m.rock)
    cx, cy = m.grid.cell_center(rows, cols)
    tol = m.grid.cell_size_m * math.sqrt(0.5) + 3 * noise_std_m
    return int(np.sum(signed_distance(world, cx, cy) > tol))


def drive_lane(params: MapParams, seed: int, outlier_prob=0.01, noise_std_m=0.1, steps=400):
    rng = np.random.default_rng(seed)
    spec = RandomWorldSpec(size=200, rock_density_per_km2=800, mine_count=80, lane=((0, 100), (200, 100)),
                           lane_half_width=8, rock_radius=(2, 6), mines_in_lane=True)
    world = random_world(spec, rng)
    fan = DistanceFan(fov_rad=np.deg2rad(120), beam_count=15, max_range_m=20, noise_std_m=noise_std_m,
                      outlier_prob=outlier_prob)
    det = MineDetector(2.5)
    m = OccupancyMap(GridSpec(200, 1.0), params)
    x, y, th = np.array([5.0, 5, 5]), np.array([96.0, 100, 104]), np.zeros(3)
    for _ in range(steps):
        r = fan_scan(world, fan, x, y, th, rng)
        m.update_fan(x, y, th, r, fan.beam_angles_rad, fan.max_range_m)
        d, f, rr = nearest_mine_reports(detect_mines(world, det, x, y, th), 3)
        m.update_detector(x, y, th, d, f, rr, det.radius_m)
        x = x + 0.45
    return world, m


FALSE_CELL_BOUND = 0   # default MapParams over 3 seeded lane worlds; reported in the slice report


def test_false_cells_from_noise_stay_below_bound_with_defaults():
    total_false, total_rock, naive_false = 0, 0, 0
    for seed in range(3):
        world, m = drive_lane(MapParams(), seed)
        total_false += false_rock_cells(world, m, 0.1)
        total_rock += int(m.rock.sum())
        w2, naive = drive_lane(MapParams(hit_threshold=1, free_weight=0.0, max_range_margin_m=0.0), seed)
        naive_false += false_rock_cells(w2, naive, 0.1)
    print(f"false rock cells: defaults {total_false} of {total_rock}; threshold-1 no-margin {naive_false}")
    assert total_false <= FALSE_CELL_BOUND
    assert total_rock > 50            # the map is not trivially empty
    assert naive_false > 100          # the test would catch a robustness rule that does nothing


def test_every_mine_passed_within_range_is_in_T():
    for seed in range(3):
        world, m = drive_lane(MapParams(), seed)
        xs = np.arange(400) * 0.45 + 5
        near = np.zeros(len(world.mines), bool)
        for yy in (96.0, 100.0, 104.0):
            near |= (np.hypot(world.mines[:, None, 0] - xs[None], world.mines[:, None, 1] - yy) <= 2.5).any(1)
        assert near.sum() >= 3
        row, col, inside = m.grid.cell_of(world.mines[near, 0], world.mines[near, 1])
        assert np.all(inside) and np.all(m.T[row, col] == 1) and np.all(m.mine[row, col] == 1)
        # and no mine cell without a real mine in it
        mr, mc = np.nonzero(m.mine)
        real = np.zeros(m.mine.shape, bool)
        real[row, col] = True
        assert np.all(real[mr, mc])


def test_empty_batches_are_no_ops():
    m = fresh()
    assert len(m.update_fan([], [], [], np.zeros((0, 5)), np.zeros(5), 20.0)) == 0
    assert len(m.update_detector([], [], [], [], [], [], 1.0)) == 0
    assert m.seq == 0 and not m.rejected
