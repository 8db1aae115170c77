"""The operator's station over the wire (issue 12 items 1-3): `gcs run` as a long-running service
([mission] kind = "none") on one shared secure fleet of real processes (TLS router with the ACL,
one sim process for rovers 1-3, `gcs run`; the sim is rover host ``sim``: one Zenoh sample per
tick and direction for its three rovers, protocols.hostwire, through the ACL's host keys),
commanded through the Zenoh queryable ``fleet/<name>/cmd`` with the operator's credentials
(in-process, as `gcs ctl` does it; `gcs ctl` itself for pause and for the watcher). The rovers'
side is checked from their own heartbeats and positions in fleet status (mode, armed, speed), the
service's side from its audit log.

The tests run in file order on one fleet (module fixture): idle (HELD, not armed) -> commands
refused without a mission -> start (refused twice, then accepted) -> the formation's commands
(slots, speed, gains; each refused and accepted) -> pause (every rover HOLD, armed, standing) ->
resume (GUIDED, moving, clock runs) -> a watcher's pause (dropped by the router's ACL) -> abort
(HOLD, disarmed) -> the audit log holds every command the service answered.
"""

from __future__ import annotations

import json
import queue
import subprocess
import sys
from contextlib import ExitStack
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from fleetbase.zenoh_security import load_role
from fleetbase.zenoh_session import open_zenoh
from gcs.commands.ctl import send
from gcs.commands.demo import GAINS, GCS, HOME, SCENARIO
from protocols import keys
from protocols.command import Request
from tests.helpers import SECURE_FLEET, Processes, secure_args, wait_for

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.integration
FLEET = SECURE_FLEET
ARC = {"kind": "arc", "center": [0.0, 2000.0], "radius": 2000.0, "start_angle_deg": -90.0, "ref_lead": 150.0}


class Service:
    def __init__(self, tmp: Path, stack: ExitStack, secrets: Path) -> None:
        self.tmp, self.secrets = tmp, secrets
        self.procs = Processes(stack, tmp, ROOT)
        self.endpoint = f"tls/127.0.0.1:{free_port()}"
        self.procs.router(self.endpoint, secrets)
        self.procs.start("sim", [sys.executable, "-m", "sim.rover", "--fleet", FLEET, "--sysid", "1", "--sysid", "2",
                                 "--sysid", "3", "--host", "sim", "--zenoh-connect", self.endpoint, *secure_args(secrets, "sim"),
                                 "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--rate-hz", "20",
                                 "--log-level", "WARNING"])
        rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://{FLEET}/{i + 1}?host=sim"\n'
                         for i, n in enumerate(("leader", "right", "left")))
        self.audit = tmp / "audit.jsonl"
        cfg = tmp / "service.toml"
        cfg.write_text(f'[fleet]\nname = "{FLEET}"\nscenario = "{SCENARIO}"\ngains = "{GAINS}"\nstatus_rate_hz = 5.0\n'
                       f'audit_log = "{self.audit}"\n[mission]\nkind = "none"\n'
                       f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                       f'[zenoh]\nmode = "client"\nconnect = ["{self.endpoint}"]\n'
                       f'[security]\nsecrets_dir = "{secrets}"\nrole = "gcs"\n{rovers}')
        self.procs.start("gcs", [*GCS, "run", "--config", str(cfg)])
        self.session = open_zenoh("client", [self.endpoint], (), 15.0, security=load_role(secrets, "operator"))
        stack.callback(self.session.close)
        self.statuses: queue.SimpleQueue = queue.SimpleQueue()
        sub = self.session.declare_subscriber(keys.status(FLEET), lambda s: self.statuses.put(s.payload.to_bytes()))
        stack.callback(sub.undeclare)
        self.last: dict | None = None

    def cmd(self, cmd: str, **fields):
        reply = send(self.session, FLEET, Request(cmd, **fields), 15.0, "role=operator user=test")
        assert reply is not None, f"no reply to {cmd}: {self.procs.log('gcs')[-2000:]}"
        return reply

    def ctl(self, *args, role: str = "operator", timeout_s: float = 10.0) -> subprocess.CompletedProcess:
        return subprocess.run([*GCS, "ctl", *args, "--fleet", FLEET, "--connect", self.endpoint, "--timeout-s",
                               str(timeout_s), *secure_args(self.secrets, role)], capture_output=True, text=True,
                              cwd=ROOT, timeout=60)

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


def every(pred):
    return lambda st: all(pred(r) for r in st["rovers"])


def moving(r) -> bool:
    return r["pose"] is not None and r["pose"]["v"] > 1.0


@pytest.fixture(scope="module")
def svc(fleet_secrets, tmp_path_factory):
    with ExitStack() as stack:
        yield Service(tmp_path_factory.mktemp("operator"), stack, fleet_secrets)


def test_service_holds_discovered_rovers_not_armed(svc):
    svc.status(every(lambda r: r["phase"] == "HELD" and r["mode_name"] == "HOLD" and r["armed"] is False), 60,
               "every rover discovered, HELD in HOLD, not armed (their own heartbeats)")
    st = svc.last
    assert st["mission"]["started"] is False
    assert all("no mission" in r["reason"] for r in st["rovers"])


def test_mission_commands_refused_without_a_mission(svc):
    for cmd, why in (("pause", "no mission to pause"), ("resume", "not paused"), ("abort", "no mission to abort")):
        r = svc.cmd(cmd)
        assert (r.ok, r.reason) == (False, why)
    r = svc.cmd("start", kind="explore")
    assert not r.ok and "not supported" in r.reason
    r = svc.cmd("start", path={"kind": "spiral"})
    assert not r.ok and ("path kind" in r.reason or "path.kind" in r.reason) and "spiral" in r.reason


def test_start_along_an_arc_moves_every_rover(svc):
    r = svc.cmd("start", path=ARC)
    assert r.ok, r.reason
    svc.status(lambda st: st["mission"]["started"] and every(lambda r: r["phase"] == "ACTIVE" and r["armed"]
                                                              and r["mode_name"] == "GUIDED" and moving(r))(st),
               90, "every rover armed, GUIDED and moving, mission started")
    r = svc.cmd("start", scenario="paper")
    assert not r.ok and "mission is running" in r.reason


def test_slots_speed_gains_refused_then_accepted(svc):
    # on the arc (radius 2000, v_d 5, max speed 10) a slot 3000 right of the leader needs 5 * 2.5 = 12.5
    r = svc.cmd("slots", slots={"right": (-500.0, -3000.0)})
    assert not r.ok and r.reason.startswith("slot infeasible at this speed: right"), r.reason
    r = svc.cmd("slots", slots={"leader": (0.0, 1.0)})
    assert not r.ok and "leader" in r.reason
    r = svc.cmd("slots", slots={"right": (-400.0, -300.0), "left": (-400.0, 300.0)})
    assert r.ok, r.reason
    r = svc.cmd("speed", v_d=20.0)
    assert not r.ok and "outside the vehicle's limits" in r.reason
    r = svc.cmd("speed", v_d=6.0)
    assert (r.ok, r.reason) == (True, "speed: v_d 5 -> 6 units/s")
    r = svc.cmd("gains", gains="no-such-gains")
    assert not r.ok and "no-such-gains" in r.reason
    r = svc.cmd("gains", gains="paper50")
    assert r.ok, r.reason


def test_pause_holds_every_rover_armed_and_resume_moves_them(svc):
    p = svc.ctl("pause")
    assert p.returncode == 0 and p.stdout.startswith("paused: 3 rover(s) HOLD"), p.stdout + p.stderr
    st = svc.status(every(lambda r: r["phase"] == "HELD" and r["mode_name"] == "HOLD" and r["armed"]
                          and r["pose"]["v"] < 0.3), 30, "every rover in HOLD, armed, standing")
    t_paused = st["mission"]["t_s"]
    st = svc.status(lambda s: s["time_s"] > st["time_s"] + 2.0, 10, "two seconds of pause")
    assert st["mission"]["t_s"] == pytest.approx(t_paused, abs=0.3)  # the mission clock stands still
    assert svc.cmd("pause").reason == "already paused"
    r = svc.cmd("resume")
    assert r.ok and r.reason.startswith("resuming: 3 rover(s) released"), r.reason
    st = svc.status(every(lambda r: r["phase"] == "ACTIVE" and r["mode_name"] == "GUIDED" and moving(r)), 60,
                    "every rover GUIDED and moving again")
    svc.status(lambda s: s["mission"]["t_s"] > t_paused + 1.0, 20, "the mission clock runs again")


def test_watcher_command_dropped_by_the_router(svc):
    p = svc.ctl("pause", role="watcher", timeout_s=3.0)
    assert p.returncode == 1 and "no reply" in p.stderr, p.stdout + p.stderr
    st = svc.status(lambda s: True, 10, "a status after the watcher's pause")
    assert all(r["phase"] == "ACTIVE" for r in st["rovers"]), st["rovers"]


def test_abort_holds_and_disarms(svc):
    r = svc.cmd("abort")
    assert (r.ok, r.reason) == (True, "aborted: 3 rover(s) HOLD and disarmed; mission over")
    svc.status(lambda st: not st["mission"]["started"] and every(lambda r: r["phase"] == "HELD"
                                                                 and r["mode_name"] == "HOLD" and not r["armed"])(st),
               30, "every rover HOLD and disarmed, no mission")


def test_audit_log_holds_every_answered_command(svc):
    lines = [json.loads(x) for x in svc.audit.read_text().splitlines()]
    got = [(x["request"]["cmd"], x["ok"]) for x in lines]
    assert got == [("pause", False), ("resume", False), ("abort", False), ("start", False), ("start", False),
                   ("start", True), ("start", False), ("slots", False), ("slots", False), ("slots", True),
                   ("speed", False), ("speed", True), ("gains", False), ("gains", True), ("pause", True),
                   ("pause", False), ("resume", True), ("abort", True)]
    assert {x["credential"] for x in lines} >= {"role=operator user=test"}
    ctl_pause = lines[14]
    assert ctl_pause["credential"].startswith("role=operator user="), ctl_pause
    assert not any(x["credential"].startswith("role=watcher") for x in lines)
    assert all(x["time_utc"].endswith("+00:00") and x["reason"] for x in lines)
