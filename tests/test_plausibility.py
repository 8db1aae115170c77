"""Plausible telemetry, freshness and alarms, in memory (gcs.fleet.plausibility,
gcs.fleet.telemetry_checks, gcs.fleet.alarms): every rule, each shown to fail when
its check is off. The real-process counterparts are in tests/test_telemetry_faults.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.fleet.alarms import Alarms
from gcs.fleet.bringup import Phase
from gcs.fleet.core import FleetParams, RoverSlot, fleet_from_scenario
from gcs.fleet.plausibility import (REASON_DRIFT, REASON_SPEED, REPORT_FAR, REPORT_STALE, PlausibilityParams,
                                    PositionGate)
from gcs.io.config import ConfigError, config_from_dict
from gcs.mapping import GridSpec, OccupancyMap
from gcs.mapping.live import LiveMap
from gcs.station import Station
from protocols import profile as P
import test_station
from test_station import FRAME, SC, StationPair, gpi, mine

PARAMS = PlausibilityParams(max_speed_m_s=10.0, speed_factor=1.5, gps_noise_m=5.0, latency_s=0.1, anchor_s=2.0)


def _gate(n=1, params=PARAMS):
    return PositionGate(n, params)


def _feed(gate, slot, x, y, t):
    ok = gate.check([slot], [x], [y], [t])
    if ok[0]:
        gate.commit([slot], [x], [y], [t])
    return bool(ok[0])


# ------------------------------------------------------------ the position gate

def test_first_fix_is_accepted_anywhere_then_a_jump_is_rejected_and_counted_per_rover_and_reason():
    g = _gate(2)
    assert _feed(g, 0, 1e6, -1e6, 0.0)  # nothing to check a first fix against
    assert not _feed(g, 0, 1e6 + 200.0, -1e6, 0.1)
    assert g.rejected[REASON_SPEED].tolist() == [1, 0] and g.rejected[REASON_DRIFT].tolist() == [0, 0]
    assert [g.last_x[0], g.last_y[0]] == [1e6, -1e6]  # never entered
    assert _feed(g, 1, 0.0, 0.0, 0.0) and _feed(g, 1, 1.0, 0.0, 0.1)  # the other rover is not affected


def test_driving_at_the_speed_limit_and_gps_jitter_at_standstill_pass():
    rng = np.random.default_rng(1)
    g = _gate()
    t = np.arange(0, 60, 0.1)
    x = np.where(t < 30, 10.0 * t, 300.0) + rng.uniform(-2.0, 2.0, t.size)  # 10 m/s, then parked; +-2 m jitter
    y = rng.uniform(-2.0, 2.0, t.size)
    assert all(_feed(g, 0, xi, yi, ti) for xi, yi, ti in zip(x, y, t))
    assert g.rejected_total()[0] == 0


def test_a_long_gap_allows_what_the_vehicle_could_drive_meanwhile():
    g = _gate()
    assert _feed(g, 0, 0.0, 0.0, 0.0)
    assert not _feed(g, 0, 100.0, 0.0, 1.0)
    assert _feed(g, 0, 100.0, 0.0, 10.0)  # 10 m/s over 10 s


def test_check_is_vectorised_and_judges_each_fix_against_the_state_before_the_batch():
    g = _gate(3)
    g.commit([0, 1, 2], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    ok = g.check([0, 1, 2, 0], [1.0, 500.0, 2.0, 800.0], [0.0] * 4, [0.1] * 4)
    assert ok.tolist() == [True, False, True, False]
    assert g.rejected[REASON_SPEED].tolist() == [1, 1, 0]


def test_disabled_accepts_everything():
    g = _gate(params=PlausibilityParams(enabled=False))
    assert _feed(g, 0, 0.0, 0.0, 0.0) and _feed(g, 0, 5000.0, 0.0, 0.1)


@pytest.mark.parametrize("knows_the_anchor", [False, True])
def test_a_forger_stepping_just_inside_the_allowance_cannot_drag_the_pose(knows_the_anchor):
    """Forger: each fix as far as the per-fix check allows (and, knowing the rule, the anchor check)."""
    g = _gate()
    assert _feed(g, 0, 0.0, 0.0, 0.0)
    t, x = 0.0, 0.0
    for _ in range(600):  # 60 s at 10 Hz
        t += 0.1
        x_try = g.last_x[0] + 0.999 * float(PARAMS.allowance_m(t - g.last_t[0]))
        if knows_the_anchor:
            x_try = min(x_try, g.anchor_x[0] + 0.999 * float(PARAMS.allowance_m(t - g.anchor_t[0])))
        if _feed(g, 0, x_try, 0.0, t):
            x = x_try
    assert x <= PARAMS.drag_bound_m_s() * t + float(PARAMS.allowance_m(PARAMS.anchor_s))
    # against the last fix alone the same forger gets (1.5 * 10 * 0.2 + 5) / 0.1 = 80 m/s
    assert x / t < 0.25 * (PARAMS.allowance_m(0.1) / 0.1)
    assert (g.rejected[REASON_DRIFT][0] > 0) is not knows_the_anchor


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.5), st.floats(-30.0, 30.0), st.floats(-30.0, 30.0)), min_size=2,
                max_size=120))
def test_whatever_a_peer_sends_accepted_fixes_stay_within_the_drag_bound(steps):
    """Property: from the first accepted fix, any later accepted fix lies within
    drag_bound * elapsed + one window's allowance (the module docstring's bound)."""
    g = _gate()
    assert _feed(g, 0, 0.0, 0.0, 0.0)
    t = 0.0
    for dt, dx, dy in steps:
        t += dt
        x, y = g.last_x[0] + dx, g.last_y[0] + dy
        if _feed(g, 0, float(x), float(y), t):
            d = math.hypot(g.last_x[0], g.last_y[0])
            assert d <= PARAMS.drag_bound_m_s() * t + float(PARAMS.allowance_m(PARAMS.anchor_s)) + 1e-6


# ------------------------------------------------------------ through the fleet and station

def _station(live_map=None, plausibility=None, **kw):
    slots = [RoverSlot(n, s, f"mem://{s}") for n, s in zip(SC.names, (1, 2, 3))]
    fleet = fleet_from_scenario(SC, slots, frame=FRAME, params=FleetParams(**kw), plausibility=plausibility,
                                surface=False)  # no surface tables to build: these tests do not steer
    return Station(fleet, [True] * 3, live_map=live_map)


@pytest.mark.parametrize("enabled", [True, False])
def test_a_fake_position_never_enters_the_fleet_state_and_is_counted_in_status(enabled):
    st = _station(plausibility=PlausibilityParams(max_speed_m_s=SC.actuator.max_speed, enabled=enabled))
    st.receive(0, gpi(1, 10.0, 10.0, 0.0), 1.0)
    st.receive(0, gpi(1, 210.0, 10.0, 0.0), 1.1)  # 200 m in 0.1 s
    f = st.fleet
    if not enabled:  # the old behaviour: the fake gets in
        assert f.x[0] == pytest.approx(210.0, abs=0.01)
        return
    assert f.x[0] == pytest.approx(10.0, abs=0.01) and f.pose_s[0] == 1.0
    s = st.status(1.2)
    assert s["rovers"][0]["rejected"] == {REASON_SPEED: 1} and "rejected" not in s["rovers"][1]
    assert s["telemetry"]["rejected"][REASON_SPEED] == 1 and s["telemetry"]["plausibility"] is True
    assert [a["rover"] for a in s["alarms"]] == ["leader"] and "implausible" in s["alarms"][0]["cause"]


@pytest.mark.parametrize("enabled", [True, False])
def test_a_mine_report_placed_with_a_rejected_position_stays_out_of_the_map(enabled):
    live = LiveMap(OccupancyMap(GridSpec(300.0)), metres_per_unit=FRAME.metres_per_unit)
    st = _station(live_map=live, plausibility=PlausibilityParams(enabled=enabled))
    st.receive(0, gpi(1, 10.5, 10.5, 0.0), 1.0)
    # a forger's position 200 m away and a scan right after it, in one batch
    st.receive_batch([(0, gpi(1, 210.5, 10.5, 0.0), 1.1), (0, mine(1), 1.1)])
    assert bool(live.map.mine[:, 150:].any()) is (not enabled)  # a mine 200 m from the rover
    if not enabled:
        return
    assert live.map.mine.sum() == 0
    assert st.status(1.2)["rovers"][0]["rejected"] == {REASON_SPEED: 1, REPORT_FAR: 1}
    st.receive(0, mine(1), 1.2)  # the same scan alone: placed with the accepted pose, near the rover
    assert live.map.mine[:, :50].sum() == 1


def test_a_report_from_a_rover_whose_pose_is_stale_stays_out_of_the_map():
    live = LiveMap(OccupancyMap(GridSpec(60.0)), metres_per_unit=FRAME.metres_per_unit)
    st = _station(live_map=live, stale_timeout_s=1.0)
    st.receive(0, gpi(1, 10.5, 10.5, 0.0), 1.0)
    st.receive(0, mine(1), 2.5)
    assert live.map.mine.sum() == 0 and st.fleet.checks.report_rejected[REPORT_STALE][0] == 1


# ------------------------------------------------------------ freshness

class _Pair(StationPair):
    """A StationPair whose rovers' GLOBAL_POSITION_INT stream can be switched off (SET_MESSAGE_INTERVAL)."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.station.fleet.params = FleetParams(duration_s=None, lost_timeout_s=3.0, stale_timeout_s=1.0)

    def stream(self, sysid, on: bool):
        from protocols.codec import MavCodec

        c = MavCodec(system_id=200, component_id=1)  # "a second client"
        self.rovers.receive(c.set_message_interval(target_system=sysid, message_id=P.MSG_ID_GLOBAL_POSITION_INT,
                                                   interval_s=0.1 if on else None), self.t, via=sysid)



def test_a_rover_whose_position_stream_stops_goes_stale_is_held_and_recovers_and_a_stale_leader_stops_all():
    pair = _Pair()
    pair.run(4.0)
    f = pair.fleet
    assert [f.phase_of(i) for i in range(3)] == [Phase.ACTIVE] * 3
    pair.stream(2, False)  # follower 'right'... whichever is slot 1
    t_off = pair.t
    while f.phase_of(1) is not Phase.STALE:
        pair.step()
        assert pair.t - t_off < 1.0 + 0.3, "not STALE within stale_timeout_s + slack"
    out = pair.step()
    assert out.send_mask[1] and out.forward_m_s[1] == 0.0 and out.yaw_rate_rad_s[1] == 0.0  # held still
    assert out.send_mask[0] and out.send_mask[2]  # a stale follower does not stop the others
    s = pair.station.status(pair.t)
    r = s["rovers"][1]
    assert r["phase"] == "STALE" and "no accepted position" in r["reason"] and r["pose_age_s"] > 1.0
    assert r["link"] == "up" and any(a["rover"] == SC.names[1] and "STALE" in a["cause"] for a in s["alarms"])
    pair.stream(2, True)
    t_on = pair.t
    while f.phase_of(1) is not Phase.ACTIVE:
        pair.step()
        assert pair.t - t_on < 1.0
    assert not any("STALE" in a["cause"] for a in pair.station.status(pair.t)["alarms"])
    # a stale leader stops the formation like a lost one: every rover held still
    pair.stream(1, False)
    for _ in range(15):
        out = pair.step()
    assert pair.fleet.phase_of(0) is Phase.STALE
    assert out.send_mask.all() and not out.forward_m_s.any() and not out.yaw_rate_rad_s.any()


def test_without_the_stale_timeout_the_rover_is_commanded_on_an_old_pose():
    """The old behaviour, so the test above can fail: commanded on an extrapolated pose."""
    pair = _Pair()
    pair.station.fleet.params = FleetParams(duration_s=None, lost_timeout_s=3.0, stale_timeout_s=None)
    pair.run(4.0)
    pair.stream(2, False)
    for _ in range(20):
        out = pair.step()
    assert pair.fleet.phase_of(1) is Phase.ACTIVE and out.forward_m_s[1] != 0.0


def test_stale_timeout_is_validated_against_the_lost_timeout(tmp_path):
    with pytest.raises(ValueError, match="stale_timeout_s"):
        FleetParams(stale_timeout_s=0.0)
    base = {"fleet": {"name": "f", "scenario": "s.toml", "lost_timeout_s": 3.0, "stale_timeout_s": 3.0},
            "rovers": [{"role": "leader", "url": "udp://127.0.0.1:14550", "sysid": 1}]}
    with pytest.raises(ConfigError, match=r"x\.toml: key 'fleet\.stale_timeout_s' = 3\.0 must be below"):
        config_from_dict(base, tmp_path / "x.toml")
    base["fleet"]["stale_timeout_s"] = 1.0
    base["telemetry"] = {"speed_factr": 2.0}
    with pytest.raises(ConfigError, match="speed_factr"):
        config_from_dict(base, tmp_path / "x.toml")
    del base["telemetry"]
    cfg = config_from_dict(base, tmp_path / "x.toml")
    assert cfg.stale_timeout_s == 1.0 and cfg.telemetry.plausibility is True


# ------------------------------------------------------------ alarms

def _zenoh_station(**kw):
    slots = [RoverSlot(n, s, f"zenoh://sim/{s}") for n, s in zip(SC.names, (1, 2, 3))]
    fleet = fleet_from_scenario(SC, slots, frame=FRAME, params=FleetParams(alarm_grace_s=0.5, **kw), surface=False)
    return Station(fleet, [True] * 3)


def _active(st, t):
    for i in range(3):
        st.fleet.phase[i] = list(Phase).index(Phase.ACTIVE)
        st.fleet.last_heartbeat_s[i] = t


def test_router_lost_is_one_alarm_not_one_lost_heartbeat_per_rover(caplog):
    st = _zenoh_station()
    _active(st, 10.0)
    for i in range(3):  # liveliness DELETEs arrive first, then the session's transport event
        st.link_down(i, 10.0, "liveliness token gone")
    st.router_state(False, 10.001)
    st.tick(11.0)
    s = st.status(11.0)
    assert [(a["rover"], a["since_s"]) for a in s["alarms"]] == [("router", 10.001)]
    assert "Zenoh router lost" in s["alarms"][0]["cause"]
    assert [r["phase"] for r in s["rovers"]] == ["LOST"] * 3
    assert [r["reason"] for r in s["rovers"]] == ["Zenoh router lost"] * 3
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert sum("ALARM" in m for m in warnings) == 1 and not any("no heartbeat" in m.lower() for m in warnings)
    st.router_state(True, 12.0)
    assert st.status(12.0)["alarms"] == []


def test_all_zenoh_rovers_silent_at_once_without_the_router_signal_is_one_alarm():
    st = _zenoh_station()
    _active(st, 10.0)
    for i in range(3):
        st.link_down(i, 10.0 + 0.01 * i, "liveliness token gone")
    st.tick(11.0)
    al = st.status(11.0)["alarms"]
    assert len(al) == 1 and "every Zenoh rover" in al[0]["cause"]


def test_one_silent_rover_is_its_own_alarm_naming_rover_cause_and_time():
    st = _zenoh_station()
    _active(st, 10.0)
    st.link_down(2, 10.0, "liveliness token gone")
    st.tick(10.2)
    assert st.status(10.2)["alarms"] == []  # held back for the grace
    st.tick(10.6)
    assert st.status(10.6)["alarms"] == [{"rover": SC.names[2], "cause": "LOST: liveliness token gone",
                                          "since_s": 10.0}]
    st.fleet.last_heartbeat_s[1] = 10.0
    st.tick(13.5)  # heartbeat timeout of rovers 0 and 1: the cause says how long
    st.tick(14.5)  # after the grace
    causes = [a["cause"] for a in st.status(14.5)["alarms"]]
    assert any("no HEARTBEAT for 3.5 s" in c for c in causes)


def test_alarms_unit_non_zenoh_rover_is_alarmed_at_once():
    a = Alarms(["a", "b"], [False, False])
    a.rover_lost(0, "no HEARTBEAT for 3.1 s", 5.0)
    assert a.alarms() == [{"rover": "a", "cause": "LOST: no HEARTBEAT for 3.1 s", "since_s": 5.0}]
    a.rover_back(0, 6.0)
    assert a.alarms() == []


def test_status_table_lists_the_alarms():
    from gcs.commands.status import render_table

    txt = render_table({"fleet": "t", "rovers": [], "alarms": [
        {"rover": "router", "cause": "Zenoh router lost", "since_s": 1.0, "since_wall": "2026-01-01T00:00:00.000+00:00"}]})
    assert txt.splitlines()[-1] == "ALARM router: Zenoh router lost (since 2026-01-01T00:00:00.000+00:00)"


def test_report_rejection_rules_for_both_sensors():
    from gcs.fleet.plausibility import REPORT_NO_POSE, report_rejection
    from protocols.codec import MineDetectorScan, ObstacleDistance

    p = PlausibilityParams(detector_range_m=10.0, fan_range_m=100.0, report_margin_m=5.0)
    scan = MineDetectorScan(1, 1, 0, 2.0, True, 3.0, 4.0)  # 5 m from the rover
    assert report_rejection(scan, (0.0, 0.0), (0.0, 0.0), 0.0, 1.0, p) is None
    assert report_rejection(scan, (10.0, 0.0), (0.0, 0.0), 0.0, 1.0, p) is None  # 10 + 5 <= 10 + 5
    assert report_rejection(scan, (10.1, 0.0), (0.0, 0.0), 0.0, 1.0, p) == REPORT_FAR
    assert report_rejection(scan, (0.0, 0.0), (0.0, 0.0), 1.5, 1.0, p) == REPORT_STALE
    assert report_rejection(scan, (0.0, 0.0), None, 0.0, 1.0, p) == REPORT_NO_POSE
    fan = ObstacleDistance(1, 1, 0, 0, 12, 0.2, 100.0, 5.0, 0.0, np.full(72, np.inf), np.zeros(72))
    assert report_rejection(fan, (0.0, 0.0), (0.0, 0.0), 0.0, 1.0, p) is None
    assert report_rejection(fan, (6.0, 0.0), (0.0, 0.0), 0.0, 1.0, p) == REPORT_FAR
    assert report_rejection(fan, (600.0, 0.0), (0.0, 0.0), 0.0, 1.0,
                            PlausibilityParams(enabled=False)) is None


def test_a_rover_not_back_after_the_router_gets_its_own_alarm_and_silence_clears_when_one_is_heard():
    a = Alarms(["a", "b", "c"], [True, True, True], grace_s=0.5, rejoin_s=3.0)
    for s in range(3):
        a.rover_lost(s, "liveliness token gone", 10.0)
    a.router_lost(10.0)
    a.update(11.0, [True] * 3)
    assert [x["rover"] for x in a.alarms()] == ["router"]
    a.router_back(20.0)
    a.rover_back(0, 21.0)
    a.rover_back(1, 21.5)
    a.update(22.0, [False, False, True])
    assert a.alarms() == []  # c still has time to come back
    a.update(23.0, [False, False, True])
    assert a.alarms() == [{"rover": "c", "cause": "LOST: not heard since the Zenoh router came back",
                           "since_s": 20.0}]
    # every rover silent at once, no router signal: one alarm; one is heard again: the others get theirs
    b = Alarms(["a", "b", "c"], [True, True, True], grace_s=0.5)
    for s in range(3):
        b.rover_lost(s, "liveliness token gone", 10.0)
    b.update(10.6, [True] * 3)
    assert [x["cause"][:16] for x in b.alarms()] == ["every Zenoh rove"]
    b.rover_back(0, 12.0)
    b.update(12.6, [False, True, True])
    assert [(x["rover"], x["cause"]) for x in b.alarms()] == [
        ("b", "LOST: not heard since another Zenoh rover was"), ("c", "LOST: not heard since another Zenoh rover was")]


def test_a_rover_heard_again_after_lost_starts_over_with_a_first_fix():
    """A restarted rover (sim: back at its start pose) is not held off by the gate."""
    st = _station()
    f = st.fleet
    st.receive(1, gpi(2, 10.0, 10.0, 0.0), 1.0)
    f.phase[1] = list(Phase).index(Phase.ACTIVE)
    f.last_heartbeat_s[1] = 1.0
    st.link_down(1, 1.5, "liveliness token gone")
    st.receive(1, gpi(2, 500.0, 10.0, 0.0), 2.0)
    assert f.x[1] == pytest.approx(10.0, abs=0.01)  # still LOST: the gate holds
    codec = test_station.ROVER[1]
    st.receive(1, codec.rover_heartbeat(mode=int(P.RoverMode.HOLD), armed=False), 2.1)  # heard again
    assert f.phase_of(1) is Phase.REQUEST_STREAMS
    st.receive(1, gpi(2, 500.0, 10.0, 0.0), 2.2)
    assert f.x[1] == pytest.approx(500.0, abs=0.01)


class _Info:
    """The stand-in of a Zenoh session's ``info`` for gcs.io.router_watch: the routers it lists, the
    transport-events callback it was given."""

    def __init__(self, routers):
        self.routers, self.cb = list(routers), None

    def routers_zid(self):
        return list(self.routers)

    def declare_transport_events_listener(self, cb):
        self.cb = cb
        return type("L", (), {"undeclare": lambda self: None})()


def test_router_watch_turns_the_sessions_transport_events_into_one_change_each():
    """gcs.io.router_watch against a stand-in session (the real one: tests/test_telemetry_faults.py)."""
    import zenoh

    from gcs.io.router_watch import RouterWatch

    class Ev:
        def __init__(self, whatami):
            self.transport = type("T", (), {"whatami": whatami})()

    info = _Info(["r1"])
    session = type("S", (), {"info": info})()
    seen = []
    w = RouterWatch(session, lambda up, rx: seen.append(up))
    assert w.up and not w.polling
    info.routers = []
    info.cb(Ev(zenoh.WhatAmI.PEER))  # not a router: ignored
    assert seen == []
    info.cb(Ev(zenoh.WhatAmI.ROUTER))
    info.cb(Ev(zenoh.WhatAmI.ROUTER))  # the same state twice: one change
    info.routers = ["r2"]
    info.cb(Ev(zenoh.WhatAmI.ROUTER))
    assert seen == [False, True]
    w.close()


def test_router_watch_sees_the_loss_while_the_session_still_lists_the_router():
    """The race of an idle CI run: the DELETE of the router transport comes while ``routers_zid()``
    still lists that router. Asking the session then (the watch before this) misses the loss for good;
    the watch keeps the transports the events name. A loss no event reports is caught by ``poll``."""
    import zenoh

    from gcs.io.router_watch import RouterWatch

    def ev(kind, zid, whatami=zenoh.WhatAmI.ROUTER):
        return type("E", (), {"kind": kind, "transport": type("T", (), {"whatami": whatami, "zid": zid})()})()

    info = _Info(["r1"])
    seen = []
    w = RouterWatch(type("S", (), {"info": info})(), lambda up, rx: seen.append(up))
    info.cb(ev(zenoh.SampleKind.DELETE, "r1"))  # the session still lists r1
    assert seen == [False]
    w.poll()  # still listed once: not taken as back
    assert seen == [False]
    info.routers = []
    w.poll()
    info.cb(ev(zenoh.SampleKind.PUT, "r1", zenoh.WhatAmI.PEER))  # a peer: ignored
    assert seen == [False]
    info.routers = ["r2"]
    info.cb(ev(zenoh.SampleKind.PUT, "r2"))
    assert seen == [False, True]
    info.routers = []
    w.poll()  # no DELETE came, the session lists none: the loss is reported by the poll
    assert seen == [False, True, False]
    info.routers = ["r3"]
    w.poll()
    w.poll()  # listed at two polls in a row, no PUT came: back
    assert seen == [False, True, False, True]
    w.close()
