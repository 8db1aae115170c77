"""gcs.station.Station (sans-I/O): driven with bytes and a fake clock, against sim's in-memory
rover fleet, through the batched path `gcs run` uses (StationPair is also used by test_gcs_fleet)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs.control.avoidance import AvoidanceParams
from gcs.fleet.bringup import Phase
from gcs.fleet.core import FleetParams, RoverSlot, fleet_from_scenario
from gcs.mapping import GridSpec, OccupancyMap
from gcs.mapping.live import R_FOREIGN_SYSID, LiveMap
from gcs.mapping.mavlink_adapter import R_NO_POSE
from gcs.scenario import load_scenario
from gcs.station import MapAvoidance, Outgoing, Station
from protocols import profile as P
from protocols.codec import MavCodec, PositionTargetLocalNed
from protocols.frames import WorldFrame
from sim.kinematics import VehicleLimits
from sim.rover_endpoint import RoverFleet

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "deploy/scenarios/paper.toml")
FRAME = WorldFrame(home_lat_deg=47.0, home_lon_deg=8.0)


class StationPair:
    """A Station and a RoverFleet connected in memory, one datagram link per rover, a fake clock.

    Inputs are batched as `gcs run` batches them: what the rovers send in one step is one
    ``receive_batch``; what the station answers goes back to them, and their answers are the
    next batch, until nothing more is said. A GCS HEARTBEAT goes out once a second."""

    def __init__(self, duration_s=None, lost_timeout_s=3.0, rover_sysids=(1, 2, 3), starts=None, live_map=None,
                 avoid=None):
        a = SC.actuator
        lim = VehicleLimits(min_speed=a.min_speed, max_speed=a.max_speed, max_turn_rate=a.max_turn_rate,
                            max_accel=a.max_accel)
        x0, y0, th0 = SC.start_poses()
        if starts is None:
            starts = np.c_[x0, y0, th0]
        self.t = 0.0
        self.rovers = RoverFleet(list(rover_sysids), starts, now_s=0.0, frame=FRAME, limits=lim)
        self.slots = [RoverSlot(n, s, f"mem://{s}") for n, s in zip(SC.names, (1, 2, 3))]
        self.params = FleetParams(duration_s=duration_s, lost_timeout_s=lost_timeout_s)
        self.station = Station(fleet_from_scenario(SC, self.slots, frame=FRAME, params=self.params),
                               [True] * len(self.slots), live_map=live_map, avoid=avoid)
        self.fleet = self.station.fleet
        self.slot_of = {s.sysid: i for i, s in enumerate(self.slots)}
        self.alive = set(rover_sysids)
        self.next_hb_s = 0.0
        self.sent_setpoints: list[tuple[int, PositionTargetLocalNed]] = []  # what reached the rovers' links
        self._peek = [MavCodec(system_id=s.sysid, component_id=1, datagrams=True) for s in self.slots]

    def from_rovers(self, frames) -> Outgoing:
        return self.station.receive_batch([(self.slot_of[sysid], frame, self.t) for sysid, frame in frames
                                           if sysid in self.alive])

    def deliver(self, out: Outgoing) -> None:
        for _ in range(20):
            replies = []
            for slot, frames in out:
                sysid = self.slots[slot].sysid
                if frames and sysid in self.alive:
                    data = b"".join(frames)
                    self.sent_setpoints += [(slot, ev) for ev in self._peek[slot].feed(data)
                                            if isinstance(ev, PositionTargetLocalNed)]
                    replies += self.rovers.receive(data, self.t, via=sysid)
            if not replies:
                return
            out = self.from_rovers(replies)
        raise AssertionError("the station and the rovers never stop talking")

    def step(self, dt=0.1, sub=2):
        """One tick period: rover physics/telemetry at dt/sub, then one station tick. Returns the TickOutput."""
        for _ in range(sub):
            self.t = round(self.t + dt / sub, 9)
            self.deliver(self.from_rovers(self.rovers.tick(self.t)))
        hb = self.t >= self.next_hb_s
        if hb:
            self.next_hb_s = self.t + 1.0
        out = self.station.tick(self.t, heartbeat=hb)
        self.deliver(out)
        return out.setpoints

    def run(self, until_s, dt=0.1, sub=2):
        out = None
        while self.t < until_s - 1e-9:
            out = self.step(dt, sub)
        return out


# ------------------------------------------------------------------ bytes in, bytes out

ROVER = [MavCodec(system_id=s, component_id=1) for s in (1, 2, 3)]


def gpi(sysid, x, y, theta, ms=1000, heading=True):
    lat, lon, yaw = FRAME.world_to_global(x, y, theta)
    return ROVER[sysid - 1].global_position_int(time_boot_ms=ms, lat_deg=float(lat), lon_deg=float(lon), alt_m=0.0,
                                                relative_alt_m=0.0, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0,
                                                heading_rad=float(yaw) if heading else None)


def mine(sysid, fwd=0.5, right=0.0, codec=None):
    return (codec or ROVER[sysid - 1]).mine_detector_scan(time_boot_ms=1000, detector_radius_m=1.5, detected=True,
                                                          forward_m=fwd, right_m=right)


def station(live_map=None, avoid=None, **kw):
    slots = [RoverSlot(n, s, f"mem://{s}") for n, s in zip(SC.names, (1, 2, 3))]
    fleet = fleet_from_scenario(SC, slots, frame=FRAME, params=FleetParams(**kw))
    return Station(fleet, [True] * 3, live_map=live_map, avoid=avoid)


def test_positions_of_a_batch_are_applied_together_last_one_wins():
    st = station()
    out = st.receive_batch([(0, gpi(1, 5.0, 6.0, 0.0, ms=1000), 1.0), (1, gpi(2, 7.0, 8.0, 1.0), 1.0),
                            (0, gpi(1, 9.0, 10.0, 0.5, ms=1100), 1.1)])
    assert isinstance(out, Outgoing) and out.by_link() == {}
    f = st.fleet
    assert f.counts["events"] == 3
    # (lat/lon in 1e-7 deg, heading in centidegrees: within 1 cm and 1e-3 rad)
    np.testing.assert_allclose([f.x[0], f.y[0], f.th[0]], [9.0, 10.0, 0.5], atol=1e-2)
    np.testing.assert_allclose([f.x[1], f.y[1], f.th[1]], [7.0, 8.0, 1.0], atol=1e-2)
    assert f.pose_s[0] == 1.1 and f.have_pose.tolist() == [True, True, False]
    assert f.omega[0] == 0.0  # the first position of rover 0 was superseded in its batch: no turn rate from it
    # feed() buffers, nothing is applied before flush()
    assert st.feed(2, gpi(3, 1.0, 1.0, 0.0), 1.2) == 1 and not f.have_pose[2]
    st.flush()
    assert f.have_pose[2]


def test_sensor_reports_get_the_pose_of_the_position_before_them_on_their_link():
    """The fleet applies positions per batch; a sensor report is paired with the rover's latest
    GLOBAL_POSITION_INT before it on the same link (a rover sends a scan in the same tick as the
    position it belongs to), not with the fleet's pose from before the batch."""
    live = LiveMap(OccupancyMap(GridSpec(60.0)), metres_per_unit=FRAME.metres_per_unit)
    st = station(live_map=live)
    st.receive_batch([(0, gpi(1, 5.2, 30.5, 0.0), 1.0), (0, mine(1), 1.0), (0, gpi(1, 20.2, 30.5, 0.0), 1.0),
                      (2, mine(3), 1.0)])  # rover 3 has no pose yet
    assert live.map.mine[30, 5] == 1 and live.map.mine[30, 20] == 0
    assert st.fleet.x[0] == pytest.approx(20.2, abs=1e-2)
    st.receive(0, mine(1), 1.1)  # alone in its batch: the fleet's pose
    assert live.map.mine[30, 20] == 1
    # a position without a heading: the heading known before (east) stays
    st.receive_batch([(1, gpi(2, 40.2, 10.5, 0.0), 1.2), (1, gpi(2, 40.2, 20.5, 0.0, ms=1100, heading=False), 1.3),
                      (1, mine(2), 1.3)])
    assert live.map.mine[20, 40] == 1
    # a report from another sysid on rover 1's link: rejected by the map, ignored by the fleet
    st.receive(0, mine(2, codec=MavCodec(system_id=2, component_id=1)), 1.4)
    assert live.map.rejected == {R_NO_POSE: 1, R_FOREIGN_SYSID: 1}
    s = st.status(1.5)
    assert s["map"]["mine_cells"] == 3 and s["map"]["reports"] == 5 and "avoid_field_builds" not in s["map"]
    assert s["counts"]["foreign_sysid"] == 1


def test_tick_encodes_setpoints_lazily_with_the_stamp_set_after_the_tick_then_heartbeats():
    pair = StationPair()
    pair.run(5.0)
    assert [pair.fleet.phase_of(i) for i in range(3)] == [Phase.ACTIVE] * 3
    out = pair.station.tick(pair.t + 0.1, heartbeat=True)
    out.stamp_ms = 123456
    frames = out.by_link()
    peek = MavCodec(system_id=9, component_id=1, accept_targets=(1, 2, 3), datagrams=True)
    for slot in range(3):
        evs = [ev for f in frames[slot] for ev in peek.feed(f)]
        assert [type(ev).__name__ for ev in evs] == ["PositionTargetLocalNed", "Heartbeat"]
        sp = evs[0]
        assert sp.time_boot_ms == 123456 and sp.target_system == slot + 1
        assert sp.forward_m_s == pytest.approx(float(out.setpoints.forward_m_s[slot]), abs=1e-5)
        assert evs[1].mav_type == P.MAV_TYPE_GCS
    assert not out.done


def test_stop_sends_hold_twice_and_link_down_is_lost_at_once():
    pair = StationPair()
    pair.run(5.0)
    out = pair.station.stop(pair.t)
    assert [slot for slot, _ in out] == [0, 1, 2, 0, 1, 2]
    pair.deliver(out)
    assert all(pair.rovers.state_of(s)[0] is P.RoverMode.HOLD for s in (1, 2, 3))
    pair2 = StationPair()
    pair2.run(5.0)
    x1, y1 = float(pair2.fleet.x[1]) + 1.0, float(pair2.fleet.y[1])  # a plausible fix (gcs.fleet.plausibility)
    pair2.station.feed(1, gpi(2, x1, y1, 0.0), pair2.t)
    pair2.station.link_down(1, pair2.t, "token gone")  # the batch so far first, then lost
    assert pair2.fleet.phase_of(1) is Phase.LOST and pair2.fleet.x[1] == pytest.approx(x1, abs=1e-2)


def test_a_station_needs_one_link_per_rover_and_a_map_to_avoid():
    slots = [RoverSlot(n, s, f"mem://{s}") for n, s in zip(SC.names, (1, 2, 3))]
    fleet = fleet_from_scenario(SC, slots, frame=FRAME, params=FleetParams())
    with pytest.raises(ValueError, match="one link per rover"):
        Station(fleet, [True, True])
    with pytest.raises(ValueError, match="needs a map"):
        Station(fleet, [True] * 3, avoid=AvoidanceParams())


# ------------------------------------------------------------------ avoidance, a stage of the tick

def test_map_avoidance_blends_repulsion_only_with_a_map_and_rebuilds_throttled():
    """(moved from the MapService test: avoidance is now a stage of the tick, in world units)"""
    live = LiveMap(OccupancyMap(GridSpec(60.0)))
    st = station(live_map=live, avoid=AvoidanceParams())
    av = st.avoidance
    assert isinstance(av, MapAvoidance) and av.rebuild_s == 0.5
    x, y, th = np.array([10.0, 20.0, 30.0]), np.array([30.0, 30.0, 30.0]), np.zeros(3)
    have = np.array([True, True, False])
    mask = np.array([True, True, False])
    v, w = np.array([2.0, 2.0, 2.0]), np.zeros(3)
    vb, _ = av(x, y, th, v, w, mask, 0.0, rover_mask=have)
    assert vb.tolist() == [2.0, 2.0, 2.0]                  # empty map, rovers far from the border
    live.map.rock[29:32, 13] = 1                           # a wall 2.5 units ahead of rover 0 (at x=10, y=30)
    live.map.seq += 1
    vb, wb = av(x, y, th, v, w, mask, 1.0, rover_mask=have)
    assert vb[0] < 2.0 and vb[1] == 2.0 and vb[2] == 2.0
    assert np.isfinite(wb).all() and wb[2] == 0.0
    assert av.field_builds == 2
    live.map.seq += 1
    av(x, y, th, v, w, mask, 1.1, rover_mask=have)         # changed, but within rebuild_s: no rebuild
    assert av.field_builds == 2
    av(x, y, th, v, w, mask, 1.6, rover_mask=have)
    assert av.field_builds == 3 and st.status(1.6)["map"]["avoid_field_builds"] == 3


def test_avoidance_runs_inside_the_tick_and_what_is_recorded_is_what_is_sent():
    live = LiveMap(OccupancyMap(GridSpec(2400.0, 2.0, -1200.0, -1200.0)))  # the whole scenario, 2-unit cells
    plain = StationPair(duration_s=60.0)
    assert plain.fleet.avoid is None
    pair = StationPair(duration_s=60.0, live_map=live, avoid=AvoidanceParams())
    plain.run(8.0)
    # a rock block where the leader drives without avoidance, 3 s into the mission
    rec = plain.fleet.recording
    xl, yl = next((r[1][0], r[2][0]) for r in rec if r[0] >= 3.0)
    gx, gy = int(math.floor((xl + 1200.0) / 2.0)), int(math.floor((yl + 1200.0) / 2.0))
    live.map.rock[gy - 1:gy + 2, gx - 1:gx + 2] = 1
    live.map.seq += 1
    pair.run(8.0)
    assert pair.fleet.mission_start_s is not None
    t, _, _, _, v, w = (np.array(c) for c in list(zip(*pair.fleet.recording))[:6])
    _, _, _, _, v_plain, _ = (np.array(c) for c in list(zip(*plain.fleet.recording))[:6])
    n = min(len(v), len(v_plain))
    assert (v[:n, 0] < v_plain[:n, 0] - 1e-6).any()        # the leader was slowed by the wall
    assert pair.station.status(pair.t)["map"]["avoid_field_builds"] >= 1
    # the setpoints that reached the rovers are the recorded commands, converted once
    sent = [ev for slot, ev in pair.sent_setpoints if slot == 0][-len(v):]
    fwd = np.array([ev.forward_m_s for ev in sent])
    yaw = np.array([ev.yaw_rate_rad_s for ev in sent])
    k = FRAME.metres_per_unit
    np.testing.assert_allclose(fwd, np.clip(v[-len(sent):, 0] * k, -P.SETPOINT_MAX_SPEED_M_S,
                                            P.SETPOINT_MAX_SPEED_M_S), atol=1e-5)
    np.testing.assert_allclose(yaw, np.clip(-w[-len(sent):, 0], -P.SETPOINT_MAX_YAW_RATE_RAD_S,
                                            P.SETPOINT_MAX_YAW_RATE_RAD_S), atol=1e-5)


def test_the_avoid_stage_gets_the_controllers_poses_and_only_commandable_rovers():
    calls = []

    def halve(x, y, th, v, w, mask, now_s):
        calls.append((x.copy(), mask.copy(), now_s))
        return np.where(mask, v / 2, v), w

    pair = StationPair(duration_s=30.0)
    pair.run(5.0)
    pair.fleet.avoid = halve
    out = pair.step()
    x_used, mask, now_s = calls[-1]
    assert now_s == pair.t and mask.tolist() == [True, True, True]
    rec = pair.fleet.recording[-1]
    np.testing.assert_allclose(rec[1], x_used)
    np.testing.assert_allclose(out.forward_m_s, rec[4] * FRAME.metres_per_unit, atol=1e-12)
    np.testing.assert_allclose(pair.fleet.last_cmd_v, rec[4])


def test_the_mission_is_an_object_the_tick_steps_and_can_be_replaced():
    from gcs.fleet.core import FormationMission, MissionStep

    class Straight:
        """Another mission kind: every rover straight ahead at 1 unit/s, for 2 s."""

        start_s = None
        duration_s = 2.0

        def step(self, now_s, x, y, th, v_prev, commandable):
            if self.start_s is None and commandable.all():
                self.start_s = now_s
            if self.start_s is None:
                return None
            t = now_s - self.start_s
            return MissionStep(t, np.ones(len(x)), np.zeros(len(x)), (0.0, 0.0), t >= self.duration_s)

    pair = StationPair()
    assert isinstance(pair.station.mission, FormationMission) and pair.station.mission.kind == "formation"
    pair.fleet.mission = Straight()
    out = pair.run(5.0)
    assert pair.fleet.mission_start_s is not None and out.done
    assert out.forward_m_s.tolist() == [1.0 * FRAME.metres_per_unit] * 3 and out.yaw_rate_rad_s.tolist() == [0.0] * 3
    assert pair.station.status(pair.t)["mission"]["started"]
