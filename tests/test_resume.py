"""A rover back from LOST resumes on its first position (gcs.fleet.resume, issue 14), in memory:
the station against sim's in-memory rovers (StationPair, fake clock), one rover's link cut for 4.5 s
(both ways: its own setpoint timeout stops it), then repaired. Each check runs against the old
behaviour too (every LOST rover through the bring-up again), which it must tell apart."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.fleet.bringup import Phase
from gcs.fleet.resume import Resume
from protocols import profile as P
from test_vehicle_authority import Pair

SLOT, SYSID = 1, 2
GPI_COLUMN = 1  # sim.rover_endpoint.STREAMS[1] is GLOBAL_POSITION_INT


def _old_behaviour(p: Pair) -> None:
    """No rover is ever resumable: back from LOST through the bring-up, as before gcs.fleet.resume."""
    r, on_transition = p.fleet.resume, p.fleet.resume.on_transition
    r.on_transition = lambda *a: (on_transition(*a), r.resumable.fill(False))


def _cut_and_repair(p: Pair, cut_s: float = 4.5, no_positions: bool = False, until_s: float = 2.5) -> dict:
    """Rover SYSID's link cut for ``cut_s`` (> the 3 s lost timeout), then back; its phases and the first
    setpoint it gets after."""
    p.run(5.0)
    assert p.fleet.phase_of(SLOT) is Phase.ACTIVE and p.fleet.mission.start_s is not None
    p.alive.discard(SYSID)
    p.run(p.t + cut_s)
    assert p.fleet.phase_of(SLOT) is Phase.LOST
    assert p.rovers.drain_timeouts(), "the rover's own setpoint timeout fired during the cut"
    if no_positions:  # its position stream no longer flows (e.g. its stream rates were reset)
        p.rovers.interval_s[p.rovers.index(SYSID), GPI_COLUMN] = math.inf
    t_rep, phases, first_sp = p.t, [Phase.LOST], None
    on_phase = p.fleet.checks.on_phase  # the fleet's one transition point calls it at every change

    def seen(i, before, after, *a):
        on_phase(i, before, after, *a)
        if i == SLOT:
            phases.append(after)

    p.fleet.checks.on_phase = seen
    p.alive.add(SYSID)
    n0 = len(p.sent_setpoints)
    while p.t < t_rep + until_s:
        p.step()
        if first_sp is None and any(s == SLOT for s, _ in p.sent_setpoints[n0:]) and phases[-1] is Phase.ACTIVE:
            first_sp = p.t - t_rep
    return {"phases": phases, "setpoint_after_repair_s": first_sp}


@pytest.mark.parametrize("old", [False, True])
def test_a_rover_back_from_a_cut_resumes_on_its_first_position(old):
    """Still armed in GUIDED and streaming after the cut: LOST -> ACTIVE on its first position, no
    stream request, GUIDED or arm; setpoints again within a tick or two of the repair. The old path
    (LOST -> REQUEST_STREAMS -> SET_GUIDED -> WAIT_READY -> ARMING -> ACTIVE) first waits for the 1 Hz
    heartbeat."""
    p = Pair()
    if old:
        _old_behaviour(p)
    r = _cut_and_repair(p)
    assert p.fleet.phase_of(SLOT) is Phase.ACTIVE and p.rovers.state_of(SYSID) == (P.RoverMode.GUIDED, True)
    if old:
        assert Phase.REQUEST_STREAMS in r["phases"] and Phase.ARMING in r["phases"], r
        assert p.fleet.resume.resumed == 0
    else:
        assert r["phases"] == [Phase.LOST, Phase.ACTIVE], r
        assert r["setpoint_after_repair_s"] <= 0.2 + 1e-9, r  # fake clock: its first position, the next tick
        assert p.fleet.resume.resumed == 1
        assert p.fleet.authority.rejoining[SLOT] == (p.fleet.authority.rejoin_speed_max is not None)


def test_without_positions_the_streams_are_requested_again_after_the_wait():
    """Heartbeats come back but no position (its streams do not flow): after ``wait_s`` of its first
    heartbeat the bring-up runs (its streams requested again), and it is ACTIVE once they flow."""
    p = Pair()
    r = _cut_and_repair(p, no_positions=True, until_s=5.0)
    assert r["phases"][:2] == [Phase.LOST, Phase.REQUEST_STREAMS], r
    assert p.fleet.phase_of(SLOT) is Phase.ACTIVE and p.fleet.resume.resumed == 0
    assert np.isfinite(p.rovers.interval_s[p.rovers.index(SYSID), GPI_COLUMN])  # re-requested


def test_disarmed_during_the_cut_waits_for_the_operator_back_after_lost():
    """Disarmed during the cut (someone else, or its failsafe): its first heartbeat after the repair
    sends it to WAITING_OPERATOR with the reason a rover back from LOST gets, never re-armed."""
    p = Pair()
    p.run(5.0)
    p.alive.discard(SYSID)
    p.run(p.t + 4.5)
    i = p.rovers.index(SYSID)
    p.rovers.mode[i], p.rovers.armed[i] = int(P.RoverMode.HOLD), False
    p.alive.add(SYSID)
    p.run(p.t + 3.0)
    assert p.fleet.phase_of(SLOT) is Phase.WAITING_OPERATOR
    assert p.fleet.authority.reason[SLOT] == "back after LOST, disarmed by someone else"
    assert p.rovers.state_of(SYSID) == (P.RoverMode.HOLD, False)


def test_resume_table_of_who_may_resume():
    """Only a rover lost while commanded (ACTIVE, STALE) and armed in GUIDED; a reboot never; a
    held-back heartbeat is due after ``wait_s``."""
    r = Resume(4, wait_s=1.0)
    r.on_transition(0, Phase.ACTIVE, Phase.LOST, True)
    r.on_transition(1, Phase.STALE, Phase.LOST, True)
    r.on_transition(2, Phase.ARMING, Phase.LOST, True)  # lost during its bring-up: the bring-up goes on
    r.on_transition(3, Phase.ACTIVE, Phase.LOST, False)  # its last heartbeat: not armed in GUIDED
    assert r.resumable.tolist() == [True, True, False, False]
    back = r.on_positions([0, 1, 2, 3], [True] * 4, [False, True, False, False])  # rover 1 rebooted
    assert back.tolist() == [True, False, False, False]
    assert r.hold_heartbeat(1, True, True, 10.0) and not r.hold_heartbeat(2, True, True, 10.0)
    assert not r.hold_heartbeat(1, True, False, 10.2)  # not armed in GUIDED: through the table at once
    assert r.due(10.9).tolist() == [] and r.due(11.0).tolist() == [1]
    r.on_transition(0, Phase.LOST, Phase.ACTIVE, True)
    assert r.unconfirmed[0] and r.resumed == 1
    r.heard(0)
    assert not r.unconfirmed[0]
