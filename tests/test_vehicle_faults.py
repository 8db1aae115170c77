"""Vehicle-state authority, leader loss and `gcs ctl` over the wire (issue 11 items 4-5, issue 12
item 2): one shared fleet of real processes (Zenoh router, three sim rover processes, `gcs run`),
real MAVLink bytes, faults injected from outside, checked from the rovers' side (their
heartbeats and telemetry in fleet status) and the GCS's tlog and audit log.

The tests run in file order on one fleet (module fixture):
commands refused / accepted -> a second MAVLink client disarms rover 2 -> rover 3's process is
restarted (a reboot) -> the leader's process is killed (hold, then promote) -> the old leader
comes back as a follower -> audit log and tlog (rejoin speed cap). Each not-undone check has its
counterpart that undoes it (readmit), so it can fail; `rearm = "auto"` (which would undo them)
is checked in memory in tests/test_vehicle_authority.py.
"""

from __future__ import annotations

import json
import math
import queue
import signal
import socket
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from gcs.commands.demo import GAINS, GCS, HOME, SCENARIO
from gcs.scenario import load_scenario
from protocols import keys
from tests.helpers import INSECURE, INSECURE_TOML, Processes, wait_for

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(SCENARIO)
FACTOR = 5.0
CAP_M_S = 7.0
pytestmark = [pytest.mark.integration, pytest.mark.faults]


class Fleet:
    def __init__(self, tmp: Path, stack: ExitStack) -> None:
        self.tmp, self.stack = tmp, stack
        self.procs = Processes(stack, tmp, ROOT)
        self.port = free_port()
        self.udp_port = free_port(socket.SOCK_DGRAM)
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.rover_procs: dict[int, subprocess.Popen] = {}
        self.statuses: queue.SimpleQueue = queue.SimpleQueue()
        self.last: dict | None = None
        self.t_readmit3: float | None = None  # wall time of rover 3's readmission, of the leader's kill
        self.t_kill1: float | None = None

    def rover(self, sysid: int, name: str | None = None):
        x, y, th = SC.robots[sysid - 1].start
        cmd = [sys.executable, "-m", "sim.rover", "--fleet", "t", "--time-factor", str(FACTOR), "--rate-hz", "50",
               "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level", "WARNING",
               "--zenoh-mode", "client", "--zenoh-connect", self.endpoint, *INSECURE, "--sysid", str(sysid),
               f"--start={x},{y},{math.degrees(th)}"]
        if sysid == 2:  # also on plain UDP: someone else's MAVLink client (no signing: the insecure setup)
            cmd += ["--mavlink", f"udpin:127.0.0.1:{self.udp_port}"]
        self.rover_procs[sysid] = self.procs.start(name or f"rover{sysid}", cmd)

    def kill_rover(self, sysid: int) -> None:
        p = self.rover_procs.pop(sysid)
        p.kill()
        p.wait(10)

    def start_gcs(self, name: str = "gcs", extra: str = "") -> None:
        rovers = "".join(f'\n[[rovers]]\nrole = "{n}"\nurl = "zenoh://t/{i + 1}"\n' for i, n in enumerate(SC.names))
        cfg = self.tmp / f"{name}.toml"
        cfg.write_text(f'[fleet]\nname = "t"\nscenario = "{SCENARIO}"\ngains = "{GAINS}"\ntime_factor = {FACTOR}\n'
                       f'tlog = "{self.tmp / name / "fleet.tlog"}"\nstatus_rate_hz = 5.0\n'
                       f'rejoin_speed_max_m_s = {CAP_M_S}\n{extra}'
                       f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                       f'[zenoh]\nmode = "client"\nconnect = ["{self.endpoint}"]\n{INSECURE_TOML}{rovers}')
        self.gcs = self.procs.start(name, [*GCS, "run", "--config", str(cfg)])

    def start(self):
        self.procs.router(self.endpoint)
        for s in (1, 2, 3):
            self.rover(s)
        self.start_gcs()
        from fleetbase.zenoh_session import open_zenoh

        self.session = open_zenoh("client", [self.endpoint], (), 10.0)
        self.stack.callback(self.session.close)
        sub = self.session.declare_subscriber(keys.status("t"), lambda s: self.statuses.put(s.payload.to_bytes()))
        self.stack.callback(sub.undeclare)
        return self

    def status(self, pred, timeout_s: float, what: str) -> dict:
        def poll():
            while True:
                try:
                    self.last = keys.check_status_schema(self.statuses.get_nowait())
                except queue.Empty:
                    return None
                if pred(self.last):
                    return self.last
        return wait_for(poll, timeout_s, what)

    def rover_st(self, st: dict, sysid: int) -> dict:
        return next(r for r in st["rovers"] if r["sysid"] == sysid)

    def ctl(self, *args) -> subprocess.CompletedProcess:
        return subprocess.run([*GCS, "ctl", *args, "--fleet", "t", "--connect", self.endpoint, "--timeout-s", "10", *INSECURE],
                              capture_output=True, text=True, cwd=ROOT, timeout=60)

    def held_for(self, sysid: int, fleet_s: float, pred, what: str) -> None:
        """Every status over ``fleet_s`` fleet-clock seconds satisfies ``pred`` for rover ``sysid``."""
        t0 = self.last["time_s"]

        def check(st):
            assert pred(self.rover_st(st, sysid)), f"{what}: {self.rover_st(st, sysid)}"
            return st["time_s"] >= t0 + fleet_s
        self.status(check, 3 * fleet_s / FACTOR + 10, what)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    with ExitStack() as stack:
        f = Fleet(tmp_path_factory.mktemp("vehicle"), stack).start()
        f.status(lambda st: st["mission"]["started"], 60, "all three rovers active, mission started")
        yield f


def phase(f, sysid):
    return lambda st: f.rover_st(st, sysid)["phase"]


def test_ctl_refuses_with_the_reason_and_hold_release_work(fleet):
    r = fleet.ctl("readmit", "2")
    assert r.returncode == 1 and "refused: rover 2 (right) is ACTIVE" in r.stderr, r
    r = fleet.ctl("readmit", "9")
    assert r.returncode == 1 and "no such rover 9" in r.stderr, r
    r = fleet.ctl("release", "right")
    assert r.returncode == 1 and "rover 2 (right) is ACTIVE" in r.stderr, r
    r = fleet.ctl("hold", "2")
    assert r.returncode == 0 and "ACTIVE -> HELD" in r.stdout, r
    st = fleet.status(lambda st: fleet.rover_st(st, 2)["mode_name"] == "HOLD", 20, "rover 2 in HOLD")
    assert fleet.rover_st(st, 2)["armed"] and fleet.rover_st(st, 2)["phase"] == "HELD"
    r = fleet.ctl("release", "2")
    assert r.returncode == 0 and "HELD -> REQUEST_STREAMS" in r.stdout, r
    fleet.status(lambda st: fleet.rover_st(st, 2)["phase"] == "ACTIVE" and fleet.rover_st(st, 2)["mode_name"]
                 == "GUIDED", 20, "rover 2 released, ACTIVE in GUIDED")


def test_disarm_by_a_second_mavlink_client_is_not_undone(fleet):
    from protocols.codec import MavCodec

    other = MavCodec(system_id=200, component_id=190)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(other.arm(target_system=2, arm=False), ("127.0.0.1", fleet.udp_port))
    st = fleet.status(lambda st: fleet.rover_st(st, 2)["phase"] == "WAITING_OPERATOR", 20,
                      "rover 2 waiting for the operator")
    assert fleet.rover_st(st, 2)["reason"] == "disarmed by someone else"
    # not re-armed: its own heartbeats say disarmed for 3 retry periods (retry_s = 1 s wall)
    fleet.held_for(2, 3 * FACTOR, lambda r: r["armed"] is False and r["phase"] == "WAITING_OPERATOR", "rover 2 disarmed")
    r = fleet.ctl("readmit", "2")
    assert r.returncode == 0, r
    fleet.status(lambda st: fleet.rover_st(st, 2)["phase"] == "ACTIVE" and fleet.rover_st(st, 2)["armed"], 20,
                 "rover 2 re-admitted, armed")


def test_rebooted_rover_waits_then_readmitted_rejoins_capped(fleet):
    fleet.kill_rover(3)
    fleet.rover(3, "rover3-rebooted")
    st = fleet.status(lambda st: fleet.rover_st(st, 3)["phase"] == "WAITING_OPERATOR"
                      and fleet.rover_st(st, 3)["reason"] == "rebooted", 30, "rover 3 rebooted, waiting")
    fleet.held_for(3, 3 * FACTOR, lambda r: r["armed"] is False, "rover 3 not re-armed")
    fleet.t_readmit3 = time.time()
    r = fleet.ctl("readmit", "3")
    assert r.returncode == 0 and "WAITING_OPERATOR -> REQUEST_STREAMS" in r.stdout, r
    st = fleet.status(lambda st: fleet.rover_st(st, 3)["phase"] == "ACTIVE", 20, "rover 3 active again")
    assert fleet.rover_st(st, 3)["rejoining"] is True and fleet.rover_st(st, 3)["reboots"] >= 1
    # it catches up (it restarted far from its slot) at the capped speed, from its own telemetry
    speeds = []

    def fast(st):
        r = fleet.rover_st(st, 3)
        speeds.append(r["pose"]["v"])
        return r["pose"]["v"] > CAP_M_S - 0.3
    fleet.status(fast, 20, "rover 3 catching up at the cap")
    assert max(speeds) <= CAP_M_S + 0.1


def test_leader_killed_hold_then_promote(fleet):
    fleet.t_kill1 = time.time()
    fleet.kill_rover(1)
    fleet.status(lambda st: fleet.rover_st(st, 1)["phase"] == "LOST" and st["authority"]["state"] == "holding", 20,
                 "leader LOST, formation holding")
    # held: both followers at a standstill, from their own telemetry
    fleet.status(lambda st: all(abs(fleet.rover_st(st, s)["pose"]["v"]) < 0.05 for s in (2, 3)), 30,
                 "followers stopped")
    r = fleet.ctl("hold", "1")
    assert r.returncode == 1 and "rover 1 (leader) is LOST" in r.stderr, r
    r = fleet.ctl("leader-loss", "wait")
    assert r.returncode == 1 and "unknown leader-loss policy 'wait'" in r.stderr, r
    r = fleet.ctl("leader-loss", "promote")
    assert r.returncode == 0 and "hold -> promote" in r.stdout, r
    st = fleet.status(lambda st: st["authority"]["state"] == "promoted", 20, "a follower promoted")
    new = next(r for r in st["rovers"] if r["name"] == st["authority"]["leader"])
    assert new["sysid"] in (2, 3)
    s0 = SC.path.project(new["pose"]["x"], new["pose"]["y"])
    # the fleet continues along the path behind the new leader
    fleet.status(lambda st: SC.path.project(fleet.rover_st(st, new["sysid"])["pose"]["x"],
                                            fleet.rover_st(st, new["sysid"])["pose"]["y"]) > s0 + 30.0, 30,
                 "the new leader 30 units further along the path")


def test_old_leader_returns_as_a_follower(fleet):
    fleet.rover(1, "rover1-rebooted")
    fleet.status(lambda st: fleet.rover_st(st, 1)["phase"] == "WAITING_OPERATOR", 30, "old leader back, waiting")
    r = fleet.ctl("readmit", "leader")
    assert r.returncode == 0, r
    st = fleet.status(lambda st: fleet.rover_st(st, 1)["phase"] == "ACTIVE", 20, "old leader active")
    assert st["authority"]["order"][0] != "leader" and "leader" in st["authority"]["order"][1:]


def test_audit_log_and_rejoin_cap_in_the_tlog(fleet):
    from gcs.io.tlog import read_tlog
    from protocols.codec import MavCodec, PositionTargetLocalNed

    audit = [json.loads(line) for line in (fleet.tmp / "gcs/commands.jsonl").read_text().splitlines()]
    seen = {(a["request"]["cmd"], a["ok"]) for a in audit}
    assert seen == {(c, ok) for c in ("readmit", "hold", "release", "leader-loss") for ok in (True, False)}
    # `gcs ctl` says who it is in the query's attachment (client-declared; the ACL enforces roles)
    assert all(a["credential"].startswith("role=insecure user=") and a["reason"] and a["time_utc"] for a in audit)
    fleet.gcs.send_signal(signal.SIGTERM)
    assert fleet.gcs.wait(30) == 0
    codec = MavCodec(system_id=255, component_id=190, accept_targets={1, 2, 3, 255}, datagrams=True)
    # from its readmission to the leader's kill (after that a new slot, formation control, no rejoin)
    v3 = [ev.vx_m_s for ts, fr in read_tlog(fleet.tmp / "gcs/fleet.tlog") if fleet.t_readmit3 < ts / 1e6 < fleet.t_kill1
          for ev in codec.feed(fr) if isinstance(ev, PositionTargetLocalNed) and ev.target_system == 3]
    assert v3, "no setpoints to rover 3 after its readmission"
    assert max(v3) <= CAP_M_S + 1e-3
    assert max(v3) > CAP_M_S - 0.1  # the cap did bite: the rebooted rover started far from its slot


def test_with_rearm_auto_the_same_faults_are_undone_at_once(fleet):
    """The counterpart: a `gcs run` with rearm = "auto" on the same rovers re-arms a rover disarmed
    by someone else and a rebooted one without asking (the behaviour before issue 11); with
    on_leader_loss = "promote" in its config, killing its leader promotes a follower at once."""
    from protocols.codec import Heartbeat, MavCodec

    fleet.start_gcs("gcs-auto", 'rearm = "auto"\non_leader_loss = "promote"\n')
    fleet.status(lambda st: st["mission"]["started"] and st["authority"]["rearm"] == "auto", 60,
                 "the auto fleet active")
    # the disarm and the re-arm, from rover 2's own heartbeats on the UDP link (its udpin answers the
    # last sender: this socket): the GCS re-arms within one heartbeat, often between two fleet
    # statuses, so the statuses alone may never show the disarmed state
    other = MavCodec(system_id=200, component_id=190, datagrams=True)
    armed: list[bool] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(0.2)
        s.sendto(other.arm(target_system=2, arm=False), ("127.0.0.1", fleet.udp_port))

        def heartbeats(want: bool):
            try:
                data = s.recv(65535)
            except TimeoutError:
                return None
            armed.extend(ev.armed for ev in other.feed(data) if isinstance(ev, Heartbeat) and ev.sysid == 2)
            return want in armed
        wait_for(lambda: heartbeats(False), 20, "a heartbeat of rover 2 saying disarmed")
        del armed[:armed.index(False)]
        wait_for(lambda: heartbeats(True), 20, "a heartbeat of rover 2 saying armed again, after the disarmed one")
    assert 'rearm = "auto": re-admitted' in fleet.procs.log("gcs-auto"), fleet.procs.log("gcs-auto")[-2000:]
    fleet.status(lambda st: fleet.rover_st(st, 2)["armed"] and fleet.rover_st(st, 2)["phase"] == "ACTIVE", 20,
                 "rover 2 re-armed without a command")
    fleet.kill_rover(3)
    fleet.rover(3, "rover3-rebooted-auto")
    st = fleet.status(lambda st: fleet.rover_st(st, 3)["reboots"] >= 1 or fleet.rover_st(st, 3)["phase"]
                      != "ACTIVE", 30, "rover 3 seen rebooting")
    fleet.status(lambda st: fleet.rover_st(st, 3)["armed"] and fleet.rover_st(st, 3)["phase"] == "ACTIVE", 30,
                 "rover 3 re-armed without a command")
    assert not (fleet.tmp / "gcs-auto/commands.jsonl").exists()  # no operator command was sent
    fleet.kill_rover(1)
    st = fleet.status(lambda st: st["authority"]["state"] == "promoted", 20, "a follower promoted from the config")
    assert st["authority"]["on_leader_loss"] == "promote" and st["authority"]["leader"] != "leader"
