"""OBSTACLE_DISTANCE and MINE_DETECTOR_SCAN through the sans-I/O codec: round
trips, ArduPilot's field semantics, and junk that is counted, never raised."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.codec import (
    OBSTACLE_DISTANCE_LEN,
    OBSTACLE_DISTANCE_UNKNOWN_CM,
    MavCodec,
    MineDetectorScan,
    ObstacleDistance,
)
from protocols.mavlink import fleet_v20 as d
from sim.sensors import DistanceFan


def pair():
    return (MavCodec(system_id=7, component_id=191),
            MavCodec(system_id=255, component_id=190, datagrams=True))


def one(rx: MavCodec, frame: bytes):
    ev = rx.feed(frame)
    assert len(ev) == 1, rx.counters
    return ev[0]


def test_round_trip_fan_layout_gives_the_fan_angles():
    fan = DistanceFan(fov_rad=math.radians(120), beam_count=15, max_range_m=20.0)
    off, inc = fan.obstacle_distance_layout()
    tx, rx = pair()
    r = np.array([0.0, 1.234, 5.0, np.nan, 19.99, 20.0, np.inf, 7.5, 8, 9, 10, 11, 12, 13, 14])
    ev = one(rx, tx.obstacle_distance(time_usec=123_456, ranges_m=r, angle_offset_deg=off, increment_deg=inc,
                                      min_distance_m=0.0, max_distance_m=20.0))
    assert isinstance(ev, ObstacleDistance)
    assert (ev.sysid, ev.compid, ev.time_usec) == (7, 191, 123_456)
    assert ev.frame == d.MAV_FRAME_BODY_FRD and ev.is_body_frame
    assert ev.max_distance_m == 20.0 and ev.min_distance_m == 0.0
    # ArduPilot reads round(360 / 8.571) = 42 slots; the 27 past the fan are unknown
    assert ev.ranges_m.shape == ev.beam_angles_rad.shape == (42,)
    assert np.all(np.isnan(ev.ranges_m[15:]))
    want = r.copy()
    want[6] = np.inf
    np.testing.assert_allclose(ev.ranges_m[:15], want, atol=0.005, equal_nan=True)
    assert ev.ranges_m[5] == 20.0            # a reading at max_distance is a reading
    np.testing.assert_allclose(ev.beam_angles_rad[:15], fan.beam_angles_rad, atol=1e-6)   # float32 increment_f
    assert not ev.ranges_m.flags.writeable and not ev.beam_angles_rad.flags.writeable
    assert rx.counters.invalid_beams == 0 and rx.counters.dropped == 0


def test_wire_fields_follow_common_xml():
    tx, _ = pair()
    frame = tx.obstacle_distance(time_usec=1, ranges_m=[1.0, np.inf, np.nan], angle_offset_deg=-10.0,
                                 increment_deg=10.0, min_distance_m=0.2, max_distance_m=12.0)
    m = d.MAVLink(None).decode(bytearray(frame))
    assert m.distances[:3] == [100, 1201, OBSTACLE_DISTANCE_UNKNOWN_CM]          # cm, max + 1, UINT16_MAX
    assert all(v == OBSTACLE_DISTANCE_UNKNOWN_CM for v in m.distances[3:])
    assert (m.min_distance, m.max_distance, m.increment, m.increment_f, m.angle_offset) == (20, 1200, 10, 10.0, -10.0)
    assert m.frame == d.MAV_FRAME_BODY_FRD and m.sensor_type == d.MAV_DISTANCE_SENSOR_LASER


def test_angle_sign_convention_clockwise_on_wire_ccw_in_event():
    # slot 0 at 90 deg clockwise (to the right) -> -pi/2 in the CCW world convention
    tx, rx = pair()
    ev = one(rx, tx.obstacle_distance(time_usec=0, ranges_m=[3.0, 3.0], angle_offset_deg=90.0, increment_deg=-45.0,
                                      min_distance_m=0, max_distance_m=10))
    np.testing.assert_allclose(ev.beam_angles_rad[:2], [-math.pi / 2, -math.pi / 4], atol=1e-7)
    assert np.all((ev.beam_angles_rad > -math.pi) & (ev.beam_angles_rad <= math.pi))


def test_legacy_uint8_increment_is_used_when_increment_f_is_zero():
    tx, rx = pair()
    ev = one(rx, tx.obstacle_distance_raw(increment=5, increment_f=0.0, distances=[250] * 72, max_distance=500))
    assert ev.increment_deg == 5.0 and ev.ranges_m.shape == (72,)
    np.testing.assert_allclose(ev.ranges_m, 2.5)


@pytest.mark.parametrize("fields", [
    dict(increment=0, increment_f=0.0),                 # ArduPilot: invalid increment
    dict(increment_f=math.nan),
    dict(angle_offset=math.inf),
    dict(increment_f=400.0),
    dict(max_distance=0),
    dict(max_distance=65535),
    dict(min_distance=600, max_distance=500),
])
def test_unusable_frames_are_counted_invalid(fields):
    tx, rx = pair()
    assert rx.feed(tx.obstacle_distance_raw(**fields)) == []
    assert rx.counters.invalid_value == 1 and rx.counters.events == 0


def test_impossible_single_readings_become_unknown_and_are_counted():
    tx, rx = pair()
    dist = [OBSTACLE_DISTANCE_UNKNOWN_CM] * 72
    dist[:5] = [10, 300, 2001, 2002, 60000]             # below min, ok, nothing, beyond, beyond
    ev = one(rx, tx.obstacle_distance_raw(distances=dist, min_distance=20, max_distance=2000, increment_f=5.0))
    np.testing.assert_array_equal(ev.ranges_m[:5], [np.nan, 3.0, np.inf, np.nan, np.nan])
    assert rx.counters.invalid_beams == 3 and rx.counters.invalid_value == 0


@pytest.mark.parametrize("kw", [
    dict(ranges_m=[-1.0]),
    dict(ranges_m=[0.1], min_distance_m=0.5),
    dict(ranges_m=[1.0] * 73),
    dict(ranges_m=[1.0] * 10, increment_deg=90.0),     # 4 slots only
    dict(increment_deg=0.0),
    dict(increment_deg=math.nan),
    dict(max_distance_m=0.0),
    dict(max_distance_m=700.0),
])
def test_encoder_raises_for_what_we_must_not_send(kw):
    tx, _ = pair()
    args = dict(time_usec=0, ranges_m=[1.0], angle_offset_deg=0.0, increment_deg=5.0, min_distance_m=0.0,
                max_distance_m=20.0)
    args.update(kw)
    with pytest.raises(ValueError):
        tx.obstacle_distance(**args)


def test_mine_detector_scan_round_trip_and_junk():
    tx, rx = pair()
    ev = one(rx, tx.mine_detector_scan(time_boot_ms=99, detector_radius_m=1.5, detected=True, forward_m=0.5,
                                       right_m=-0.25))
    assert isinstance(ev, MineDetectorScan)
    assert (ev.detected, ev.forward_m, ev.right_m, ev.detector_radius_m, ev.compid) == (True, 0.5, -0.25, 1.5, 191)
    ev = one(rx, tx.mine_detector_scan(time_boot_ms=100, detector_radius_m=1.5, detected=False))
    assert not ev.detected and math.isnan(ev.forward_m)
    for bad in (dict(detected=2), dict(detected=1, forward_m=math.nan, right_m=0.0),
                dict(detector_radius_m=-1.0), dict(detector_radius_m=math.inf)):
        assert rx.feed(tx.mine_detector_scan_raw(**bad)) == []
    assert rx.counters.invalid_value == 4


u16 = st.integers(0, 65535)


@settings(max_examples=200, deadline=None)
@given(distances=st.lists(u16, min_size=72, max_size=72), increment=st.integers(0, 255),
       increment_f=st.floats(allow_nan=True, allow_infinity=True, width=32),
       angle_offset=st.floats(allow_nan=True, allow_infinity=True, width=32),
       min_distance=u16, max_distance=u16, frame=st.integers(0, 255), sensor_type=st.integers(0, 255))
def test_any_field_values_decode_to_a_sane_event_or_a_count(distances, increment, increment_f, angle_offset,
                                                            min_distance, max_distance, frame, sensor_type):
    tx, rx = pair()
    ev = rx.feed(tx.obstacle_distance_raw(
        distances=distances, increment=increment, increment_f=increment_f, angle_offset=angle_offset,
        min_distance=min_distance, max_distance=max_distance, frame=frame, sensor_type=sensor_type))
    c = rx.counters
    assert len(ev) + c.invalid_value == 1
    if ev:
        e = ev[0]
        n = e.ranges_m.shape[0]
        assert 1 <= n <= OBSTACLE_DISTANCE_LEN and e.beam_angles_rad.shape == (n,)
        assert np.all(np.isfinite(e.beam_angles_rad))
        assert np.all((e.beam_angles_rad > -math.pi - 1e-12) & (e.beam_angles_rad <= math.pi + 1e-12))
        r = e.ranges_m
        finite = np.isfinite(r)
        assert np.all((r[finite] >= e.min_distance_m - 1e-9) & (r[finite] <= e.max_distance_m + 1e-9))
        assert not np.any(np.isneginf(r))


@settings(max_examples=200, deadline=None)
@given(junk=st.binary(max_size=600), cut=st.integers(0, 200))
def test_junk_and_cut_sensor_frames_never_raise(junk, cut):
    tx, rx = pair()
    good = tx.obstacle_distance(time_usec=5, ranges_m=[1.0, 2.0], angle_offset_deg=0, increment_deg=5,
                                min_distance_m=0, max_distance_m=20)
    scan = tx.mine_detector_scan(time_boot_ms=1, detector_radius_m=1.0, detected=False)
    rx.feed(junk)
    rx.feed(good[:cut] + junk[:50])
    ev = rx.feed(junk[:0] + good + scan)
    assert [type(e) for e in ev] == [ObstacleDistance, MineDetectorScan]


@settings(max_examples=100, deadline=None)
@given(r=st.lists(st.one_of(st.floats(0.0, 30.0), st.just(math.nan), st.just(math.inf)), min_size=1, max_size=72),
       offset=st.floats(-180, 180), inc=st.floats(0.5, 5.0))
def test_encode_decode_round_trip_property(r, offset, inc):
    tx, rx = pair()
    ev = one(rx, tx.obstacle_distance(time_usec=1, ranges_m=r, angle_offset_deg=offset, increment_deg=inc,
                                      min_distance_m=0.0, max_distance_m=20.0))
    r = np.asarray(r)
    got = ev.ranges_m[: r.size]
    want = np.where(np.round(r * 100) > 2000, np.inf, r)
    np.testing.assert_allclose(got, want, atol=0.005 + 1e-9, equal_nan=True)
    cw = np.deg2rad(np.float32(offset) + np.arange(r.size) * np.float32(inc))
    err = np.angle(np.exp(1j * (ev.beam_angles_rad[: r.size] + cw)))
    assert np.max(np.abs(err)) < 1e-5
