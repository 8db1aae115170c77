import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim.sensors import DistanceFan, MineDetector, cast_rays, detect_mines, fan_scan, nearest_mine_reports
from sim.world import World, signed_distance

SQUARE = np.array([[60.0, 40.0], [70.0, 40.0], [70.0, 60.0], [60.0, 60.0]])


def test_ray_circle_analytic():
    w = World(size=100, circles=[[50, 50, 5]])
    # straight at it, offset by 3 (chord), and a miss going the other way
    r = cast_rays(w, [30.0, 30.0, 30.0], [50.0, 53.0, 50.0], [0.0, 0.0, np.pi], 100.0, include_border=False)
    assert_allclose(r, [15.0, 20.0 - 4.0, 100.0], atol=1e-9)


def test_ray_polygon_and_border_analytic():
    w = World(size=100, polygons=(SQUARE,))
    ang = np.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 4])
    r = cast_rays(w, np.full(4, 50.0), np.full(4, 50.0), ang, 200.0)
    assert_allclose(r, [10.0, 50.0, 50.0, 50.0 * np.sqrt(2)], atol=1e-9)
    # range clipping: max range 5 sees nothing
    assert_allclose(cast_rays(w, [50.0], [50.0], [0.0], 5.0), [5.0])


def test_concave_polygon_notch():
    # U open to +y; a ray down the notch hits the notch floor, not the arms' top
    U = np.array([[30, 10], [40, 10], [40, 20], [37, 20], [37, 15], [33, 15], [33, 20], [30, 20]], dtype=float)
    w = World(size=100, polygons=(U,))
    r = cast_rays(w, [35.0, 31.5], [30.0, 30.0], [-np.pi / 2, -np.pi / 2], 100.0)
    assert_allclose(r, [15.0, 10.0], atol=1e-9)


def test_origin_inside_rock_reads_zero():
    w = World(size=100, circles=[[20, 20, 3]], polygons=(SQUARE,))
    assert_allclose(cast_rays(w, [20.0, 65.0], [20.0, 50.0], [0.3, 1.0], 30.0), [0.0, 0.0])


@settings(max_examples=60, deadline=None)
@given(st.floats(5, 95), st.floats(5, 95), st.floats(-np.pi, np.pi))
def test_ray_hit_point_lies_on_a_surface(ox, oy, a):
    w = World(size=100, circles=[[50, 50, 8], [20, 80, 4]], polygons=(SQUARE,))
    if signed_distance(w, np.array([ox]), np.array([oy]))[0] <= 0:
        return
    r = cast_rays(w, [ox], [oy], [a], 500.0)[0]
    hx, hy = ox + r * np.cos(a), oy + r * np.sin(a)
    on_rock = abs(signed_distance(w, np.array([hx]), np.array([hy]))[0]) < 1e-6
    on_border = min(abs(hx), abs(hy), abs(100 - hx), abs(100 - hy)) < 1e-6
    assert on_rock or on_border
    # nothing is hit before: all samples along the ray are in free space
    t = np.linspace(0, r, 200)[:-1]
    assert np.all(signed_distance(w, ox + t * np.cos(a), oy + t * np.sin(a)) > -1e-9)


def test_fan_layout_and_vectorised_shapes():
    fan = DistanceFan(fov_rad=np.deg2rad(90), beam_count=7, max_range_m=30)
    a = fan.beam_angles_rad
    assert a[0] == pytest.approx(np.pi / 4) and a[-1] == pytest.approx(-np.pi / 4)  # left to right
    off, inc = fan.obstacle_distance_layout()
    assert off == pytest.approx(-45.0) and inc == pytest.approx(15.0)
    w = World(size=100, circles=[[50, 50, 5]])
    r = fan_scan(w, fan, [30.0, 30.0, 90.0], [50.0, 50.0, 50.0], [0.0, np.pi, 0.0])
    assert r.shape == (3, 7)
    assert r[0, 3] == pytest.approx(15.0)            # centre beam at the rock
    assert r[1, 3] == pytest.approx(30.0)            # facing away, border at 30 = max range
    assert r[2, 3] == pytest.approx(10.0)            # border ahead
    full = DistanceFan(fov_rad=2 * np.pi, beam_count=8)
    assert len(np.unique(np.round(np.mod(full.beam_angles_rad, 2 * np.pi), 9))) == 8


def test_fan_noise_seeded_and_clipped():
    w = World(size=100, circles=[[50, 50, 5]])
    fan = DistanceFan(fov_rad=np.pi, beam_count=9, max_range_m=20, noise_std_m=0.5, outlier_prob=0.1)
    x = np.full(200, 30.0)
    y = np.linspace(40, 60, 200)
    th = np.zeros(200)
    a = fan_scan(w, fan, x, y, th, np.random.default_rng(5))
    b = fan_scan(w, fan, x, y, th, np.random.default_rng(5))
    assert_allclose(a, b)
    assert a.min() >= 0 and a.max() <= 20
    exact = fan_scan(w, DistanceFan(fov_rad=np.pi, beam_count=9, max_range_m=20), x, y, th)
    ret = exact < 20
    err = (a - exact)[ret & (np.abs(a - exact) < 3)]
    assert 0.3 < err.std() < 0.7
    with pytest.raises(ValueError, match="Generator"):
        fan_scan(w, fan, x, y, th)


def test_mine_detector_body_frame():
    w = World(size=100, mines=[[20, 20], [50, 50]])
    det = MineDetector(radius_m=2.0)
    x = np.array([19.0, 21.0, 50.0, 80.0])
    y = np.array([20.0, 21.0, 48.5, 80.0])
    th = np.array([0.0, np.pi / 2, np.pi, 0.0])
    d = detect_mines(w, det, x, y, th)
    got = {int(r): (f, rt) for r, f, rt in zip(d.rover, d.forward_m, d.right_m)}
    assert set(got) == {0, 1, 2}
    assert_allclose(got[0], (1.0, 0.0), atol=1e-12)    # straight ahead
    assert_allclose(got[1], (-1.0, -1.0), atol=1e-12)  # facing north: mine is behind, to the left
    assert_allclose(got[2], (0.0, 1.5), atol=1e-12)    # facing west: north is to the right
    detected, f, r = nearest_mine_reports(d, 4)
    assert list(detected) == [1, 1, 1, 0] and np.isnan(f[3]) and np.isnan(r[3])


def test_nearest_report_picks_nearest():
    w = World(size=100, mines=[[21.5, 20], [20.5, 20]])
    d = detect_mines(w, MineDetector(2.0), [20.0], [20.0], [0.0])
    detected, f, r = nearest_mine_reports(d, 1)
    assert detected[0] == 1 and f[0] == pytest.approx(0.5)


def test_culled_fans_equal_brute_force_rays():
    from sim.sensors import cast_fans
    from sim.world import RandomWorldSpec, random_world
    rng = np.random.default_rng(8)
    w = random_world(RandomWorldSpec(size=150, rock_density_per_km2=3000, mine_count=0), rng)
    x, y = rng.uniform(0, 150, 200), rng.uniform(0, 150, 200)
    a = rng.uniform(-np.pi, np.pi, (200, 9))
    fast = cast_fans(w, x, y, a, 12.0)
    slow = cast_rays(w, np.repeat(x, 9), np.repeat(y, 9), a.ravel(), 12.0).reshape(200, 9)
    assert_allclose(fast, slow, atol=1e-9)
    assert (fast < 12.0).mean() > 0.2
