"""World <-> MAVLink mapping: conventions and round trips (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.frames import METRES_PER_DEG_LAT, WorldFrame, theta_to_yaw_ned, yaw_ned_to_theta

coords = st.floats(-5000, 5000, allow_nan=False)
angles = st.floats(-20, 20, allow_nan=False)
frames = st.builds(
    WorldFrame,
    home_lat_deg=st.floats(-80, 80),
    home_lon_deg=st.floats(-179, 179),
    home_alt_m=st.floats(-100, 3000),
    metres_per_unit=st.floats(0.01, 100),
)


def ang_close(a, b, tol=1e-9):
    d = (a - b + math.pi) % (2 * math.pi) - math.pi
    return abs(d) < tol


def test_conventions_written_down():
    f = WorldFrame(home_lat_deg=48.0, home_lon_deg=11.0, metres_per_unit=2.0)
    # theta 0 faces east: NED yaw 90 deg; theta pi/2 faces north: yaw 0.
    assert theta_to_yaw_ned(0.0) == pytest.approx(math.pi / 2)
    assert theta_to_yaw_ned(math.pi / 2) == pytest.approx(0.0)
    assert theta_to_yaw_ned(math.pi) == pytest.approx(-math.pi / 2)
    # world x = east, y = north, scaled to metres
    n, e, _ = f.world_to_ned(3.0, 5.0, 0.0)
    assert (n, e) == (10.0, 6.0)
    # CCW world turn is a negative (left) NED yaw rate; speed scales
    assert f.command_to_mavlink(1.5, 0.2) == (3.0, -0.2)
    # north of home has a larger latitude, east a larger longitude
    lat, lon, _ = f.world_to_global(0.0, 1000.0, 0.0)
    assert lat == pytest.approx(48.0 + 2000.0 / METRES_PER_DEG_LAT) and lon == 11.0
    lat, lon, _ = f.world_to_global(1000.0, 0.0, 0.0)
    assert lat == 48.0 and lon > 11.0
    # moving at theta = pi/2 (north) is all vn
    vn, ve = f.velocity_to_ned(1.0, math.pi / 2)
    assert vn == pytest.approx(2.0) and ve == pytest.approx(0.0, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(frames, coords, coords, angles)
def test_world_to_ned_round_trip(f, x, y, th):
    n, e, yaw = f.world_to_ned(x, y, th)
    x2, y2, th2 = f.ned_to_world(n, e, yaw)
    assert x2 == pytest.approx(x, abs=1e-9) and y2 == pytest.approx(y, abs=1e-9)
    assert ang_close(th2, th)


@settings(max_examples=200, deadline=None)
@given(frames, coords, coords, angles)
def test_ned_to_world_round_trip(f, n, e, yaw):
    x, y, th = f.ned_to_world(n, e, yaw)
    n2, e2, yaw2 = f.world_to_ned(x, y, th)
    assert n2 == pytest.approx(n, abs=1e-9) and e2 == pytest.approx(e, abs=1e-9)
    assert ang_close(yaw2, yaw)


@settings(max_examples=200, deadline=None)
@given(frames, coords, coords, angles)
def test_world_to_global_round_trip(f, x, y, th):
    lat, lon, yaw = f.world_to_global(x, y, th)
    x2, y2, th2 = f.global_to_world(lat, lon, yaw)
    tol_units = 1e-6 / f.metres_per_unit + 1e-9 * max(1.0, abs(x), abs(y))
    assert x2 == pytest.approx(x, abs=tol_units) and y2 == pytest.approx(y, abs=tol_units)
    assert ang_close(th2, th)


@settings(max_examples=200, deadline=None)
@given(frames, st.floats(-1, 1), st.floats(-1, 1))
def test_global_to_world_round_trip(f, dlat, dlon):
    lat, lon = f.home_lat_deg + dlat * 0.05, f.home_lon_deg + dlon * 0.05
    x, y, _ = f.global_to_world(lat, lon, 0.0)
    lat2, lon2, _ = f.world_to_global(x, y, 0.0)
    assert lat2 == pytest.approx(lat, abs=1e-10) and lon2 == pytest.approx(lon, abs=1e-10)


@settings(max_examples=200, deadline=None)
@given(frames, st.floats(-20, 20), st.floats(-3, 3))
def test_command_round_trip_both_ways(f, v, w):
    fwd, yr = f.command_to_mavlink(v, w)
    assert f.mavlink_to_command(fwd, yr) == pytest.approx((v, w))
    assert f.command_to_mavlink(*f.mavlink_to_command(v, w)) == pytest.approx((v, w))


@given(angles)
def test_heading_conversions_are_inverse(th):
    assert ang_close(yaw_ned_to_theta(theta_to_yaw_ned(th)), th)


def test_vectorised_over_the_fleet():
    f = WorldFrame(home_lat_deg=10.0, home_lon_deg=20.0)
    x = np.array([0.0, 1.0, 2.0])
    y = np.array([5.0, 6.0, 7.0])
    th = np.array([0.0, 1.0, -3.0])
    lat, lon, yaw = f.world_to_global(x, y, th)
    assert lat.shape == lon.shape == yaw.shape == (3,)
    x2, y2, th2 = f.global_to_world(lat, lon, yaw)
    np.testing.assert_allclose(x2, x, atol=1e-7)
    np.testing.assert_allclose(y2, y, atol=1e-7)


def test_ardupilot_scale_matches_a_known_offset():
    # ArduPilot Location::offset: 1e-7 deg latitude = 0.011131884502145034 m
    f = WorldFrame(home_lat_deg=0.0, home_lon_deg=0.0)
    lat, lon = f.ned_to_latlon(0.011131884502145034, 0.011131884502145034)
    assert lat == pytest.approx(1e-7) and lon == pytest.approx(1e-7)


@pytest.mark.parametrize(
    "kw, word",
    [
        (dict(metres_per_unit=0.0), "metres_per_unit"),
        (dict(metres_per_unit=math.nan), "metres_per_unit"),
        (dict(home_lat_deg=91.0), "home_lat_deg"),
        (dict(home_lon_deg=200.0), "home_lon_deg"),
    ],
)
def test_bad_frames_rejected(kw, word):
    with pytest.raises(ValueError, match=word):
        WorldFrame(**kw)
