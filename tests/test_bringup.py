"""The bring-up the firmware expects (issue 9 item 4), against the in-memory simulated rovers and
in the fleet core: GUIDED before arming (never armed outside GUIDED while the vehicle is not
ready), the vehicle's own refusals in status and log, the parameter checks, EKF readiness."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs.fleet.bringup import Action, Input, Phase, transition
from gcs.fleet.vehicle import REQUESTED, VehicleView, param_conflicts
from gcs.fleet.wire import encode_send
from protocols import profile as P
from protocols.codec import EkfStatus, MavCodec, ParamValue
from test_station import StationPair as Pair


def _states(pair):
    return [pair.rovers.state_of(s) for s in (1, 2, 3)]


def test_guided_comes_before_arming_and_refusals_are_the_vehicles_words(caplog):
    """Vehicles without a position estimate (the EKF settling): the GCS puts them in GUIDED, asks to
    arm, is refused, and says so; no rover is ever armed outside GUIDED; ready -> ACTIVE."""
    pair = Pair()
    pair.rovers.position_ok[:] = False
    armed_outside_guided = 0
    with caplog.at_level(logging.INFO, logger="gcs.fleet"):
        while pair.t < 4.0:
            pair.step()
            armed_outside_guided += sum(armed and mode is not P.RoverMode.GUIDED for mode, armed in _states(pair))
        assert [pair.fleet.phase_of(i) for i in range(3)] == [Phase.ARMING] * 3
        assert _states(pair) == [(P.RoverMode.GUIDED, False)] * 3
        st = pair.fleet.status(pair.t)["rovers"][1]
        assert st["waiting_for"] == "vehicle refused arm: result 4 FAILED (PreArm: Need Position Estimate)"
        assert st["vehicle"]["refusal"] == "vehicle refused arm: result 4 FAILED"
        text = caplog.text
        assert "vehicle refused arm: result 4 FAILED (PreArm: Need Position Estimate)" in text
        assert "no answer while arming" not in text  # it did answer
        # one log line per change of answer, not one per retry
        assert text.count("vehicle refused arm") == 3
        pair.rovers.position_ok[:] = True
        while pair.t < 7.0:
            pair.step()
            armed_outside_guided += sum(armed and mode is not P.RoverMode.GUIDED for mode, armed in _states(pair))
    assert [pair.fleet.phase_of(i) for i in range(3)] == [Phase.ACTIVE] * 3
    assert armed_outside_guided == 0
    assert pair.fleet.status(pair.t)["rovers"][1]["waiting_for"] is None


def test_the_old_order_would_arm_in_hold_while_waiting():
    """The check above can fail: with arming first (the old table) the same vehicles end armed
    outside GUIDED, refused GUIDED while their position is missing."""
    from gcs.fleet import bringup

    old = dict(bringup.TABLE)
    try:
        bringup.TABLE[Phase.REQUEST_STREAMS, Input.STREAMS_DONE] = (Action.ARM, Phase.ARMING)
        bringup.TABLE[Phase.ARMING, Input.ARM_ACCEPTED] = (Action.SET_GUIDED, Phase.SET_GUIDED)
        bringup.TABLE[Phase.SET_GUIDED, Input.GUIDED_ACCEPTED] = (Action.START_COMMANDING, Phase.ACTIVE)
        pair = Pair()
        pair.rovers.position_ok[:] = False
        pair.run(3.0)
        assert _states(pair) == [(P.RoverMode.HOLD, True)] * 3  # armed, GUIDED refused
        assert pair.fleet.status(pair.t)["rovers"][0]["waiting_for"] == "vehicle refused GUIDED: result 4 FAILED"
    finally:
        bringup.TABLE.clear()
        bringup.TABLE.update(old)


def test_wait_ready_until_the_ekf_reports_a_position():
    pair = Pair()
    f = pair.fleet
    for i in range(3):  # the vehicles send EKF_STATUS_REPORT: no absolute position yet
        f.on_event(i, EkfStatus(i + 1, 1, 0x0F, 0.1, 0.1), 0.0)
    pair.run(3.0)
    assert [f.phase_of(i) for i in range(3)] == [Phase.WAIT_READY] * 3
    assert _states(pair) == [(P.RoverMode.GUIDED, False)] * 3
    assert f.status(pair.t)["rovers"][0]["waiting_for"] == (
        "EKF has no absolute horizontal position yet (EKF_STATUS_REPORT flags 0xf)")
    for i in range(3):
        f.on_event(i, EkfStatus(i + 1, 1, 0x1F, 0.1, 0.1), pair.t)
    pair.run(5.0)
    assert [f.phase_of(i) for i in range(3)] == [Phase.ACTIVE] * 3


def test_wait_ready_table():
    assert transition(Phase.WAIT_READY, Input.READY) == (Action.ARM, Phase.ARMING)
    assert transition(Phase.WAIT_READY, Input.TIMEOUT) == (Action.NONE, Phase.WAIT_READY)
    assert transition(Phase.WAIT_READY, Input.LINK_LOST) == (Action.REPORT_LOST, Phase.LOST)
    assert transition(Phase.WAIT_READY, Input.STOP) == (Action.HOLD, Phase.STOPPED)
    for ph in Phase:
        if ph is not Phase.WAIT_READY:
            assert transition(ph, Input.READY) == (Action.NONE, ph)


LIMITS = dict(max_speed_m_s=3.0, max_turn_rate_rad_s=1.0, max_accel_m_s2=1.0)


def test_parameter_conflicts_are_named():
    ok = {"MAV_GCS_SYSID": 255.0, "MAV_SYSID": 2.0, "WP_SPEED": 5.0, "CRUISE_SPEED": 5.0, "ATC_STR_RAT_MAX": 120.0,
          "ATC_ACCEL_MAX": 1.0, "FS_GCS_ENABLE": 1.0}
    assert param_conflicts(ok, sysid=2, **LIMITS) == {}
    bad = ok | {"MAV_GCS_SYSID": 254.0, "MAV_SYSID": 7.0, "WP_SPEED": 0.0, "CRUISE_SPEED": 2.0,
                "ATC_STR_RAT_MAX": 30.0, "ATC_ACCEL_MAX": 0.5, "FS_GCS_ENABLE": 0.0}
    got = param_conflicts(bad, sysid=2, **LIMITS)
    assert set(got) == {"gcs_sysid", "sysid", "speed", "turn_rate", "accel", "gcs_failsafe"}
    assert got["speed"].startswith("CRUISE_SPEED = 2 m/s is below the scenario's max speed 3 m/s")  # WP_SPEED 0
    assert got["turn_rate"].startswith("ATC_STR_RAT_MAX = 30 deg/s is below")
    # the pre-4.7 names count the same
    assert set(param_conflicts({"SYSID_MYGCS": 1.0, "SYSID_THISMAV": 2.0}, sysid=2, **LIMITS)) == {"gcs_sysid"}


def test_parameter_values_reach_status_and_refuse_policy_blocks_arming(caplog):
    pair = Pair()
    f = pair.fleet
    assert f.vehicle.limits["max_speed_m_s"] == pytest.approx(10.0)  # from the scenario (paper.toml, 1 m/unit)
    f.vehicle.param_policy = "refuse"
    with caplog.at_level(logging.WARNING, logger="gcs.fleet"):
        f.on_event(1, ParamValue(2, 1, "WP_SPEED", 2.0, 9, 900, 10), 0.0)
        f.on_event(1, ParamValue(2, 1, "WP_SPEED", 2.0, 9, 900, 10), 0.0)  # logged once
    assert caplog.text.count("parameter check: WP_SPEED = 2 m/s is below") == 1
    assert 'not arming it (param_policy = "refuse")' in caplog.text
    pair.run(4.0)
    assert f.phase_of(0) is Phase.ACTIVE and f.phase_of(1) is Phase.WAIT_READY
    st = f.status(pair.t)["rovers"][1]
    assert st["vehicle"]["params"] == {"WP_SPEED": 2.0}
    assert st["waiting_for"].startswith("parameter conflicts: WP_SPEED = 2 m/s")


def test_bring_up_asks_for_the_parameters_by_both_names():
    codec = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID)
    frames = encode_send(codec, 3, Action.REQUEST_STREAMS, dict(P.GCS_REQUESTED_INTERVALS_S))
    parser = mavlink2.MAVLink(None)
    msgs = [parser.parse_char(fr) for fr in frames]
    names = [m.param_id for m in msgs if m.get_type() == "PARAM_REQUEST_READ"]
    assert names == list(REQUESTED)
    assert {"MAV_GCS_SYSID", "SYSID_MYGCS", "MAV_SYSID", "ARMING_SKIPCHK", "CRUISE_SPEED", "ATC_STR_RAT_MAX"} <= set(names)
    assert all(m.target_system == 3 and m.param_index == -1 for m in msgs if m.get_type() == "PARAM_REQUEST_READ")


def test_vehicle_view_ready_mask():
    v = VehicleView(3, [1, 2, 3])
    have = np.array([True, True, False])
    mode = np.array([15, 0, 15])
    hb = np.array([5.0, 5.0, 5.0])
    assert v.ready(have, mode, hb).tolist() == [False] * 3  # no GUIDED ack yet
    for i in range(3):
        v.on_guided(i, 4.0)
    assert v.ready(have, mode, hb).tolist() == [True, False, False]  # rover 2 left GUIDED, rover 3 has no pose
    assert v.ready(have, mode, np.array([3.0, 3.0, 3.0])).tolist() == [True, True, False]  # trust the ack


def test_a_fix_at_0_0_before_the_vehicle_has_one_is_not_its_position():
    """ArduPilot sends GLOBAL_POSITION_INT at 0, 0 until it has a location; taken as the first pose,
    every real fix after it was 'farther than any rover could drive' and rejected (seen on SITL)."""
    from test_station import ROVER, gpi

    pair = Pair()
    st, f = pair.station, pair.fleet
    zero = ROVER[0].global_position_int(time_boot_ms=500, lat_deg=0.0, lon_deg=0.0, alt_m=0.0, relative_alt_m=0.0,
                                        vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, heading_rad=0.0)
    st.receive(0, zero, 0.5)
    assert not f.have_pose[0]
    st.receive(0, gpi(1, 10.0, 20.0, 0.0, ms=1000), 1.0)
    assert f.have_pose[0] and (f.x[0], f.y[0]) == pytest.approx((10.0, 20.0), abs=0.01)
    assert f.status(1.0)["rovers"][0]["vehicle"]["no_fix_positions"] == 1
