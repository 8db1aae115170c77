"""In-memory pair: a GCS MavCodec talking to the simulated RoverFleet endpoint
with a fake clock (no sockets, no sleeps)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from protocols import profile as P
from protocols.codec import (
    Attitude,
    CommandAck,
    GlobalPosition,
    Heartbeat,
    LocalPosition,
    MavCodec,
    StatusText,
    SysStatus,
)
from protocols.frames import WorldFrame
from sim.kinematics import VehicleLimits
from sim.rover_endpoint import ACC_IGNORE_TEXT, TIMEOUT_TEXT, Faults, RoverFleet

HOME = WorldFrame(home_lat_deg=47.0, home_lon_deg=8.0, home_alt_m=400.0, metres_per_unit=1.0)


class Pair:
    """GCS codec + rover fleet + fake clock."""

    def __init__(self, sysids=(1,), starts=None, t0=1000.0, **kw):
        self.t = t0
        starts = starts if starts is not None else [(0.0, 0.0, 0.0)] * len(sysids)
        kw.setdefault("frame", HOME)
        self.fleet = RoverFleet(list(sysids), starts, now_s=t0, **kw)
        self.gcs = MavCodec(system_id=255, component_id=190, datagrams=True)
        self.events = []

    def _collect(self, out):
        for _sysid, frame in out:
            self.events += self.gcs.feed(frame)

    def send(self, data, via=None):
        self._collect(self.fleet.receive(data, self.t, via=via))

    def run(self, seconds, dt=0.02, every=None):
        """Advance the fake clock, ticking the fleet; ``every(pair)`` runs each step."""
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t = round(self.t + dt, 9)
            if every:
                every(self)
            self._collect(self.fleet.tick(self.t))

    def take(self, kind, sysid=None):
        got = [e for e in self.events if isinstance(e, kind) and (sysid is None or e.sysid == sysid)]
        self.events = [e for e in self.events if e not in got]
        return got

    def acks(self):
        return [(a.command, a.result) for a in self.take(CommandAck)]


def arm_guided(p: Pair, sysid=1):
    p.send(p.gcs.arm(target_system=sysid))
    p.send(p.gcs.do_set_mode(target_system=sysid, mode=P.RoverMode.GUIDED))
    assert p.acks() == [(400, P.MavResult.ACCEPTED), (176, P.MavResult.ACCEPTED)]


def test_boots_disarmed_in_hold_and_heartbeats_at_1hz():
    p = Pair()
    p.run(5.0)
    hbs = p.take(Heartbeat)
    assert 5 <= len(hbs) <= 6
    assert all(h.custom_mode == P.RoverMode.HOLD and not h.armed and h.is_rover for h in hbs)
    assert hbs[0].autopilot == P.MAV_AUTOPILOT_ARDUPILOTMEGA and hbs[0].system_status == P.MAV_STATE_STANDBY


def test_arm_guided_and_setpoint_moves_the_rover_north():
    # theta = 90 deg faces north; a forward setpoint moves +y (north) and lat grows
    p = Pair(starts=[(0.0, 0.0, math.pi / 2)], limits=VehicleLimits(max_speed=5.0, max_accel=100.0))
    arm_guided(p)

    def drive(pp):
        pp.send(pp.gcs.setpoint(target_system=1, forward_m_s=2.0, yaw_rate_rad_s=0.0))

    p.run(2.0, every=drive)
    x, y, th = p.fleet.pose(1)
    assert y == pytest.approx(4.0, abs=0.1) and abs(x) < 1e-6
    gp = p.take(GlobalPosition)[-1]
    assert gp.lat_deg > 47.0 and gp.vn_m_s == pytest.approx(2.0, abs=0.01)
    hb = p.take(Heartbeat)[-1]
    assert hb.armed and hb.custom_mode == P.RoverMode.GUIDED


def test_positive_ned_yaw_rate_turns_clockwise_in_the_world():
    p = Pair(limits=VehicleLimits(max_speed=5.0, max_turn_rate=1.0, max_accel=100.0))
    arm_guided(p)
    p.run(1.0, every=lambda pp: pp.send(pp.gcs.setpoint(target_system=1, forward_m_s=0.0, yaw_rate_rad_s=0.5)))
    _, _, th = p.fleet.pose(1)
    assert th == pytest.approx(-0.5, abs=0.03)  # CW = negative theta
    att = p.take(Attitude)[-1]
    assert att.yaw_rate_rad_s == pytest.approx(0.5)


def test_stops_3s_after_last_setpoint_and_says_so():
    p = Pair(limits=VehicleLimits(max_speed=5.0, max_accel=100.0))
    arm_guided(p)
    p.run(1.0, every=lambda pp: pp.send(pp.gcs.setpoint(target_system=1, forward_m_s=1.0, yaw_rate_rad_s=0.0)))
    assert p.fleet.v[0] == pytest.approx(1.0)
    p.run(2.9)
    assert p.fleet.v[0] == pytest.approx(1.0)  # still going within the timeout
    p.run(0.3)
    assert p.fleet.v[0] == 0.0 and not p.fleet.has_target[0]
    x_stop = p.fleet.pose(1)[0]
    p.run(2.0)
    assert p.fleet.pose(1)[0] == x_stop
    assert [t.text for t in p.take(StatusText)] == [TIMEOUT_TEXT]
    assert p.fleet.state_of(1) == (P.RoverMode.GUIDED, True)  # stays in GUIDED, armed


def test_the_timeout_takes_effect_at_its_exact_deadline_not_at_the_next_tick():
    """Ticks every 0.1 s, the last setpoint between two ticks: the rover drives on its setpoint up to
    last + 3 s exactly and decelerates (max_accel 2) from there, and records that entry time; the
    tick-based check was up to a tick late in the record and a tick early in the motion."""
    p = Pair(limits=VehicleLimits(max_speed=5.0, max_accel=2.0))
    arm_guided(p)
    p.run(1.0, dt=0.1, every=lambda pp: pp.send(pp.gcs.setpoint(target_system=1, forward_m_s=1.0, yaw_rate_rad_s=0)))
    p.t = round(p.t + 0.05, 9)  # a last setpoint off the tick grid
    p.send(p.gcs.setpoint(target_system=1, forward_m_s=1.0, yaw_rate_rad_s=0.0))
    last = p.t
    p.t = round(p.t - 0.05, 9)
    p.run(3.0, dt=0.1)  # ticks up to last + 2.95: no timeout
    assert p.fleet.v[0] == pytest.approx(1.0) and p.fleet.drain_timeouts() == []
    p.run(0.1, dt=0.1)  # the tick at last + 3.05
    [(sysid, entry_s, last_s, v)] = p.fleet.drain_timeouts()
    assert (sysid, entry_s, last_s, v) == (1, pytest.approx(last + 3.0), pytest.approx(last), pytest.approx(1.0))
    assert p.fleet.v[0] == pytest.approx(0.9)  # 0.05 s of deceleration, not the whole tick's 0.1 s
    assert [t.text for t in p.take(StatusText)] == [TIMEOUT_TEXT]


def test_a_timeout_between_two_ticks_is_not_lost_when_a_setpoint_comes_before_the_next_tick():
    p = Pair(limits=VehicleLimits(max_speed=5.0, max_accel=2.0))
    arm_guided(p)
    p.run(0.5, dt=0.1, every=lambda pp: pp.send(pp.gcs.setpoint(target_system=1, forward_m_s=1.0, yaw_rate_rad_s=0)))
    last = p.t
    p.run(3.0, dt=0.1)  # the tick at last + 3.0 exactly: not yet (strictly more than 3 s)
    p.t = round(p.t + 0.05, 9)  # a setpoint 3.05 s after the last one, before the next tick
    p.send(p.gcs.setpoint(target_system=1, forward_m_s=1.0, yaw_rate_rad_s=0.0))
    [(_, entry_s, _, _)] = p.fleet.drain_timeouts()
    assert entry_s == pytest.approx(last + 3.0) and p.fleet.stats["in_SETPOINT_TIMEOUT"] == 1
    assert p.fleet.has_target[0]  # the new setpoint is taken: it drives on
    assert [t.text for t in p.take(StatusText)] == [TIMEOUT_TEXT]


def test_setpoints_ignored_unless_guided_and_armed():
    p = Pair(limits=VehicleLimits(max_accel=100.0))
    sp = lambda pp: pp.send(pp.gcs.setpoint(target_system=1, forward_m_s=1.0, yaw_rate_rad_s=0.0))  # noqa: E731
    p.run(0.5, every=sp)  # HOLD, disarmed
    p.send(p.gcs.arm(target_system=1))
    p.run(0.5, every=sp)  # HOLD, armed
    p.send(p.gcs.arm(target_system=1, arm=False))
    p.send(p.gcs.set_mode(target_system=1, mode=P.RoverMode.GUIDED))
    p.run(0.5, every=sp)  # GUIDED, disarmed
    assert p.fleet.pose(1) == (0.0, 0.0, 0.0)
    assert p.fleet.stats["setpoint_ignored"] == 75 and p.fleet.stats["setpoint_taken"] == 0


def test_acks_denied_unsupported_failed():
    p = Pair()
    g = p.gcs
    p.send(g.command_long(target_system=1, command=P.MAV_CMD_NAV_SET_YAW_SPEED, params=(10, 1, 0)))
    p.send(g.command_long(target_system=1, command=P.MAV_CMD_DO_SET_MODE, params=(0, 15)))  # no custom flag
    p.send(g.do_set_mode(target_system=1, mode=99))  # no such mode
    p.send(g.do_set_mode(target_system=1, mode=P.RoverMode.AUTO))  # not simulated
    p.send(g.command_long(target_system=1, command=P.MAV_CMD_COMPONENT_ARM_DISARM, params=(2,)))
    p.send(g.command_long(target_system=1, command=12345))
    p.fleet.arming_checks_fail[0] = True
    p.send(g.arm(target_system=1))
    p.send(g.set_mode(target_system=1, mode=P.RoverMode.MANUAL))
    R = P.MavResult
    assert p.acks() == [
        (213, R.UNSUPPORTED), (176, R.DENIED), (176, R.FAILED), (176, R.FAILED), (400, R.UNSUPPORTED),
        (12345, R.UNSUPPORTED), (400, R.FAILED), (P.SET_MODE_ACK_COMMAND, R.ACCEPTED),
    ]
    assert p.fleet.state_of(1) == (P.RoverMode.MANUAL, False)


def test_acks_are_addressed_to_the_requester():
    p = Pair()
    p.send(p.gcs.arm(target_system=1))
    (ack,) = p.take(CommandAck)
    assert (ack.sysid, ack.target_system, ack.target_component) == (1, 255, 190)


def test_default_telemetry_rates_and_set_message_interval():
    p = Pair()
    p.run(10.0)
    assert len(p.take(LocalPosition)) == 0  # not streamed until asked, like ArduPilot
    assert 39 <= len(p.take(GlobalPosition)) <= 41  # 4 Hz default
    assert 39 <= len(p.take(Attitude)) <= 41
    assert 9 <= len(p.take(SysStatus)) <= 11
    g = p.gcs
    p.send(g.set_message_interval(target_system=1, message_id=P.MSG_ID_LOCAL_POSITION_NED, interval_s=0.1))
    p.send(g.set_message_interval(target_system=1, message_id=P.MSG_ID_GLOBAL_POSITION_INT, interval_s=0.5))
    p.send(g.set_message_interval(target_system=1, message_id=P.MSG_ID_ATTITUDE, interval_s=None))
    p.send(g.set_message_interval(target_system=1, message_id=P.MSG_ID_HEARTBEAT, interval_s=5.0))
    p.send(g.set_message_interval(target_system=1, message_id=P.MSG_ID_STATUSTEXT, interval_s=1.0))
    R = P.MavResult
    assert p.acks() == [(511, R.ACCEPTED)] * 3 + [(511, R.DENIED), (511, R.FAILED)]
    p.take(GlobalPosition), p.take(Attitude), p.take(Heartbeat)
    p.run(10.0)
    assert 99 <= len(p.take(LocalPosition)) <= 101
    assert 19 <= len(p.take(GlobalPosition)) <= 21
    assert len(p.take(Attitude)) == 0
    assert 9 <= len(p.take(Heartbeat)) <= 11  # heartbeat stays at 1 Hz
    # 0 = back to the default
    p.send(g.command_long(target_system=1, command=511, params=(P.MSG_ID_ATTITUDE, 0)))
    p.run(10.0)
    assert 39 <= len(p.take(Attitude)) <= 41


def test_many_rovers_with_own_sysids_and_local_origins():
    starts = [(10.0 * i, 0.0, math.pi / 2) for i in range(5)]
    p = Pair(sysids=[11, 12, 13, 14, 15], starts=starts, limits=VehicleLimits(max_accel=100.0))
    g = p.gcs
    for s in (12, 14):
        p.send(g.arm(target_system=s))
        p.send(g.set_mode(target_system=s, mode=P.RoverMode.GUIDED))
        p.send(g.set_message_interval(target_system=s, message_id=P.MSG_ID_LOCAL_POSITION_NED, interval_s=0.1))

    def drive(pp):
        pp.send(g.setpoint(target_system=12, forward_m_s=1.0, yaw_rate_rad_s=0.0))
        pp.send(g.setpoint(target_system=14, forward_m_s=2.0, yaw_rate_rad_s=0.0))
        pp.send(g.setpoint(target_system=13, forward_m_s=2.0, yaw_rate_rad_s=0.0))  # disarmed: ignored

    p.run(1.0, every=drive)
    ys = p.fleet.y
    np.testing.assert_allclose(ys, [0.0, 1.0, 0.0, 2.0, 0.0], atol=0.05)
    lp = {e.sysid: e for e in p.take(LocalPosition)}
    assert set(lp) == {12, 14}
    assert lp[14].north_m == pytest.approx(2.0, abs=0.25) and lp[14].east_m == pytest.approx(0.0, abs=1e-6)
    gp = {e.sysid: e for e in p.take(GlobalPosition)}
    assert gp[15].lon_deg > gp[11].lon_deg  # x = east


def test_per_rover_link_drops_frames_for_other_rovers_and_counts_them():
    p = Pair(sysids=[1, 2])
    p.send(p.gcs.arm(target_system=2), via=1)
    assert p.acks() == [] and p.fleet.state_of(2) == (P.RoverMode.HOLD, False)
    assert p.fleet.link_counters()["1"]["other_target"] == 1
    p.send(p.gcs.arm(target_system=2), via=2)
    assert p.acks() == [(400, P.MavResult.ACCEPTED)]


def test_nan_and_out_of_range_setpoints_are_dropped_and_counted():
    p = Pair(limits=VehicleLimits(max_accel=100.0))
    arm_guided(p)
    g = p.gcs
    p.send(g.position_target_raw(target_system=1, vx=math.nan))
    p.send(g.position_target_raw(target_system=1, yaw_rate=math.inf))
    p.send(g.position_target_raw(target_system=1, vx=1e6))
    p.run(0.5)
    assert p.fleet.pose(1) == (0.0, 0.0, 0.0) and not p.fleet.has_target[0]
    assert p.fleet.link_counters()["shared"]["invalid_value"] == 3


def test_setpoint_without_acc_ignore_is_refused_with_statustext():
    p = Pair(limits=VehicleLimits(max_accel=100.0))
    arm_guided(p)
    p.send(p.gcs.position_target_raw(target_system=1, type_mask=P.SPEED_TURN_RATE_TYPE_MASK & ~P.TYPEMASK_ACC_IGNORE,
                                     vx=1.0))
    assert [t.text for t in p.take(StatusText)] == [ACC_IGNORE_TEXT[: P.STATUSTEXT_MAX_LEN]]  # one 50-char chunk
    assert not p.fleet.has_target[0]


def test_speed_is_clipped_to_the_vehicle_limit():
    p = Pair(limits=VehicleLimits(max_speed=1.5, max_accel=100.0),
             frame=WorldFrame(home_lat_deg=47, home_lon_deg=8, metres_per_unit=2.0))
    arm_guided(p)
    p.run(1.0, every=lambda pp: pp.send(pp.gcs.setpoint(target_system=1, forward_m_s=40.0, yaw_rate_rad_s=0.0)))
    assert p.fleet.v[0] == pytest.approx(1.5)  # world units/s
    assert p.take(GlobalPosition)[-1].ve_m_s == pytest.approx(3.0, abs=0.01)  # metres/s


def test_latency_receipts_record_the_gcs_stamp_and_receive_time():
    p = Pair(sysids=[4])
    arm_guided(p, sysid=4)
    p.send(p.gcs.setpoint(target_system=4, forward_m_s=0.1, yaw_rate_rad_s=0.0, time_boot_ms=999_500))
    r = p.fleet.drain_receipts()
    assert r.shape == (1, 3) and tuple(r[0]) == (4.0, 999_500.0, 1000.0)
    assert (r[0, 2] * 1000 - r[0, 1]) % 2**32 == pytest.approx(500.0)
    assert p.fleet.drain_receipts().shape == (0, 3)


def test_bad_bytes_from_the_gcs_never_raise_and_are_counted():
    p = Pair()
    rng = np.random.default_rng(1)
    for _ in range(200):
        p.send(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
    p.send(p.gcs.arm(target_system=1))
    assert p.acks()[-1] == (400, P.MavResult.ACCEPTED)
    c = p.fleet.link_counters()["shared"]
    assert c["garbage_bytes"] > 0 and c["truncated"] + c["bad_crc"] + c["unknown_id"] > 0


def test_fault_knobs_are_deterministic_with_a_seed():
    def run(seed):
        p = Pair(faults=Faults(tx_loss=0.3, tx_bad_bytes=0.1), rng=np.random.default_rng(seed))
        p.run(10.0)
        return p.fleet.stats["tx_lost"], p.fleet.stats["tx_junk"], len(p.events), p.gcs.counters.as_dict()

    assert run(7) == run(7)
    lost, junk, n_events, counters = run(7)
    assert lost > 0 and junk > 0 and n_events < 100
    assert counters["garbage_bytes"] + counters["bad_crc"] + counters["truncated"] + counters["unknown_id"] > 0


def test_delay_and_rx_loss():
    p = Pair(faults=Faults(delay_s=0.5), rng=np.random.default_rng(0))
    p.send(p.gcs.arm(target_system=1))
    assert p.acks() == [] and p.fleet.state_of(1)[1] is False
    p.run(0.48)
    assert p.fleet.state_of(1)[1] is False
    p.run(0.04)  # command applied at +0.5 s, its ack leaves at +1.0 s
    assert p.fleet.state_of(1)[1] is True and p.acks() == []
    p.run(0.5)
    assert p.acks() == [(400, P.MavResult.ACCEPTED)]

    q = Pair(faults=Faults(rx_loss=1.0), rng=np.random.default_rng(0))
    q.send(q.gcs.arm(target_system=1))
    assert q.fleet.state_of(1)[1] is False and q.fleet.stats["rx_lost"] == 1


def test_faults_require_a_seeded_generator_and_valid_values():
    with pytest.raises(ValueError, match="Generator"):
        RoverFleet([1], [(0, 0, 0)], now_s=0.0, faults=Faults(tx_loss=0.1))
    with pytest.raises(ValueError, match="tx_loss"):
        Faults(tx_loss=1.5)
    with pytest.raises(ValueError, match="duplicate sysids"):
        RoverFleet([1, 1], [(0, 0, 0)] * 2, now_s=0.0)
