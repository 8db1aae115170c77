import os
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from gcs.control.avoidance import (AvoidanceParams, blend, build_field, repulsion, repulsion_components,
                                   repulsion_loop_reference)
from gcs.mapping import GridSpec, MapParams, OccupancyMap
from sim.kinematics import VehicleLimits, limit_command, unicycle_step, wrap_angle
from sim.sensors import DistanceFan, MineDetector, detect_mines, fan_scan, nearest_mine_reports
from sim.world import World, signed_distance

P = AvoidanceParams()


def empty(n=50):
    z = np.zeros((n, n), np.uint8)
    return z, z.copy(), z.copy()


def test_single_rock_cell_pushes_away_with_the_documented_law():
    rock, mine, swept = empty()
    rock[25, 25] = 1                                    # cell [25, 26) x [25, 26)
    f = build_field(rock, mine, swept, 1.0)
    x = np.array([29.5, 25.5, 21.0, 40.0])
    y = np.array([25.5, 22.0, 25.5, 40.0])
    rep = repulsion_components(f, x, y, np.zeros(4), P)["rock"]
    # distances to the cell's square: 3.5 (east), 3.0 (south), 4.0 (west), far
    D = P.rock_influence_m - P.rock_margin_m
    mag = [P.rock_gain_m_s * (D / (d - P.rock_margin_m) - 1) for d in (3.5, 3.0, 4.0)]
    assert_allclose(rep[0], [mag[0], 0], atol=1e-12)
    assert_allclose(rep[1], [0, -mag[1]], atol=1e-12)
    assert_allclose(rep[2], [-mag[2], 0], atol=1e-12)
    assert_allclose(rep[3], [0, 0])


def test_mines_have_larger_margin_than_rocks():
    rock, mine, swept = empty()
    rock[10, 10] = 1
    mine[30, 30] = 1
    f = build_field(rock, mine, swept, 1.0)
    c = repulsion_components(f, np.array([13.0, 33.0]), np.array([10.5, 30.5]), np.zeros(2), P)
    assert np.hypot(*c["mine"][1]) > 2 * np.hypot(*c["rock"][0]) > 0


def test_border_pushes_inwards_and_is_zero_in_the_middle():
    f = build_field(*empty(), 1.0)
    c = repulsion_components(f, np.array([2.0, 48.0, 25.0, 25.0]), np.array([25.0, 25.0, 1.5, 25.0]),
                             np.zeros(4), P)["border"]
    assert c[0, 0] > 0 and c[1, 0] < 0 and c[2, 1] > 0 and np.all(c[3] == 0)
    assert_allclose(c[0, 1], 0) and abs(c[0, 0] + c[1, 0]) < 1e-12


def test_swept_is_weak_and_points_to_unswept_ground():
    rock, mine, swept = empty()
    swept[:, :20] = 1
    f = build_field(rock, mine, swept, 1.0)
    c = repulsion_components(f, np.array([10.5, 30.0]), np.array([25.5, 25.0]), np.zeros(2), P)["swept"]
    assert c[0, 0] > 0 and abs(c[0, 1]) < 1e-12 and np.hypot(*c[0]) <= P.swept_gain_m_s + 1e-12
    assert np.all(c[1] == 0)


def test_sensor_returns_push_back_from_nearest_valid_beam():
    ranges = np.array([[np.nan, 3.0, 19.9, -1.0], [20.0, 20.0, 20.0, 20.0]])
    angles = np.array([0.5, 0.0, -0.5, -1.0])
    c = repulsion_components(None, np.array([10.0, 10.0]), np.array([10.0, 20.0]), np.zeros(2), P,
                             beam_ranges_m=ranges, beam_angles_rad=angles, beam_max_range_m=20.0)["sensor"]
    assert c[0, 0] < 0 and abs(c[0, 1]) < 1e-12
    assert np.all(c[1] == 0)


def test_rover_pairs_symmetric_and_bounded_range():
    x = np.array([0.0, 2.0, 100.0, 100.0])
    y = np.zeros(4)
    c = repulsion_components(None, x, y, np.zeros(4), P)["rover"]
    assert c[0, 0] < 0 < c[1, 0]
    assert_allclose(c[0], -c[1], atol=1e-12)
    assert np.all(c[2] == -c[3]) and c[2, 0] > 0            # coincident rovers still separate
    # matches an all-pairs reference
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 30, 60), rng.uniform(0, 30, 60)
    got = repulsion_components(None, x, y, np.zeros(60), P)["rover"]
    ref = np.zeros((60, 2))
    for i in range(60):
        for j in range(60):
            d = np.hypot(x[i] - x[j], y[i] - y[j])
            if i != j and d <= P.rover_influence_m:
                D = P.rover_influence_m - P.rover_margin_m
                f = np.clip(P.rover_gain_m_s * (D / max(d - P.rover_margin_m, 1e-9) - 1), 0, P.max_repulsion_m_s)
                ref[i] += f * np.array([x[i] - x[j], y[i] - y[j]]) / d
    assert_allclose(got, ref, atol=1e-9)


def test_vectorised_map_terms_match_loop_reference_at_cell_centres():
    rng = np.random.default_rng(4)
    rock, mine, swept = empty(80)
    rock[rng.integers(0, 80, 60), rng.integers(0, 80, 60)] = 1
    mine[rng.integers(0, 80, 15), rng.integers(0, 80, 15)] = 1
    f = build_field(rock, mine, swept, 1.0)
    x = rng.integers(0, 80, 300) + 0.5
    y = rng.integers(0, 80, 300) + 0.5
    c = repulsion_components(f, x, y, np.zeros(300), P)
    ref = repulsion_loop_reference(rock, mine, 1.0, x, y, P)
    got = c["rock"] + c["mine"]
    # the EDT picks the nearest cell by centre distance; the loop by box distance: ties may differ in
    # direction, never much in size
    close = np.all(np.abs(got - ref) < 1e-9, axis=1)
    assert close.mean() > 0.9
    mg, mr = np.hypot(*got.T), np.hypot(*ref.T)
    assert np.mean(np.abs(mg - mr) > 0.05 + 0.35 * mr) < 0.02


def test_nan_pose_gets_zero_and_total_is_capped():
    rock, mine, swept = empty()
    rock[10, 10] = 1
    f = build_field(rock, mine, swept, 1.0)
    r = repulsion(f, np.array([np.nan, 10.6]), np.array([1.0, 10.6]), np.zeros(2), P)
    assert np.all(r[0] == 0) and np.hypot(*r[1]) <= P.max_repulsion_m_s + 1e-9


def test_blend_rules():
    th = np.zeros(5)
    v_cmd = np.full(5, 2.0)
    w_cmd = np.full(5, 0.3)
    rep = np.array([[0, 0], [-1.0, 0], [-5.0, 0], [0, 0.5], [3.0, 0]])
    v, w = blend(v_cmd, w_cmd, th, rep, P)
    assert v[0] == 2.0 and w[0] == pytest.approx(0.3)                 # nothing to avoid
    assert v[1] == pytest.approx(1.0) and w[1] > 0                    # head-on: slow and slide left
    assert v[2] == 0.0 and w[2] > 0                                   # strong: stop, turn
    assert v[3] == 2.0 and w[3] > 0                                   # pushed left: turn left
    assert v[4] == 2.0 and w[4] == pytest.approx(0.0)                 # pushed from behind: never faster
    with pytest.raises(ValueError, match="agree on N"):
        blend(v_cmd, w_cmd, th, rep[:3], P)


def test_params_validated():
    with pytest.raises(ValueError, match="mine_margin_m"):
        AvoidanceParams(mine_margin_m=20.0)
    with pytest.raises(ValueError):
        AvoidanceParams(takeover_m_s=0)


def test_avoidance_does_not_import_sim():
    code = ("import sys, gcs.control.avoidance;"
            "bad = [m for m in sys.modules if m == 'sim' or m.startswith('sim.')]; assert not bad, bad")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert out.returncode == 0, out.stderr


# ------------------------------------------------------------------ closed loop

ROVER_R = 0.5


def drive_at(world: World, y_path=50.0, steps=420, dt=0.1, mine_world=False, seed=0):
    """One unicycle on the line y = y_path, eastwards, a crude path follower as the 'fuzzy' setpoint,
    repulsion from the GCS map (built from its own noisy sensors) and the live fan blended in."""
    rng = np.random.default_rng(seed)
    fan = DistanceFan(fov_rad=np.deg2rad(120), beam_count=15, max_range_m=15.0, noise_std_m=0.05)
    det = MineDetector(radius_m=3.0)
    m = OccupancyMap(GridSpec(world.size, 1.0), MapParams())
    limits = VehicleLimits(max_speed=3.0, max_turn_rate=1.0, max_accel=2.0)
    x, y, th, v = np.array([10.0]), np.array([y_path]), np.array([0.0]), np.array([0.0])
    field = build_field(m.rock, m.mine, m.swept, 1.0)
    min_rock, min_mine, track = np.inf, np.inf, []
    for _ in range(steps):
        r = fan_scan(world, fan, x, y, th, rng)
        ch = m.update_fan(x, y, th, r, fan.beam_angles_rad, fan.max_range_m)
        d, f, rr = nearest_mine_reports(detect_mines(world, det, x, y, th), 1)
        ch2 = m.update_detector(x, y, th, d, f, rr, det.radius_m)
        if len(ch) or np.any(d):
            field = build_field(m.rock, m.mine, m.swept, 1.0)
        v_cmd = np.array([2.0])
        w_cmd = -0.4 * (y - y_path) - 1.2 * wrap_angle(th)
        rep = repulsion(field, x, y, th, P, beam_ranges_m=r, beam_angles_rad=fan.beam_angles_rad,
                        beam_max_range_m=fan.max_range_m)
        vb, wb = blend(v_cmd, w_cmd, th, rep, P)
        v, w = limit_command(vb, wb, v, limits, dt)
        x, y, th = unicycle_step(x, y, th, v, w, dt)
        min_rock = min(min_rock, float(signed_distance(world, x, y)[0]) - ROVER_R)
        if len(world.mines):
            min_mine = min(min_mine, float(np.min(np.hypot(world.mines[:, 0] - x[0], world.mines[:, 1] - y[0]))))
        track.append((x[0], y[0]))
    return np.array(track), min_rock, min_mine


@pytest.mark.parametrize("rock", [
    dict(circles=[[40.0, 50.0, 4.0]]),                 # dead ahead
    dict(circles=[[40.0, 51.0, 3.0]]),                 # slightly left of the path
    dict(circles=[[40.0, 48.5, 5.0]]),                 # slightly right, bigger
    dict(polygons=(np.array([[38.0, 44.0], [46.0, 47.0], [45.0, 56.0], [41.0, 51.0], [37.0, 55.0]]),)),  # concave
])
def test_closed_loop_never_touches_a_rock_and_rejoins(rock):
    world = World(size=100.0, **rock)
    track, min_clear, _ = drive_at(world)
    print(f"min clearance {min_clear:.2f} m, final y {track[-1, 1]:.2f}")
    assert min_clear > 0.0
    assert track[-1, 0] > 60.0                          # got past it
    assert abs(track[-1, 1] - 50.0) < 1.0               # back on the path
    assert np.all((track > ROVER_R) & (track < 100 - ROVER_R))


def test_closed_loop_keeps_off_a_mine_on_the_path():
    world = World(size=100.0, mines=[[40.0, 50.0]])
    track, _, min_mine = drive_at(world, steps=520)
    print(f"min mine distance {min_mine:.2f} m")
    assert min_mine > 1.0
    assert track[-1, 0] > 60.0 and abs(track[-1, 1] - 50.0) < 1.0


@pytest.mark.parametrize("seed", range(5))
def test_closed_loop_random_rock_fields_no_contact(seed):
    from sim.world import RandomWorldSpec, random_world
    spec = RandomWorldSpec(size=100.0, rock_density_per_km2=2500, rock_radius=(1.5, 4.0), mine_count=4,
                           start_center=(10.0, 50.0), start_radius=6.0, border_clearance=5.0)
    world = random_world(spec, np.random.default_rng(100 + seed))
    track, min_clear, min_mine = drive_at(world, steps=420, seed=seed)
    print(f"seed {seed}: {world.rock_count} rocks, min rock clearance {min_clear:.2f} m, "
          f"min mine distance {min_mine:.2f} m, end x {track[-1, 0]:.1f}")
    assert min_clear > 0.0 and min_mine > ROVER_R
    assert np.all((track > ROVER_R) & (track < 100 - ROVER_R))
