"""Vehicle-state authority and leader loss, in memory (no network): gcs.fleet.authority,
gcs.fleet.leader_loss, the operator commands through Station.command, against sim's in-memory
rovers (StationPair, fake clock). Each behaviour is checked against the policy that undoes it
(rearm = "auto", no rejoin cap, on_leader_loss = "hold"), so every test can fail."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

from gcs.fleet.authority import REBOOT_MARGIN_MS, Authority, find_rover
from gcs.fleet.bringup import Phase
from gcs.fleet.core import Fleet, FleetParams, RoverSlot
from gcs.fleet.leader_loss import FormationRoles, assign_slots, check_policy, slot_positions, successor
from gcs.station import Station
from protocols import command as C
from protocols import profile as P
from protocols.codec import GlobalPosition, MavCodec
from sim.kinematics import VehicleLimits
from sim.rover_endpoint import RoverFleet
from test_station import FRAME, SC, StationPair

OTHER_GCS = MavCodec(system_id=200, component_id=190)  # someone else's ground station


@functools.cache
def controller():
    """One fuzzy formation controller for the module (stateless; its surface tables take seconds)."""
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import DEFAULT_GAINS

    return FuzzyFormationController(SC.formation(), DEFAULT_GAINS, surface=True)


class Pair(StationPair):
    """StationPair (test_station) with FleetParams overrides and the module's one controller."""

    def __init__(self, **params) -> None:
        a = SC.actuator
        lim = VehicleLimits(min_speed=a.min_speed, max_speed=a.max_speed, max_turn_rate=a.max_turn_rate,
                            max_accel=a.max_accel)
        self.t = 0.0
        self.rovers = RoverFleet([1, 2, 3], np.c_[SC.start_poses()], now_s=0.0, frame=FRAME, limits=lim)
        self.slots = [RoverSlot(n, s, f"mem://{s}") for n, s in zip(SC.names, (1, 2, 3))]
        self.params = FleetParams(**params)
        fleet = Fleet(self.slots, controller=controller(), path=SC.path, ref_lead=SC.ref_lead, v_d=SC.v_d,
                      limit=SC.actuator.limit, frame=FRAME, params=self.params)
        self.station = Station(fleet, [True] * 3)
        self.fleet = fleet
        self.slot_of = {s.sysid: i for i, s in enumerate(self.slots)}
        self.alive = {1, 2, 3}
        self.next_hb_s = 0.0
        self.sent_setpoints = []
        self._peek = [MavCodec(system_id=s.sysid, component_id=1, datagrams=True) for s in self.slots]


def pair(**params) -> Pair:
    return Pair(**params)


def cmd(p: StationPair, **req) -> C.Reply:
    reply, out = p.station.command(json.dumps({"v": 1} | req).encode(), p.t)
    p.deliver(out)
    return reply


def other_gcs(p: StationPair, sysid: int, frame: bytes) -> None:
    p.rovers.receive(frame, p.t, via=sysid)


# ------------------------------------------------------------ someone else's action

@pytest.mark.parametrize("rearm", ["operator", "auto"])
def test_disarmed_by_someone_else_waits_for_the_operator_unless_auto(rearm):
    p = pair(rearm=rearm)
    p.run(5.0)
    assert p.fleet.phase_of(1) is Phase.ACTIVE
    other_gcs(p, 2, OTHER_GCS.arm(target_system=2, arm=False))
    p.run(p.t + 8.0)  # several retry periods
    if rearm == "auto":  # the old behaviour: re-armed without asking
        assert p.fleet.phase_of(1) is Phase.ACTIVE and p.rovers.state_of(2) == (P.RoverMode.GUIDED, True)
        return
    assert p.fleet.phase_of(1) is Phase.WAITING_OPERATOR
    assert p.rovers.state_of(2)[1] is False  # not re-armed
    r = p.fleet.status(p.t)["rovers"][1]
    assert (r["phase"], r["reason"]) == ("WAITING_OPERATOR", "disarmed by someone else")
    assert not p.sent_setpoints or all(s != 1 for s, _ in p.sent_setpoints[-30:])  # no setpoints to it
    reply = cmd(p, cmd="readmit", rover=2)
    assert reply.ok, reply
    p.run(p.t + 3.0)
    assert p.fleet.phase_of(1) is Phase.ACTIVE and p.rovers.state_of(2) == (P.RoverMode.GUIDED, True)


def test_left_guided_reason_names_the_mode_and_release_is_refused():
    p = pair()
    p.run(5.0)
    other_gcs(p, 3, OTHER_GCS.do_set_mode(target_system=3, mode=P.RoverMode.MANUAL))
    p.run(p.t + 3.0)
    assert p.fleet.phase_of(2) is Phase.WAITING_OPERATOR
    assert p.fleet.authority.reason[2] == "left GUIDED (mode MANUAL)"
    assert p.rovers.state_of(3) == (P.RoverMode.MANUAL, True)  # the GCS did not fight it
    reply = cmd(p, cmd="release", rover=3)
    assert not reply.ok and reply.reason == "rover 3 (left) is WAITING_OPERATOR (left GUIDED (mode MANUAL)); use readmit"


def gpi(sysid, ms, fleet=None):
    """A GLOBAL_POSITION_INT of ``sysid`` at boot time ``ms``: at the rover's own pose in ``fleet``
    (a plausible fix: the position gate would drop a jump before the boot time is looked at)."""
    lat, lon = 47.0, 8.0
    if fleet is not None:
        i = fleet.slot_of(sysid) if hasattr(fleet, "slot_of") else sysid - 1
        lat, lon, _ = fleet.frame.world_to_global(float(fleet.x[i]), float(fleet.y[i]), 0.0)
    return GlobalPosition(sysid, 1, ms, float(lat), float(lon), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("rearm", ["operator", "auto"])
def test_boot_time_going_back_is_a_reboot(rearm):
    p = pair(rearm=rearm)
    p.run(5.0)
    f = p.fleet
    ms = int(f.authority.boot_ms[2])
    assert ms > REBOOT_MARGIN_MS
    f.on_event(2, gpi(3, ms - REBOOT_MARGIN_MS // 2, f), p.t)  # a reordered datagram: not a reboot
    assert f.phase_of(2) is Phase.ACTIVE
    sends = f.on_event(2, gpi(3, 200, f), p.t)
    if rearm == "auto":
        assert f.phase_of(2) is Phase.REQUEST_STREAMS and f.authority.reboots[2] == 1
        return
    assert f.phase_of(2) is Phase.WAITING_OPERATOR and sends  # streams asked again, nothing else
    assert f.status(p.t)["rovers"][2]["reason"] == "rebooted"
    # the 32-bit wrap of time_boot_ms is not a reboot
    a = Authority(1)
    a.reboots_in([0], [P.TIME_BOOT_MS_MODULUS - 50])
    assert not a.reboots_in([0], [30]).any()
    assert a.reboots_in([0], [10]).tolist() == [False] and a.reboots_in([0], [0]).tolist() == [False]


def test_back_from_lost_disarmed_waits_still_guided_resumes():
    p = pair()
    p.run(5.0)
    p.deliver(p.station.link_down(2, p.t, "token gone"))
    p.run(p.t + 1.0)
    assert p.fleet.phase_of(2) is Phase.ACTIVE  # back armed in GUIDED (a link glitch): resumes
    p.deliver(p.station.link_down(2, p.t, "token gone"))
    p.rovers.mode[2], p.rovers.armed[2] = int(P.RoverMode.HOLD), False  # power-cycled meanwhile
    p.run(p.t + 3.0)
    assert p.fleet.phase_of(2) is Phase.WAITING_OPERATOR
    assert p.fleet.authority.reason[2] == "back after LOST, disarmed by someone else"


# ------------------------------------------------------------ hold / release, rejoin cap

def test_hold_release_and_the_rejoin_speed_cap():
    """Hold a follower 20 s while the formation drives on, release it: it catches up at the cap
    (6 units/s); the uncapped command was above it (the cap bit, so without it the rover would go
    faster: the fleet counts those ticks)."""
    p = pair(rejoin_speed_max=6.0)
    p.run(20.0)
    assert cmd(p, cmd="hold", rover="left").ok
    p.run(p.t + 1.0)
    assert p.fleet.phase_of(2) is Phase.HELD and p.rovers.state_of(3) == (P.RoverMode.HOLD, True)
    assert not cmd(p, cmd="hold", rover=3).ok
    p.run(p.t + 20.0)
    assert p.fleet.phase_of(2) is Phase.HELD
    p.sent_setpoints.clear()
    assert cmd(p, cmd="release", rover=3).ok
    p.run(p.t + 12.0)  # bring-up, then the acceleration ramp (2 units/s^2)
    assert p.fleet.phase_of(2) is Phase.ACTIVE and p.fleet.authority.rejoining[2]
    assert max(ev.vx_m_s for s, ev in p.sent_setpoints if s == 2) == pytest.approx(6.0, abs=1e-3)
    assert p.fleet.authority.capped_ticks[2] > 10
    assert p.fleet.authority.capped_ticks[[0, 1]].tolist() == [0, 0]  # the others never rejoined


def test_commands_refused_with_the_reason():
    p = pair()
    p.run(5.0)
    assert cmd(p, cmd="readmit", rover=9).reason == "no such rover 9"
    assert cmd(p, cmd="readmit", rover=2).reason == "rover 2 (right) is ACTIVE"
    assert cmd(p, cmd="release", rover="right").reason == "rover 2 (right) is ACTIVE"
    assert not cmd(p, cmd="leader-loss", policy="wait").ok
    p.deliver(p.station.link_down(0, p.t, "token gone"))
    assert cmd(p, cmd="hold", rover=1).reason == "rover 1 (leader) is LOST"
    reply, _ = p.station.command(b"{not json", p.t)
    assert not reply.ok and "not a JSON command" in reply.reason
    reply, _ = p.station.command(b'{"v": 2, "cmd": "hold", "rover": 1}', p.t)
    assert not reply.ok and "version 2" in reply.reason
    with pytest.raises(C.CommandError, match="unknown field"):
        C.decode_request(b'{"v": 1, "cmd": "hold", "rover": 1, "rovr": 2}')
    assert C.decode_request(C.encode_request(C.Request("hold", rover=3))) == C.Request("hold", rover=3)
    assert find_rover(p.slots, "3") == 2 and find_rover(p.slots, "nobody") is None


# ------------------------------------------------------------ leader loss

@pytest.mark.parametrize("policy", ["hold", "promote"])
def test_leader_lost_followers_held_or_one_promoted(policy):
    p = pair()
    p.run(40.0)
    p.alive.discard(1)
    p.deliver(p.station.link_down(0, p.t, "token gone"))
    if policy == "promote":
        assert cmd(p, cmd="leader-loss", policy="promote").reason == "on_leader_loss: hold -> promote"
    f = p.fleet
    s0 = f.mission.path.project(f.x[1:], f.y[1:])
    p.sent_setpoints.clear()
    p.run(p.t + 20.0)
    s1 = f.mission.path.project(f.x[1:], f.y[1:])
    st = f.status(p.t)["authority"]
    tail = [ev.vx_m_s for s, ev in p.sent_setpoints[-20:] if s in (1, 2)]
    if policy == "hold":
        assert st["state"] == "holding" and st["leader"] == "leader"
        assert max(abs(v) for v in tail) == 0.0 and np.all(np.abs(f.v[1:]) < 0.05)  # stopped (braking ramp)
        assert np.all(np.abs(s1 - s0) < 20.0)
        return
    assert st["state"] == "promoted" and st["leader"] == "right" and st["promotions"] == 1
    assert st["order"] == ["right", "leader", "left"]  # left keeps its side; the old leader gets the free slot
    # the fleet continues along the path: the new leader at ~v_d, left falling back to its new slot
    assert s1[0] - s0[0] > 50.0 and s1[1] - s0[1] > 10.0


def test_successor_and_slot_assignment():
    from gcs.control.path import LinePath

    path = LinePath(0.0, 0.0, 0.0)
    x, y = np.array([100.0, 0.0, 50.0, -400.0]), np.array([0.0, 10.0, 300.0, 0.0])
    assert successor(path, (100.0, 0.0), x, y, [1, 2, 3]) == 1  # gap + cross-track: 100 + 10 < 50 + 300 < 500
    assert successor(path, (100.0, 0.0), x, y, []) is None
    # a column: the rover behind moves up into the slot the promoted one left
    sx, sy = slot_positions(0.0, 0.0, 0.0, [-10.0, -20.0], [0.0, 0.0])
    assert assign_slots([-21.0], [0.0], sx, sy).tolist() == [1]
    assert assign_slots([-12.0, -19.0], [1.0, 0.0], sx, sy).tolist() == [0, 1]
    # a V keeps each side
    sx, sy = slot_positions(0.0, 0.0, 0.0, [-5.0, -5.0], [-3.0, 3.0])
    assert assign_slots([-5.0], [2.5], sx, sy).tolist() == [1]
    roles = FormationRoles(3, [0.0, -5.0, -5.0], [0.0, -3.0, 3.0], "promote")
    changed, hold = roles.update(1.0, path, np.array([10.0, 5.0, 5.0]), np.array([0.0, -3.0, 3.0]), np.zeros(3),
                                 np.array([False, True, True]))
    assert changed and not hold and roles.leader in (1, 2) and sorted(roles.order.tolist()) == [0, 1, 2]
    with pytest.raises(ValueError, match="on_leader_loss"):
        check_policy("wait")


def test_in_process_promote_numbers():
    """The lab harness behind docs/faults-vehicle.md: with promote the fleet goes on along the
    path and re-forms; with hold it stands (the numbers themselves are not asserted)."""
    from gcs.lab.leader_loss import run

    got = {pol: run(SC, controller(), policy=pol, kill_s=60.0, duration_s=150.0, window_s=30.0)
           for pol in ("hold", "promote")}
    assert got["hold"]["leader_progress"] == 0.0
    assert got["promote"]["leader_progress"] > 300.0 and got["promote"]["new_leader"] != "leader"


# ------------------------------------------------------------ config and the I/O shell's side

def test_config_keys_and_a_cap_that_cannot_catch_up(tmp_path):
    from gcs.io.config import ConfigError, config_from_dict
    from gcs.io.operator import authority_params
    from gcs.io.service import build_fleet

    base = {"fleet": {"name": "t", "scenario": str(SC.source)},
            "rovers": [{"role": n, "url": f"udp://127.0.0.1:{14550 + i}", "sysid": i + 1}
                       for i, n in enumerate(SC.names)]}
    cfg = config_from_dict(base | {"fleet": base["fleet"] | {"rearm": "auto", "on_leader_loss": "promote",
                                                             "rejoin_speed_max_m_s": 8.0}}, tmp_path / "f.toml")
    fleet, _, _ = build_fleet(cfg)
    assert fleet.authority.rearm == "auto" and fleet.mission.roles.policy == "promote"
    assert fleet.authority.rejoin_speed_max == 8.0
    assert authority_params(config_from_dict(base, tmp_path / "f.toml"), SC) == {
        "rearm": "operator", "rejoin_speed_max": 1.5 * SC.v_d, "on_leader_loss": "hold"}
    with pytest.raises(ConfigError, match=r"f.toml: key 'fleet.rejoin_speed_max_m_s' = 4.0 must be above"):
        build_fleet(config_from_dict(base | {"fleet": base["fleet"] | {"rejoin_speed_max_m_s": 4.0}},
                                     tmp_path / "f.toml"))
    with pytest.raises(ConfigError, match="rearm"):
        config_from_dict(base | {"fleet": base["fleet"] | {"rearm": "always"}}, tmp_path / "f.toml")


class _Query:
    def __init__(self, payload: bytes, attachment=None):
        import zenoh

        self.payload = zenoh.ZBytes(payload)
        self.attachment = None if attachment is None else zenoh.ZBytes(attachment)
        self.replies = []

    def reply(self, key, data):
        self.replies.append((key, data))


class _Session:
    def declare_queryable(self, key, cb):
        self.key, self.cb = key, cb
        return self


def test_operator_commands_reply_audit_with_credential_and_survive_a_broken_log(tmp_path):
    from gcs.io.operator import OperatorCommands

    p = pair()
    p.run(5.0)
    ops = OperatorCommands(_Session(), "t", tmp_path / "audit" / "commands.jsonl")
    q1, q2 = _Query(b'{"v": 1, "cmd": "hold", "rover": 2}', b"operator-7"), _Query(b'{"v": 1, "cmd": "x"}')
    ops._on_query(q1)
    ops._on_query(q2)
    sent = []
    assert ops.serve(p.station, p.t, sent.append) == 2
    assert C.decode_reply(q1.replies[0][1]).ok and not C.decode_reply(q2.replies[0][1]).ok
    assert q1.replies[0][0] == "fleet/t/cmd" and p.fleet.phase_of(1) is Phase.HELD
    lines = [json.loads(x) for x in (tmp_path / "audit/commands.jsonl").read_text().splitlines()]
    assert [(a["credential"], a["ok"]) for a in lines] == [("operator-7", True), ("unknown", False)]
    assert lines[0]["request"] == {"v": 1, "cmd": "hold", "rover": 2}
    ops.audit = tmp_path  # a directory: the write fails, the command still applies
    ops._on_query(_Query(b'{"v": 1, "cmd": "release", "rover": 2}'))
    ops.serve(p.station, p.t, sent.append)
    assert ops.counts == {"accepted": 2, "refused": 1, "busy": 0, "audit_write_errors": 1}
    assert p.fleet.phase_of(1) is Phase.REQUEST_STREAMS


def test_gcs_status_shows_why_a_rover_waits():
    from gcs.commands.status import render_table

    st = {"fleet": "t", "rovers": [{"name": "left", "sysid": 3, "phase": "WAITING_OPERATOR", "reason": "rebooted"},
                                   {"name": "right", "sysid": 2, "phase": "ACTIVE", "reason": None}]}
    rows = render_table(st).splitlines()
    assert "WAITING_OPERATOR (rebooted)" in rows[2] and rows[3].split()[:3] == ["right", "2", "ACTIVE"]


def test_lost_during_bring_up_goes_on_with_it_lost_after_active_waits():
    """The operator's consent (starting `gcs run`, a readmit) lasts until the rover is ACTIVE."""
    p = pair()
    f = p.fleet
    p.rovers.arming_checks_fail[2] = True  # rover 3 stays in ARMING
    p.run(3.0)
    assert f.phase_of(2) is Phase.ARMING
    p.deliver(p.station.link_down(2, p.t, "token gone"))
    p.rovers.arming_checks_fail[2] = False
    p.run(p.t + 4.0)
    assert f.phase_of(2) is Phase.ACTIVE  # back from LOST disarmed, but never active: bring-up went on
    p.deliver(p.station.link_down(2, p.t, "token gone"))
    p.rovers.mode[2], p.rovers.armed[2] = int(P.RoverMode.HOLD), False
    p.run(p.t + 3.0)
    assert f.phase_of(2) is Phase.WAITING_OPERATOR  # it had been active: the consent was used
