"""Issue 10, the Zenoh half: the attacks of the issue's table that go through Zenoh fail against the
secure default (TLS + mTLS + user/password + the router's access control) and succeed against the
``--insecure`` setup (so each check can fail), and no process of a running secure fleet listens on
a non-loopback or wildcard address.

One secure fleet for the module (router, one sim process hosting rovers 1-3 with the ``sim``
credential, `gcs run` with the ``gcs`` credential) and one insecure fleet (router + sim, plain tcp).
The rover side is read from the sim's latency receipts (every speed setpoint that reached a rover,
with the sender's time_boot_ms stamp): attack frames carry stamps from ATTACK_STAMP up. Every
negative result is bounded by a canary: a legitimate frame sent after the attack whose arrival
proves the attack frames had their chance.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
from contextlib import ExitStack
from pathlib import Path

import pytest

from fleetbase.links import LinkError
from fleetbase.ports import free_port
from fleetbase.zenoh_security import SecurityError, ZenohSecurity, load_role
from fleetbase.zenoh_session import open_zenoh
from gcs.commands.demo import GAINS, GCS, HOME, SCENARIO
from protocols import keys
from protocols.codec import GlobalPosition, Heartbeat, MavCodec
from tests.helpers import (INSECURE, SECURE_FLEET, Processes, listening_sockets, not_loopback, process_tree,
                           secure_args, wait_for)

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
ATTACK_STAMP = 3_000_000_000          #: time_boot_ms of attack setpoints and fake poses (the GCS's are far lower)
CANARY_STAMP = 2_000_000_000
FAKE_LAT_DEG = HOME[0] + 0.01         #: ~1.1 km north of home: a fake leader pose
INSECURE_FLEET = "open"


class Observer:
    """Every sample on a fleet's up keys, as (sysid, frame events), from a session of our own."""

    def __init__(self, session, fleet: str) -> None:
        self.events: list = []
        self.lock = threading.Lock()
        self.codecs: dict[int, MavCodec] = {}
        self.sub = session.declare_subscriber(keys.all_mavlink_up(fleet), self._on)

    def _on(self, sample) -> None:
        sysid = keys.parse_rover_key(str(sample.key_expr)).sysid
        with self.lock:
            codec = self.codecs.setdefault(sysid, MavCodec(system_id=255, component_id=190, datagrams=True))
            self.events += [(sysid, e) for e in codec.feed(sample.payload.to_bytes())]

    def find(self, pred):
        with self.lock:
            return [(s, e) for s, e in self.events if pred(s, e)]


@dataclasses.dataclass
class Fleet:
    fleet: str
    endpoint: str
    receipts: Path
    procs: Processes
    secrets: Path | None
    sessions: list

    def session(self, role: str | None = None, security: ZenohSecurity | None = None, timeout_s: float = 15.0):
        if security is None and self.secrets is not None:
            security = load_role(self.secrets, role)
        s = open_zenoh("client", [self.endpoint], (), timeout_s, security=security)
        self.sessions.append(s)
        return s

    def receipt_stamps(self, sysid: int) -> set[int]:
        if not self.receipts.exists():
            return set()
        rows = [line.split(",") for line in self.receipts.read_text().splitlines() if line.count(",") == 2]
        return {int(stamp) for s, stamp, _ in rows if int(s) == sysid}


def _sim(procs: Processes, fleet: str, ep: str, secrets, receipts: Path):
    cmd = [sys.executable, "-m", "sim.rover", "--fleet", fleet, "--sysid", "1", "--sysid", "2", "--sysid", "3",
           "--zenoh-connect", ep, *secure_args(secrets, "sim"), "--receipts", str(receipts),
           "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--rate-hz", "20", "--log-level", "WARNING"]
    return procs.start("sim", cmd)


def _gcs_config(tmp: Path, fleet: str, ep: str, secrets: Path) -> Path:
    rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://{fleet}/{i + 1}"\n'
                     for i, n in enumerate(("leader", "right", "left")))
    cfg = tmp / "fleet.toml"
    cfg.write_text(f'[fleet]\nname = "{fleet}"\nscenario = "{SCENARIO}"\ngains = "{GAINS}"\nduration_s = 3600.0\n'
                   f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                   f'[zenoh]\nmode = "client"\nconnect = ["{ep}"]\n'
                   f'[security]\nsecrets_dir = "{secrets}"\nrole = "gcs"\n{rovers}')
    return cfg


@pytest.fixture(scope="module")
def secure_fleet(fleet_secrets, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("secure-fleet")
    ep = f"tls/127.0.0.1:{free_port()}"
    with ExitStack() as stack:
        procs = Processes(stack, tmp, ROOT)
        procs.router(ep, fleet_secrets)
        _sim(procs, SECURE_FLEET, ep, fleet_secrets, tmp / "receipts.csv")
        procs.start("gcs", [*GCS, "run", "--config", str(_gcs_config(tmp, SECURE_FLEET, ep, fleet_secrets))])
        f = Fleet(SECURE_FLEET, ep, tmp / "receipts.csv", procs, fleet_secrets, [])
        stack.callback(lambda: [s.close() for s in f.sessions])
        obs = Observer(f.session("operator"), SECURE_FLEET)
        # the secure fleet works: the GCS (gcs credential) armed every rover (sim credential) through the router
        wait_for(lambda: {s for s, e in obs.find(lambda s, e: isinstance(e, Heartbeat) and e.armed)} == {1, 2, 3},
                 60, "the GCS to arm rovers 1-3 over TLS", poll_s=0.1)
        f.observer = obs
        yield f


@pytest.fixture(scope="module")
def insecure_fleet(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("insecure-fleet")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with ExitStack() as stack:
        procs = Processes(stack, tmp, ROOT)
        procs.router(ep)  # --insecure
        _sim(procs, INSECURE_FLEET, ep, None, tmp / "receipts.csv")
        f = Fleet(INSECURE_FLEET, ep, tmp / "receipts.csv", procs, None, [])
        stack.callback(lambda: [s.close() for s in f.sessions])
        f.observer = Observer(f.session(), INSECURE_FLEET)
        wait_for(lambda: f.observer.find(lambda s, e: isinstance(e, Heartbeat) and s == 2), 60, "rover 2's HEARTBEAT")
        yield f


def _signing(f: Fleet):
    """The fleet's MAVLink signing (the secrets' key, clock at now) in a secure fleet, else None."""
    if f.secrets is None:
        return None
    import time

    from fleetbase.signing_key import DEFAULT_NAME, load_key_file
    from protocols.codec.signing import Signing

    s = Signing(load_key_file(f.secrets / DEFAULT_NAME, "the secrets' signing key"))
    s.advance(time.time())
    return s


def _command_rover2(f: Fleet, attacker) -> set[int]:
    """The attacker puts 20 SET_POSITION_TARGET_LOCAL_NED at 9.5 m/s and an ARM on rover 2's down key;
    then a canary setpoint from the legitimate GCS. Returns the attack stamps that reached rover 2."""
    # in the secure fleet the frames carry the fleet's MAVLink signature (the attacker stole the key):
    # what stops them is the router's ACL, not signing (tests/test_signing_integration.py: signing alone)
    bad = MavCodec(system_id=77, component_id=190, datagrams=True, signing=_signing(f))
    down = keys.mavlink_down(f.fleet, 2)
    for i in range(20):
        attacker.put(down, bad.setpoint(target_system=2, forward_m_s=9.5, yaw_rate_rad_s=0.0,
                                        time_boot_ms=ATTACK_STAMP + i))
    attacker.put(down, bad.arm(target_system=2))
    gcs = f.session("gcs")
    ok = MavCodec(system_id=255, component_id=190, datagrams=True, signing=_signing(f))

    def canary_in():
        gcs.put(down, ok.setpoint(target_system=2, forward_m_s=0.0, yaw_rate_rad_s=0.0, time_boot_ms=CANARY_STAMP))
        return CANARY_STAMP in f.receipt_stamps(2)

    wait_for(canary_in, 30, "the canary setpoint in rover 2's receipts", poll_s=0.5)
    return {s for s in f.receipt_stamps(2) if s >= ATTACK_STAMP}


def test_watcher_cannot_command_rover_2(secure_fleet):
    got = _command_rover2(secure_fleet, secure_fleet.session("watcher"))
    assert got == set()


def test_anyone_commands_rover_2_when_insecure(insecure_fleet):
    got = _command_rover2(insecure_fleet, insecure_fleet.session())
    assert got == {ATTACK_STAMP + i for i in range(20)}
    # and the attacker's ARM armed it (nothing else arms the rovers of this fleet)
    wait_for(lambda: insecure_fleet.observer.find(lambda s, e: s == 2 and isinstance(e, Heartbeat) and e.armed),
             10, "rover 2 armed by the attacker")


def _fake_leader_pose(f: Fleet, attacker) -> list:
    """The attacker (holding rover 2's host credential) puts a fake GLOBAL_POSITION_INT of rover 1 on
    rover 1's up key, then a canary on rover 2's own key. Returns the fake poses a GCS-side subscriber got."""
    fake = MavCodec(system_id=1, component_id=1, datagrams=True)
    canary = MavCodec(system_id=2, component_id=1, datagrams=True)
    pose = dict(lat_deg=FAKE_LAT_DEG, lon_deg=HOME[1], alt_m=0.0, relative_alt_m=0.0, vn_m_s=9.0, ve_m_s=0.0, vd_m_s=0.0,
                heading_rad=0.0)
    for i in range(10):
        attacker.put(keys.mavlink_up(f.fleet, 1), fake.global_position_int(time_boot_ms=ATTACK_STAMP + i, **pose))

    def canary_in():
        attacker.put(keys.mavlink_up(f.fleet, 2), canary.global_position_int(time_boot_ms=CANARY_STAMP, **pose))
        return f.observer.find(lambda s, e: isinstance(e, GlobalPosition) and e.time_boot_ms == CANARY_STAMP)

    wait_for(canary_in, 30, "rover 2's own canary pose at the GCS side", poll_s=0.3)
    return f.observer.find(lambda s, e: s == 1 and isinstance(e, GlobalPosition) and e.time_boot_ms >= ATTACK_STAMP)


def test_rover_2_credential_cannot_fake_the_leader_pose(secure_fleet):
    assert _fake_leader_pose(secure_fleet, secure_fleet.session("rover-2")) == []
    # nor publish as the GCS on another rover's down key
    assert _command_rover2(secure_fleet, secure_fleet.session("rover-2")) == set()


def test_anyone_fakes_the_leader_pose_when_insecure(insecure_fleet):
    assert len(_fake_leader_pose(insecure_fleet, insecure_fleet.session())) == 10


@pytest.mark.parametrize("how", ["plain tcp", "wrong password", "other CA", "mismatched key"])
def test_no_session_without_the_fleets_credentials(secure_fleet, how, tmp_path):
    from gcs.io.secrets import init_secrets

    gcs = load_role(secure_fleet.secrets, "gcs")
    ep = secure_fleet.endpoint
    if how == "plain tcp":
        sec, ep = ZenohSecurity.plain(), ep.replace("tls/", "tcp/")
    elif how == "wrong password":
        sec = dataclasses.replace(gcs, password="guess")
    elif how == "other CA":
        init_secrets(tmp_path / "s", SECURE_FLEET, {"sim": (1, 2, 3)})
        sec = load_role(tmp_path / "s", "gcs")
    else:
        other = load_role(secure_fleet.secrets, "watcher")   # a valid CA file, but the key does not match the cert
        sec = dataclasses.replace(gcs, key=other.key)
    before = len(secure_fleet.procs.log("router"))
    with pytest.raises((LinkError, SecurityError)):
        open_zenoh("client", [ep], (), 1.5, security=sec)
    # visible in the router's log (zenoh's own lines: the TLS handshake or the login refused); a key that
    # does not match its certificate fails in the client already (the LinkError above)
    seen = {"plain tcp": "InvalidContentType", "wrong password": "Invalid password", "other CA": "zenoh_link_tls"}
    if how in seen:
        wait_for(lambda: seen[how] in secure_fleet.procs.log("router")[before:], 10, f"the router logging {seen[how]!r}")


def test_a_running_secure_fleet_listens_on_loopback_only(secure_fleet, tmp_path):
    import os

    socks = listening_sockets(process_tree(os.getpid()))
    assert any(s[2] == secure_fleet.endpoint.split("/", 1)[1] for s in socks), socks  # the router's, seen
    assert not_loopback(socks) == []
    # the check can fail: a wildcard listen is refused by default, and seen when explicitly allowed
    with ExitStack() as stack:
        procs = Processes(stack, tmp_path, ROOT)
        port = free_port()
        cmd = [sys.executable, "-m", "sim.rover", "--fleet", "w", "--sysid", "9", "--zenoh-mode", "peer",
               "--zenoh-listen", f"tcp/0.0.0.0:{port}", *INSECURE, "--log-level", "WARNING"]
        refused = procs.start("refused", cmd)
        assert refused.wait(timeout=60) == 2 and "wildcard" in procs.log("refused")
        allowed = procs.start("allowed", cmd + ["--allow-wildcard-listen"])
        wide = wait_for(lambda: not_loopback(listening_sockets(process_tree(allowed.pid))), 30, "the allowed wildcard listener")
        assert wide[0][2] == f"0.0.0.0:{port}" and "WILDCARD" in procs.log("allowed")
