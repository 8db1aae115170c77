"""gcs.fleet: the bring-up table over every pair, and tick() against an
in-memory simulated fleet (sans-I/O RoverFleet, no network, fake clock), through
the Station (gcs.station) and its batched input path, as `gcs run` drives it."""

from __future__ import annotations

import math
from itertools import product

import pytest

from gcs.fleet.bringup import RETRYING, SAFE, SUPERVISED, TABLE, Action, Input, Phase, transition
from gcs.fleet.core import RoverSlot, fleet_from_scenario
from gcs.station import Station
from protocols import profile as P
from protocols.codec import MavCodec
from test_station import FRAME, SC, StationPair as Pair

# ------------------------------------------------------------ the table

EXPECTED = {
    (Phase.WAIT_HEARTBEAT, Input.HEARTBEAT_OTHER): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.WAIT_HEARTBEAT, Input.HEARTBEAT_GUIDED): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.LOST, Input.HEARTBEAT_OTHER): (Action.REQUEST_STREAMS, Phase.WAITING_OPERATOR),
    (Phase.LOST, Input.HEARTBEAT_GUIDED): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    # GUIDED first, then ready, then arm (issue 9: never armed in MANUAL waiting for the EKF)
    (Phase.REQUEST_STREAMS, Input.STREAMS_DONE): (Action.SET_GUIDED, Phase.SET_GUIDED),
    (Phase.SET_GUIDED, Input.GUIDED_ACCEPTED): (Action.NONE, Phase.WAIT_READY),
    (Phase.WAIT_READY, Input.READY): (Action.ARM, Phase.ARMING),
    (Phase.ARMING, Input.ARM_ACCEPTED): (Action.START_COMMANDING, Phase.ACTIVE),
    (Phase.REQUEST_STREAMS, Input.TIMEOUT): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.ARMING, Input.TIMEOUT): (Action.ARM, Phase.ARMING),
    (Phase.SET_GUIDED, Input.TIMEOUT): (Action.SET_GUIDED, Phase.SET_GUIDED),
    # vehicle-state authority: taken from us -> wait for the operator; the operator's commands
    (Phase.ACTIVE, Input.HEARTBEAT_OTHER): (Action.STOP_COMMANDING, Phase.WAITING_OPERATOR),
    (Phase.ACTIVE, Input.REBOOTED): (Action.REQUEST_STREAMS, Phase.WAITING_OPERATOR),
    (Phase.HELD, Input.REBOOTED): (Action.REQUEST_STREAMS, Phase.WAITING_OPERATOR),
    (Phase.REQUEST_STREAMS, Input.REBOOTED): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.ARMING, Input.REBOOTED): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.SET_GUIDED, Input.REBOOTED): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.WAIT_READY, Input.REBOOTED): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.WAITING_OPERATOR, Input.READMIT): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.HELD, Input.RELEASE): (Action.REQUEST_STREAMS, Phase.REQUEST_STREAMS),
    (Phase.REQUEST_STREAMS, Input.HOLD): (Action.HOLD, Phase.HELD),
    (Phase.ARMING, Input.HOLD): (Action.HOLD, Phase.HELD),
    (Phase.SET_GUIDED, Input.HOLD): (Action.HOLD, Phase.HELD),
    (Phase.WAIT_READY, Input.HOLD): (Action.HOLD, Phase.HELD),
    (Phase.ACTIVE, Input.HOLD): (Action.HOLD, Phase.HELD),
    (Phase.WAITING_OPERATOR, Input.HOLD): (Action.HOLD, Phase.HELD),
    (Phase.REFUSED, Input.DUPLICATE_CLEARED): (Action.NONE, Phase.WAIT_HEARTBEAT),
    (Phase.ACTIVE, Input.POSE_STALE): (Action.HOLD_STILL, Phase.STALE),
    (Phase.STALE, Input.POSE_FRESH): (Action.START_COMMANDING, Phase.ACTIVE),
    # back from LOST on its first position (gcs.fleet.resume)
    (Phase.LOST, Input.POSE_FRESH): (Action.START_COMMANDING, Phase.ACTIVE),
    (Phase.STALE, Input.HEARTBEAT_OTHER): (Action.STOP_COMMANDING, Phase.WAITING_OPERATOR),
    (Phase.STALE, Input.REBOOTED): (Action.REQUEST_STREAMS, Phase.WAITING_OPERATOR),
    (Phase.STALE, Input.HOLD): (Action.HOLD, Phase.HELD),
}


def expected(ph: Phase, inp: Input):
    if (ph, inp) in EXPECTED:
        return EXPECTED[ph, inp]
    if inp is Input.LINK_LOST and ph in SUPERVISED:
        return (Action.REPORT_LOST, Phase.LOST)
    if inp is Input.DUPLICATE and ph not in (Phase.REFUSED, Phase.STOPPED):
        return (Action.REFUSE, Phase.REFUSED)
    if inp is Input.STOP and ph is not Phase.STOPPED:
        return (Action.NONE if ph in (Phase.WAIT_HEARTBEAT, Phase.REFUSED) else Action.HOLD, Phase.STOPPED)
    return (Action.NONE, ph)


@pytest.mark.parametrize("ph, inp", list(product(Phase, Input)))
def test_every_pair(ph, inp):
    assert (ph, inp) in TABLE
    assert transition(ph, inp) == expected(ph, inp)


def test_table_has_only_known_pairs_and_missing_pairs_go_safe(monkeypatch):
    assert set(TABLE) == set(product(Phase, Input))
    monkeypatch.delitem(TABLE, (Phase.ACTIVE, Input.TIMEOUT))
    assert transition(Phase.ACTIVE, Input.TIMEOUT) == (Action.STOP_COMMANDING, SAFE)
    assert SAFE is Phase.WAITING_OPERATOR


def test_stopped_and_refused_never_command():
    for inp in Input:
        act, nxt = transition(Phase.STOPPED, inp)
        assert (act, nxt) == (Action.NONE, Phase.STOPPED)
        act, _ = transition(Phase.REFUSED, inp)
        assert act is Action.NONE
    assert set(RETRYING) == {Phase.REQUEST_STREAMS, Phase.ARMING, Phase.SET_GUIDED}


# -------------------------------------------------------- in-memory fleet

def test_bring_up_and_formation_against_in_memory_rovers():
    pair = Pair(duration_s=300.0)
    pair.run(5.0)
    assert [pair.fleet.phase_of(i) for i in range(3)] == [Phase.ACTIVE] * 3
    for s in (1, 2, 3):
        assert pair.rovers.state_of(s) == (P.RoverMode.GUIDED, True)
    out = pair.run(310.0)
    assert out.done
    t, x, y, th, v, w, rx, ry = pair.fleet.trajectory_arrays()
    assert t[-1] == pytest.approx(300.0, abs=0.2)
    # the fleet's view (telemetry, dead-reckoned) matches the rovers' truth
    for i, s in enumerate((1, 2, 3)):
        px, py, _ = pair.rovers.pose(s)
        assert math.hypot(px - pair.fleet.x[i], py - pair.fleet.y[i]) < 2.0
    # the same formation RMS as the in-process closed loop (same controller, same plant)
    from gcs.lab.closedloop import Trajectory, run
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import DEFAULT_GAINS
    from gcs.metrics import summarize

    ref = summarize(run(SC, FuzzyFormationController(SC.formation(), DEFAULT_GAINS, surface=True),
                        duration_s=300.0), SC)
    got = summarize(Trajectory(t, x, y, th, v, w, rx, ry, tuple(SC.names)), SC)
    for name in ("right", "left"):
        assert got["followers"][name]["formation_rms"] == pytest.approx(ref["followers"][name]["formation_rms"],
                                                                        rel=0.05)


def test_lost_rover_is_reported_and_others_keep_going():
    pair = Pair()
    pair.run(5.0)
    pair.alive.discard(3)  # rover 3 falls silent
    t_kill = pair.t
    while pair.fleet.phase_of(2) is not Phase.LOST:
        pair.run(pair.t + 0.1)
        assert pair.t - t_kill < 3.0 + 1.0 + 0.2
    assert pair.fleet.phase_of(0) is Phase.ACTIVE and pair.fleet.phase_of(1) is Phase.ACTIVE
    st = pair.fleet.status(pair.t)
    assert st["rovers"][2]["link"] == "lost" and st["rovers"][0]["link"] == "up"
    out = pair.run(pair.t + 1.0)
    assert out.send_mask.tolist() == [True, True, False]


def test_duplicate_sysid_on_two_links_is_refused():
    pair = Pair()
    pair.run(5.0)
    # a second vehicle with sysid 2 shows up on rover 3's link
    imp = MavCodec(system_id=2, component_id=1)
    for _ in range(3):
        pair.deliver(pair.station.receive(2, imp.rover_heartbeat(mode=P.RoverMode.HOLD, armed=False), pair.t))
        out = pair.run(pair.t + 0.5)
    assert pair.fleet.phase_of(1) is Phase.REFUSED and pair.fleet.phase_of(2) is Phase.REFUSED
    assert out.send_mask.tolist() == [True, False, False]
    assert pair.fleet.status(pair.t)["duplicates"] == {"2": ["mem://2", "mem://3"]}
    pair.run(pair.t + 4.0)  # the impostor is gone for longer than the lost timeout
    assert pair.fleet.phase_of(1) is Phase.ACTIVE


def test_same_sysid_in_two_sysid_spaces_is_not_a_duplicate():
    from gcs.fleet.core import Fleet

    pair = Pair()
    slots = [RoverSlot("leader", 1, "zenoh://a/1", "a"), RoverSlot("right", 1, "zenoh://b/1", "b"),
             RoverSlot("left", 2, "zenoh://a/2", "a")]
    st = Station(fleet_from_scenario(SC, slots, frame=FRAME, params=pair.params), [True] * 3)
    fleet = st.fleet
    rover = MavCodec(system_id=1, component_id=1)
    for t in (0.0, 0.5, 1.0):
        st.receive_batch([(slot, rover.rover_heartbeat(mode=P.RoverMode.HOLD, armed=False), t) for slot in (0, 1)])
        st.tick(t)
    assert fleet.phase_of(0) is not Phase.REFUSED and fleet.phase_of(1) is not Phase.REFUSED
    assert st.status(1.0)["duplicates"] == {}
    # within one space the same sysid twice is still refused, and named with its space
    impostor = MavCodec(system_id=2, component_id=1)
    st.receive_batch([(slot, impostor.rover_heartbeat(mode=P.RoverMode.HOLD, armed=False), 1.2) for slot in (0, 2)])
    st.tick(1.3)
    assert fleet.phase_of(2) is Phase.REFUSED and fleet.phase_of(1) is not Phase.REFUSED
    assert st.status(1.3)["duplicates"] == {"a/2": ["zenoh://a/1", "zenoh://a/2"]}
    with pytest.raises(ValueError, match="same sysid"):
        Fleet(slots[:1] * 2, controller=None, path=None, ref_lead=0, v_d=1, limit=None, frame=FRAME)


def test_bring_up_retries_when_commands_are_lost():
    pair = Pair()
    pair.rovers.arming_checks_fail[:] = True
    pair.run(4.0)
    assert all(pair.fleet.phase_of(i) is Phase.ARMING for i in range(3))
    assert pair.fleet.counts["rejected"] >= 3
    pair.rovers.arming_checks_fail[:] = False
    pair.run(7.0)
    assert all(pair.fleet.phase_of(i) is Phase.ACTIVE for i in range(3))


def test_shutdown_sends_hold():
    pair = Pair()
    pair.run(5.0)
    pair.deliver(pair.station.stop(pair.t))
    for s in (1, 2, 3):
        assert pair.rovers.state_of(s)[0] is P.RoverMode.HOLD
    assert all(pair.fleet.phase_of(i) is Phase.STOPPED for i in range(3))


def test_link_down_is_lost_at_once():
    pair = Pair()
    pair.run(5.0)
    pair.deliver(pair.station.link_down(2, pair.t, "token gone"))
    assert pair.fleet.phase_of(2) is Phase.LOST
    assert list(pair.station.link_down(2, pair.t, "again")) == []


def test_telemetry_plan_heading_and_turn_rate_from_global_position_int():
    """Telemetry plan: GLOBAL_POSITION_INT (tick rate) gives heading and, from two
    headings, the turn rate; slow ATTITUDE gives the heading only while hdg is unknown."""
    from protocols.codec import Attitude, GlobalPosition
    from protocols.frames import yaw_ned_to_theta

    assert set(P.GCS_REQUESTED_INTERVALS_S) >= P.GCS_TICK_RATE_STREAMS == {P.MSG_ID_GLOBAL_POSITION_INT}
    assert all(iv >= 1.0 for mid, iv in P.GCS_REQUESTED_INTERVALS_S.items() if mid not in P.GCS_TICK_RATE_STREAMS)
    pair = Pair()
    f = pair.fleet

    def gpi(ms, yaw_ned):
        # at the frame's home (a fix at exactly 0, 0 is ArduPilot's "no position yet": ignored)
        return GlobalPosition(1, 1, ms, FRAME.home_lat_deg, FRAME.home_lon_deg, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_ned)

    f.on_event(0, gpi(1000, 0.10), 1.0)
    f.on_event(0, Attitude(1, 1, 1050, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0), 1.05)  # slow stream: heading not taken
    assert f.th[0] == pytest.approx(yaw_ned_to_theta(0.10))
    f.on_event(0, gpi(1100, 0.15), 1.1)  # 0.05 rad clockwise in 0.1 s -> theta rate -0.5 rad/s
    assert f.th[0] == pytest.approx(yaw_ned_to_theta(0.15))
    assert f.omega[0] == pytest.approx(-0.5, abs=1e-9)
    f.on_event(0, gpi(1200, 2 * math.pi - 0.05), 1.2)  # across north: wraps, 0.2 rad counter-clockwise
    assert f.omega[0] == pytest.approx(2.0, abs=1e-9)
    f.on_event(0, gpi(1300, None), 1.3)  # hdg unknown: ATTITUDE stands in
    f.on_event(0, Attitude(1, 1, 1350, 0.0, 0.0, 1.0, 0.0, 0.0, -0.3), 1.35)
    assert f.th[0] == pytest.approx(yaw_ned_to_theta(1.0)) and f.omega[0] == pytest.approx(0.3)


def test_backlogged_inbox_does_not_make_rovers_lost_but_two_timeouts_do():
    """Heartbeat age is measured against the time up to which the shell has
    drained its inbox (drained_s), capped at two lost timeouts."""
    pair = Pair()
    pair.run(5.0)
    f = pair.fleet
    assert f.phase_of(0) is Phase.ACTIVE
    last = float(f.last_heartbeat_s[0])
    # the shell is backlogged since just after that heartbeat: 4 s later, not lost
    pair.station.tick(last + 4.0, drained_s=last + 0.5)
    assert f.phase_of(0) is Phase.ACTIVE
    # caught up, nothing newer in the inbox: lost
    pair.station.tick(last + 4.1, drained_s=last + 4.1)
    assert f.phase_of(0) is Phase.LOST
    pair2 = Pair()
    pair2.run(5.0)
    last = float(pair2.fleet.last_heartbeat_s[1])
    pair2.station.tick(last + 6.1, drained_s=last)  # backlogged for two timeouts: lost anyway
    assert pair2.fleet.phase_of(1) is Phase.LOST
