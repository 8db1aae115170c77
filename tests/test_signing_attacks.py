"""Issue 10's attacks in memory (gcs.station.Station <-> sim.rover_endpoint.RoverFleet, one
datagram link per rover as on Zenoh, fake clock), each against the signed setup (fails, counted
by reason) and against the unsigned setup (succeeds: the test can fail). Plus the routing rule
that holds with or without signing: a frame on one rover's link never moves another rover."""

from __future__ import annotations

import pytest

from gcs.fleet.bringup import Phase
from gcs.fleet.core import fleet_from_scenario
from gcs.fleet.plausibility import PlausibilityParams
from gcs.station import Station
from protocols import profile as P
from protocols.codec import MavCodec, Signing
from sim.rover_endpoint import RoverFleet
from tests.test_station import FRAME, SC, StationPair

KEY = bytes(range(7, 39))
WRONG = bytes(range(50, 82))
WALL0 = 1_765_000_000.0  # the wall clock the fake clock starts at (signing timestamps follow it)


class SignedPair(StationPair):
    """StationPair with the rovers and the station signing with ``key`` (None: the old unsigned setup)."""

    def __init__(self, key: bytes | None, **kw):
        super().__init__(**kw)
        r = self.rovers
        self.rovers = RoverFleet(r.sysids.tolist(), list(zip(r.x, r.y, r.theta)), now_s=0.0, frame=FRAME,
                                 limits=r.limits, signing_key=key)
        self.signing = None if key is None else Signing(key)
        # the position gate off: these tests are about what signing alone stops (an implausible
        # fake is also stopped by the gate: tests/test_plausibility.py)
        self.station = Station(fleet_from_scenario(SC, self.slots, frame=FRAME, params=self.params,
                                                   plausibility=PlausibilityParams(enabled=False)),
                               [True] * len(self.slots), signing=self.signing)
        self.fleet = self.station.fleet
        self.clock()

    def clock(self):
        self.rovers.advance_signing(WALL0 + self.t)
        if self.signing is not None:
            self.signing.advance(WALL0 + self.t)

    def step(self, dt=0.1, sub=2):
        self.clock()
        return super().step(dt, sub)

    def attack(self, via: int, frames: list[bytes]) -> None:
        """Frames put on rover ``via``'s link (its Zenoh down key) by someone else; replies go nowhere."""
        for f in frames:
            self.rovers.receive(f, self.t, via=via)

    def drops(self, sysid: int) -> dict:
        return self.rovers.link_counters()[str(sysid)]


def attacker(key: bytes | None) -> MavCodec:
    """A second client speaking as the GCS (sysid 255, compid 190), unsigned or with a wrong key."""
    sg = None if key is None else Signing(key)
    if sg is not None:
        sg.advance(WALL0 + 100.0)
    return MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg)


@pytest.fixture(scope="module", params=["signed", "unsigned"])
def fleet(request):
    """One fleet per setup, brought up and driving (shared by the attacks below, in order)."""
    pair = SignedPair(KEY if request.param == "signed" else None, duration_s=None)
    pair.run(5.0)
    assert all(pair.fleet.phase_of(i) is Phase.ACTIVE for i in range(3)), [pair.fleet.phase_of(i) for i in range(3)]
    pair.mode = request.param
    return pair


ATTACKERS = {"signed": (None, WRONG), "unsigned": (None,)}


def _reasons(pair, sysid):
    d = pair.drops(sysid)
    return d["unsigned"] + d["bad_signature"]


def test_a_second_client_pushes_rover_2_to_9_5_m_s(fleet):
    i = fleet.rovers.index(2)
    for key in ATTACKERS[fleet.mode]:
        a = attacker(key)
        before = _reasons(fleet, 2)
        fleet.attack(2, [a.setpoint(target_system=2, forward_m_s=9.5, yaw_rate_rad_s=0.0) for _ in range(5)])
        hit = fleet.rovers.target_v[i] * FRAME.metres_per_unit == pytest.approx(9.5)
        if fleet.mode == "signed":
            assert not hit and _reasons(fleet, 2) == before + 5
        else:
            assert hit
    fleet.run(fleet.t + 1.0)


def test_one_command_long_disarms_the_leader(fleet):
    i = fleet.rovers.index(1)
    for key in ATTACKERS[fleet.mode]:
        fleet.attack(1, [attacker(key).arm(target_system=1, arm=False)])
        assert bool(fleet.rovers.armed[i]) == (fleet.mode == "signed")
    assert fleet.mode == "unsigned" or fleet.drops(1)["bad_signature"] >= 1


def test_arm_and_do_set_mode_guided_after_a_disarm(fleet):
    """The attacker re-arms and switches to GUIDED a rover it had disarmed (unsigned) or tries on
    one in HOLD (signed: the rover stays as it is)."""
    i = fleet.rovers.index(3)
    a_ok = attacker(None)
    if fleet.mode == "unsigned":
        fleet.attack(3, [a_ok.arm(target_system=3, arm=False), a_ok.do_set_mode(target_system=3,
                                                                                 mode=P.RoverMode.HOLD)])
        assert not fleet.rovers.armed[i]
    for key in ATTACKERS[fleet.mode]:
        a = attacker(key)
        state = fleet.rovers.state_of(3)
        fleet.attack(3, [a.arm(target_system=3), a.do_set_mode(target_system=3, mode=P.RoverMode.MANUAL)])
        if fleet.mode == "signed":
            assert fleet.rovers.state_of(3) == state
        else:
            assert fleet.rovers.state_of(3) == (P.RoverMode.MANUAL, True)


def test_set_message_interval_turns_off_the_position_stream(fleet):
    i = fleet.rovers.index(2)
    col = 1  # GLOBAL_POSITION_INT in sim.rover_endpoint.STREAMS
    for key in ATTACKERS[fleet.mode]:
        fleet.attack(2, [attacker(key).set_message_interval(
            target_system=2, message_id=P.MSG_ID_GLOBAL_POSITION_INT, interval_s=None)])
        off = fleet.rovers.interval_s[i, col] == float("inf")
        assert off == (fleet.mode == "unsigned")


@pytest.mark.parametrize("fleet", ["signed"], indirect=True)  # the attacks above took the unsigned one over
def test_the_signed_fleet_still_drives_after_those_attacks(fleet):
    taken = fleet.rovers.stats["setpoint_taken"]
    fleet.run(fleet.t + 2.0)
    assert fleet.rovers.stats["setpoint_taken"] >= taken + 30  # 3 rovers x 10 Hz x 2 s, give or take
    assert all(fleet.fleet.phase_of(i) is Phase.ACTIVE for i in range(3))
    assert fleet.rovers.stats["setpoint_taken"] > 0 and all(c["events"] > 0 for c in fleet.station.counters().values())


@pytest.mark.parametrize("fleet", ["signed"], indirect=True)  # replay protection needs signing
def test_a_captured_signed_frame_replayed_is_dropped(fleet):
    frame = next(f for slot, fs in fleet.station.stop(fleet.t) for f in fs if slot == 1)  # a signed HOLD
    fleet.attack(2, [frame])  # once: a real GCS frame, taken
    assert fleet.rovers.state_of(2)[0] == P.RoverMode.HOLD
    fleet.rovers.mode[fleet.rovers.index(2)] = int(P.RoverMode.GUIDED)
    fleet.attack(2, [frame, frame])
    assert fleet.rovers.state_of(2)[0] == P.RoverMode.GUIDED and fleet.drops(2)["replayed"] == 2


def test_the_gcs_drops_a_fake_position_of_the_leader(fleet):
    """A fake GLOBAL_POSITION_INT on the leader's up key (unsigned, or with a wrong key)."""
    fake = MavCodec(system_id=1, component_id=1, signing=None)
    frame = fake.global_position_int(time_boot_ms=1, lat_deg=FRAME.home_lat_deg + 0.01, lon_deg=FRAME.home_lon_deg,
                                     alt_m=0.0, relative_alt_m=0.0, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0,
                                     heading_rad=0.0)
    fleet.station.receive(0, frame, fleet.t)
    moved = float(fleet.fleet.y[0]) > 1000.0  # 0.01 deg north of home: ~1112 m (the paper's world is +-400)
    if fleet.mode == "signed":
        assert not moved and fleet.station.counters()[0]["unsigned"] == 1
        assert fleet.station.status(fleet.t)["rovers"][0]["drops"]["unsigned"] == 1
    else:
        assert moved


def test_hold_with_target_0_on_rover_3s_key_moves_only_rover_3(fleet):
    """Broadcast on one rover's link acts on that rover alone (with a valid signature where signing
    is on: an authorised client's mistake); on a shared link it is every rover, as ArduPilot on one network."""
    fleet.rovers.mode[:] = int(P.RoverMode.GUIDED)
    sg = None if fleet.mode == "unsigned" else Signing(KEY)
    if sg is not None:
        sg.advance(WALL0 + fleet.t + 1000.0)
    c = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg)
    fleet.attack(3, [c.do_set_mode(target_system=0, mode=P.RoverMode.HOLD)])
    modes = [fleet.rovers.state_of(s)[0] for s in (1, 2, 3)]
    assert modes == [P.RoverMode.GUIDED, P.RoverMode.GUIDED, P.RoverMode.HOLD]
    fleet.rovers.receive(c.do_set_mode(target_system=0, mode=P.RoverMode.HOLD), fleet.t, via=None)
    assert [fleet.rovers.state_of(s)[0] for s in (1, 2, 3)] == [P.RoverMode.HOLD] * 3


def test_setup_signing_sets_the_key_and_from_then_on_unsigned_frames_are_dropped():
    """The simulated rover takes SETUP_SIGNING like ArduPilot: key stored, signing from then on."""
    rovers = RoverFleet([5], [(0.0, 0.0, 0.0)], now_s=0.0, frame=FRAME)
    gcs = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID)
    rovers.receive(gcs.arm(target_system=5), 0.0, via=5)
    assert rovers.state_of(5)[1]
    rovers.receive(gcs.setup_signing(target_system=5, secret_key=KEY, initial_timestamp=10), 0.0, via=5)
    rovers.receive(gcs.arm(target_system=5, arm=False), 0.0, via=5)
    assert rovers.state_of(5)[1] and rovers.link_counters()["5"]["unsigned"] == 1
    sg = Signing(KEY, timestamp=100)
    signed = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg)
    out = rovers.receive(signed.arm(target_system=5, arm=False), 0.0, via=5)
    assert not rovers.state_of(5)[1]
    ack = MavCodec(system_id=255, component_id=190, datagrams=True, signing=Signing(KEY)).feed(out[0][1])
    assert ack and ack[0].result == P.MavResult.ACCEPTED  # the rover signs its answers
    # all-zero key with timestamp 0: signing off again (ArduPilot's rule)
    rovers.receive(signed.setup_signing(target_system=5, secret_key=bytes(32), initial_timestamp=0), 0.0, via=5)
    rovers.receive(gcs.arm(target_system=5), 0.0, via=5)
    assert rovers.state_of(5)[1]
