"""Codec: round trips, drop counters, and hypothesis streams of junk."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import profile as P
from protocols.codec import (
    Attitude,
    CommandAck,
    CommandLong,
    GlobalPosition,
    Heartbeat,
    LocalPosition,
    MavCodec,
    MineDetectorScan,
    PositionTargetLocalNed,
    SetMode,
    StatusText,
    SysStatus,
)

ROOT = Path(__file__).resolve().parents[1]


def gcs() -> MavCodec:
    return MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID)


def rover(sysid: int = 1, **kw) -> MavCodec:
    return MavCodec(system_id=sysid, component_id=P.AUTOPILOT_COMPONENT_ID, **kw)


def test_mavutil_is_never_imported_and_environment_untouched():
    code = (
        "import os, sys; env = dict(os.environ); "
        "import protocols.codec, protocols.keys, protocols.frames, protocols.profile; "
        "assert 'pymavlink.mavutil' not in sys.modules; assert dict(os.environ) == env"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_the_codec_package_keeps_every_public_name_one_concern_per_module():
    import protocols.codec as C
    from protocols.codec.encode_gcs import GcsEncoder
    from protocols.codec.encode_rover import RoverEncoder

    assert all(hasattr(C, name) for name in C.__all__) and len(C.__all__) == 22  # + ParamValue, EkfStatus (issue 9)
    assert C.MavCodec.__module__ == "protocols.codec.mavcodec"
    assert {t.__module__ for t in C.EVENT_TYPES} == {"protocols.codec.events"}
    assert hasattr(GcsEncoder, "setpoint") and not hasattr(GcsEncoder, "global_position_int")
    assert hasattr(RoverEncoder, "global_position_int") and not hasattr(RoverEncoder, "setpoint")
    assert issubclass(C.MavCodec, GcsEncoder) and issubclass(C.MavCodec, RoverEncoder)


def test_commands_round_trip():
    g, r = gcs(), rover(7)
    data = (
        g.arm(target_system=7)
        + g.do_set_mode(target_system=7, mode=P.RoverMode.GUIDED)
        + g.set_mode(target_system=7, mode=P.RoverMode.HOLD)
        + g.set_message_interval(target_system=7, message_id=P.MSG_ID_LOCAL_POSITION_NED, interval_s=0.2)
        + g.setpoint(target_system=7, forward_m_s=-1.25, yaw_rate_rad_s=0.5, time_boot_ms=2**32 + 5)
    )
    ev = r.feed(data)
    assert [type(e) for e in ev] == [CommandLong, CommandLong, SetMode, CommandLong, PositionTargetLocalNed]
    assert ev[0].command == 400 and ev[0].params[0] == 1.0 and ev[0].sysid == 255 and ev[0].compid == 190
    assert ev[1].command == 176 and ev[1].params[:2] == (1.0, 15.0)
    assert ev[2].custom_mode == 4 and ev[2].base_mode & P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert ev[3].command == 511 and ev[3].params[:2] == (32.0, 200000.0)
    sp = ev[4]
    assert sp.is_speed_turn_rate and sp.type_mask == 0x5C7 and sp.coordinate_frame == 8
    assert sp.forward_m_s == pytest.approx(-1.25) and sp.yaw_rate_rad_s == pytest.approx(0.5)
    assert sp.time_boot_ms == 5
    assert r.counters.events == 5 and r.counters.dropped == 0


def test_telemetry_round_trip():
    g, r = gcs(), rover(3)
    data = (
        r.rover_heartbeat(mode=P.RoverMode.GUIDED, armed=True)
        + r.global_position_int(time_boot_ms=10, lat_deg=-35.3632621, lon_deg=149.1652374, alt_m=584.0,
                                relative_alt_m=0.0, vn_m_s=1.0, ve_m_s=-2.0, vd_m_s=0.0, heading_rad=math.radians(270))
        + r.local_position_ned(time_boot_ms=11, north_m=1.0, east_m=2.0, down_m=0.0, vn_m_s=0.1, ve_m_s=0.2, vd_m_s=0.0)
        + r.attitude(time_boot_ms=12, roll_rad=0.0, pitch_rad=0.0, yaw_rad=-1.0, roll_rate_rad_s=0.0,
                     pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.25)
        + r.sys_status(voltage_v=12.6, battery_remaining_pct=80)
        + r.statustext(severity=P.MAV_SEVERITY_WARNING, text="target not received last 3secs, stopping")
        + r.command_ack(command=400, result=P.MavResult.DENIED, target_system=255, target_component=190)
        + r.mine_detector_scan(time_boot_ms=13, detector_radius_m=1.5, detected=True, forward_m=0.5, right_m=-0.25)
    )
    ev = g.feed(data)
    assert [type(e) for e in ev] == [Heartbeat, GlobalPosition, LocalPosition, Attitude, SysStatus, StatusText,
                                     CommandAck, MineDetectorScan]
    hb, gp, lp, at, ss, tx, ack, mine = ev
    assert hb.armed and hb.is_rover and hb.custom_mode == 15 and hb.sysid == 3
    assert gp.lat_deg == pytest.approx(-35.3632621, abs=1e-7) and gp.ve_m_s == -2.0
    assert gp.heading_rad == pytest.approx(math.radians(270), abs=1e-3)
    assert (lp.north_m, lp.east_m) == (1.0, 2.0)
    assert at.yaw_rad == pytest.approx(-1.0) and at.yaw_rate_rad_s == 0.25
    assert ss.voltage_v == pytest.approx(12.6) and ss.battery_remaining_pct == 80
    assert tx.text.startswith("target not received")
    assert ack.result == P.MavResult.DENIED and ack.command == 400
    assert mine.detected and mine.forward_m == 0.5 and mine.right_m == -0.25


def test_mine_scan_without_detection_carries_nan():
    g, r = gcs(), rover(2)
    (scan,) = g.feed(r.mine_detector_scan(time_boot_ms=1, detector_radius_m=2.0, detected=False))
    assert not scan.detected and math.isnan(scan.forward_m) and math.isnan(scan.right_m)


def test_sequence_numbers_advance_per_codec():
    g = gcs()
    a, b = g.gcs_heartbeat(), g.gcs_heartbeat()
    assert a[4] == 0 and b[4] == 1  # MAVLink 2 header byte 4 is seq


def test_frames_for_another_target_are_dropped_and_counted():
    g, r = gcs(), rover(1)
    ev = r.feed(g.arm(target_system=2) + g.setpoint(target_system=3, forward_m_s=1, yaw_rate_rad_s=0)
                + g.command_long(target_system=0, command=400, params=(1,)))  # broadcast is accepted
    assert len(ev) == 1 and ev[0].target_system == 0
    assert r.counters.other_target == 2


def test_multi_vehicle_link_accepts_all_its_targets():
    g = gcs()
    r = MavCodec(system_id=1, component_id=1, accept_targets={1, 2, 3})
    ev = r.feed(b"".join(g.arm(target_system=s) for s in (1, 2, 3, 4)))
    assert [e.target_system for e in ev] == [1, 2, 3]
    assert r.counters.other_target == 1


@pytest.mark.parametrize(
    "fields",
    [
        dict(vx=math.nan),
        dict(vy=math.inf),
        dict(yaw_rate=math.nan),
        dict(vx=P.SETPOINT_MAX_SPEED_M_S + 1),
        dict(yaw_rate=-(P.SETPOINT_MAX_YAW_RATE_RAD_S + 1)),
        dict(type_mask=0b0101_1111_1000, x=math.nan),  # position used, NaN
    ],
)
def test_nan_and_out_of_range_setpoints_are_dropped_and_counted(fields):
    g, r = gcs(), rover(1)
    bad = g.position_target_raw(target_system=1, **fields)
    good = g.setpoint(target_system=1, forward_m_s=1.0, yaw_rate_rad_s=0.1)
    ev = r.feed(bad + good)
    assert len(ev) == 1 and ev[0].vx_m_s == 1.0
    assert r.counters.invalid_value == 1


def test_nan_in_ignored_fields_is_fine():
    g, r = gcs(), rover(1)
    (sp,) = r.feed(g.position_target_raw(target_system=1, x=math.nan, afx=math.nan, yaw=math.nan, vx=1.0))
    assert sp.is_speed_turn_rate and r.counters.invalid_value == 0


def test_we_refuse_to_encode_junk():
    g = gcs()
    with pytest.raises(ValueError, match="forward_m_s"):
        g.setpoint(target_system=1, forward_m_s=math.nan, yaw_rate_rad_s=0.0)
    with pytest.raises(ValueError, match="yaw_rate_rad_s"):
        g.setpoint(target_system=1, forward_m_s=0.0, yaw_rate_rad_s=100.0)
    with pytest.raises(ValueError, match="target_system"):
        g.arm(target_system=300)
    with pytest.raises(ValueError, match="system_id"):
        MavCodec(system_id=-1, component_id=1)


def test_bad_crc_is_counted_and_following_frames_survive():
    g, r = gcs(), rover(1)
    frame = bytearray(g.arm(target_system=1))
    frame[-1] ^= 0xFF
    ev = r.feed(bytes(frame) + g.arm(target_system=1))
    assert len(ev) == 1 and r.counters.bad_crc == 1


def test_unknown_message_id_is_counted():
    g, r = gcs(), rover(1)
    hb = bytearray(g.gcs_heartbeat())
    hb[7:10] = (0x12, 0x34, 0x56)  # msgid 0x563412: in no dialect
    ev = r.feed(bytes(hb) + g.gcs_heartbeat())
    assert len(ev) == 1 and r.counters.unknown_id == 1


def test_valid_messages_outside_the_profile_are_ignored_and_counted_by_type():
    from protocols.mavlink import fleet_v20 as d

    g, r = gcs(), rover(1)
    mav = d.MAVLink(None, 255, 190)
    raw = bytes(d.MAVLink_param_request_list_message(1, 1).pack(mav))
    assert r.feed(raw) == []
    assert r.counters.ignored == 1 and r.ignored_types == {"PARAM_REQUEST_LIST": 1}


def test_datagram_mode_drops_a_truncated_tail_without_poisoning_the_next_datagram():
    g = gcs()
    r = rover(1, datagrams=True)
    frame = g.arm(target_system=1)
    assert r.feed(frame[:-4]) == []
    assert r.counters.truncated == 1 and r.pending_bytes == 0
    assert len(r.feed(frame)) == 1


def test_stream_mode_joins_frames_split_across_feeds():
    g, r = gcs(), rover(1)
    data = g.arm(target_system=1) + g.setpoint(target_system=1, forward_m_s=1, yaw_rate_rad_s=0)
    got = []
    for i in range(len(data)):
        got += r.feed(data[i : i + 1])
    assert len(got) == 2 and r.counters.dropped == 0


def test_junk_counters_with_stray_frame_start():
    g = gcs()
    r = rover(1, datagrams=True)
    ev = r.feed(b"\x00\x11garbage\xfd\x10xyz" + g.arm(target_system=1))
    assert len(ev) == 1
    c = r.counters
    assert c.garbage_bytes > 0 and c.truncated + c.bad_crc + c.bad_frame >= 1


# ---------------------------------------------------------------- property tests

_slow = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _valid_frames(g: MavCodec) -> list[bytes]:
    return [
        g.arm(target_system=1),
        g.setpoint(target_system=1, forward_m_s=0.5, yaw_rate_rad_s=-0.1),
        g.gcs_heartbeat(),
        g.set_mode(target_system=1, mode=15),
    ]


@_slow
@given(st.lists(st.binary(max_size=300), max_size=8), st.booleans())
def test_arbitrary_bytes_never_raise(chunks, datagrams):
    r = rover(1, datagrams=datagrams)
    before = r.counters
    total = 0
    for c in chunks:
        total += len(r.feed(c))
    after = r.counters
    for name in before.as_dict():
        assert after.as_dict()[name] >= before.as_dict()[name]
    assert after.events == total


_frame_starts = st.sampled_from([b"\xfd", b"\xfe"])


@_slow
@given(
    st.lists(st.one_of(st.binary(max_size=40), _frame_starts, st.integers(0, 3)), max_size=12),
)
def test_junk_interleaved_with_valid_frames_never_raises(parts):
    g = gcs()
    frames = _valid_frames(g)
    r = rover(1)
    data = b"".join(frames[p] if isinstance(p, int) else p for p in parts)
    r.feed(data)
    r.feed(b"".join(frames))  # and the codec is still usable afterwards


@_slow
@given(st.binary(max_size=200).filter(lambda b: b"\xfd" not in b and b"\xfe" not in b), st.integers(1, 4))
def test_garbage_without_frame_starts_loses_no_valid_frame(junk, n):
    g = gcs()
    r = rover(1)
    frames = _valid_frames(g)[:n]
    ev = r.feed(junk + b"".join(frames) + junk)
    assert len(ev) == n
    assert r.counters.garbage_bytes == 2 * len(junk)


@_slow
@given(st.integers(0, 3), st.data())
def test_truncated_and_corrupted_frames_are_counted_never_raised(which, data):
    g = gcs()
    frame = bytearray(_valid_frames(g)[which])
    cut = data.draw(st.integers(1, len(frame) - 1))
    flip = data.draw(st.integers(1, len(frame) - 1))
    corrupted = bytearray(frame)
    corrupted[flip] ^= data.draw(st.integers(1, 255))
    r = rover(1, datagrams=True)
    r.feed(bytes(frame[:cut]))
    assert r.counters.truncated + r.counters.garbage_bytes > 0
    ev = r.feed(bytes(corrupted))
    c = r.counters
    if not ev:  # a flipped byte is detected unless it turned the frame into another valid one
        assert c.bad_crc + c.bad_frame + c.truncated + c.unknown_id + c.garbage_bytes + c.other_target > 0
    assert len(r.feed(bytes(frame))) == 1
