"""Issue 10's attacks over the wire: a Zenoh router, three simulated rovers (one process) and
`gcs run`, with signing (one key for the GCS and the rovers) and without. A second Zenoh client
in this test process is the attacker. Signed: every attack frame is dropped by the rovers and
counted by reason, nothing moves. Unsigned: the same frames take the rovers over (the test can
fail). In both: a broadcast HOLD on rover 3's key moves rover 3 alone. Zenoh runs insecure here
(no TLS or ACL), the case signing is for: an attacker who got past the Zenoh layer
(tests/test_security_zenoh.py shows the ACL stopping the same publishers)."""

from __future__ import annotations

import ast
import math
import queue
import re
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from fleetbase.signing_key import write_key_file
from gcs.commands.demo import GAINS, GCS, HOME, SCENARIO
from gcs.scenario import load_scenario
from protocols import keys
from protocols import profile as P
from protocols.codec import MavCodec, Signing
from tests.helpers import INSECURE, INSECURE_TOML, Processes, wait_for

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(SCENARIO)
KEY = bytes(range(11, 43))
WRONG = bytes(range(90, 122))
FACTOR = 4.0
MARK = 4242  # the attacker's setpoints' time_boot_ms: how the rovers' receipts tell them apart
pytestmark = pytest.mark.integration


class Wire:
    def __init__(self, tmp: Path, signed: bool):
        # the attacker's 9.5 m/s is not told apart by speed (a follower catching up is driven to the
        # 10 m/s limit by the GCS itself) but by the rovers' receipts of its marked setpoints
        self.tmp, self.signed = tmp, signed
        self.stack = ExitStack()
        self.procs = Processes(self.stack, tmp, ROOT)
        self.port = free_port()
        self.statuses: queue.SimpleQueue = queue.SimpleQueue()
        self.last: dict | None = None

    def start(self):
        ep = f"tcp/127.0.0.1:{self.port}"
        self.procs.router(ep)
        key_file = self.tmp / "mavlink-signing.key"
        write_key_file(key_file, KEY)
        signing = ["--signing-key-file", str(key_file)] if self.signed else []
        cmd = [sys.executable, "-m", "sim.rover", "--fleet", "t", "--zenoh-mode", "client", "--zenoh-connect", ep,
               "--time-factor", str(FACTOR), "--rate-hz", "40", "--home-lat", str(HOME[0]),
               "--home-lon", str(HOME[1]), "--receipts", str(self.tmp / "receipts.csv"), *signing, *INSECURE]
        for s, r in zip((1, 2, 3), SC.robots):
            x, y, th = r.start
            cmd += ["--sysid", str(s), f"--start={x},{y},{math.degrees(th)}"]
        self.sim = self.procs.start("rovers", cmd)
        rovers = "".join(f'\n[[rovers]]\nrole = "{n}"\nurl = "zenoh://t/{s}"\n' for n, s in zip(SC.names, (1, 2, 3)))
        sign = f'\n[signing]\nkey_file = "{key_file}"\n' if self.signed else ""
        cfg = self.tmp / "fleet.toml"
        cfg.write_text(f'[fleet]\nname = "t"\nscenario = "{SCENARIO}"\ngains = "{GAINS}"\ntime_factor = {FACTOR}\n'
                       f'status_rate_hz = 8.0\n[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                       f'[zenoh]\nmode = "client"\nconnect = ["{ep}"]\n{sign}{INSECURE_TOML}{rovers}')
        self.gcs = self.procs.start("gcs", [*GCS, "run", "--config", str(cfg)])
        from fleetbase.zenoh_session import open_zenoh

        self.session = open_zenoh("client", [ep], (), 10.0)
        self.stack.callback(self.session.close)
        sub = self.session.declare_subscriber(keys.status("t"), lambda s: self.statuses.put(s.payload.to_bytes()))
        self.stack.callback(sub.undeclare)
        self.pubs = {s: self.session.declare_publisher(keys.mavlink_down("t", s)) for s in (1, 2, 3)}
        # armed by their own heartbeats too: the GCS makes a rover ACTIVE on the arm's COMMAND_ACK, and the
        # status's `armed` follows the next heartbeat, so right after the start a status can still say
        # disarmed (read as "disarmed by a dropped attack" below)
        self.wait(lambda st: st["mission"]["started"] and all(r["armed"] for r in st["rovers"]), 40.0,
                  "the mission started, every rover armed")
        return self

    def wait(self, pred, timeout_s, what):
        def poll():
            while True:
                try:
                    st = keys.check_status_schema(self.statuses.get_nowait())
                except queue.Empty:
                    return None
                self.last = st
                if pred(st):
                    return st
        return wait_for(poll, timeout_s, f"{what} ({'signed' if self.signed else 'unsigned'}); gcs log: "
                        f"{self.procs.log('gcs')[-1500:]}")

    def watch(self, seconds):
        """Every status for ``seconds``."""
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                out.append(keys.check_status_schema(self.statuses.get(timeout=0.05)))
            except queue.Empty:
                pass
        return out

    def rover_counters(self) -> dict:
        from gcs.commands.demo import stop_process

        stop_process(self.sim)
        m = re.search(r"link counters (\{.*\})", self.procs.log("rovers"))
        assert m, self.procs.log("rovers")[-2000:]
        return ast.literal_eval(m.group(1))


def attackers(signed: bool):
    """Speaking as the GCS (sysid 255): unsigned, and (against the signed fleet) with a wrong key."""
    out = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID)]
    if signed:
        sg = Signing(WRONG)
        sg.advance(time.time())
        out.append(MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg))
    return out


@pytest.fixture(scope="module", params=["signed", "unsigned"])
def wire(request, tmp_path_factory):
    w = Wire(tmp_path_factory.mktemp(request.param), request.param == "signed")
    with w.stack:
        yield w.start()


def _rover(st, sysid):
    return next(r for r in st["rovers"] if r["sysid"] == sysid)


def test_attacks_over_zenoh(wire):
    att = attackers(wire.signed)
    sent = {1: 0, 2: 0, 3: 0}

    def put(sysid, frame):
        wire.pubs[sysid].put(frame)
        sent[sysid] += 1

    # 1) disarm the leader, 2) turn off rover 3's position stream, 3) 9.5 m/s on rover 2 at 50 Hz for 2.5 s
    for a in att:
        put(1, a.arm(target_system=1, arm=False))
        put(3, a.set_message_interval(target_system=3, message_id=P.MSG_ID_GLOBAL_POSITION_INT, interval_s=None))
    seen = []
    t_end = time.monotonic() + 2.5
    k = 0
    while time.monotonic() < t_end:
        put(2, att[k % len(att)].setpoint(target_system=2, forward_m_s=9.5, yaw_rate_rad_s=0.0, time_boot_ms=MARK))
        k += 1
        seen += wire.watch(0.02)
    seen += wire.watch(0.5)
    leader_disarmed = any(not _rover(st, 1)["armed"] for st in seen)
    stale = max((_rover(st, 3)["pose"] or {}).get("age_s", 0.0) for st in seen)
    # 4) ARM + DO_SET_MODE (MANUAL, visible) to the leader
    for a in att:
        put(1, a.arm(target_system=1))
        put(1, a.do_set_mode(target_system=1, mode=P.RoverMode.MANUAL))
    seen = wire.watch(2.0)
    manual = any(_rover(st, 1)["mode"] == int(P.RoverMode.MANUAL) for st in seen)
    if wire.signed:
        gcs_log = wire.procs.log("gcs")[-3000:]
        assert not leader_disarmed, f"leader disarmed by a dropped attack?\n{gcs_log}"
        assert stale < 1.5, f"rover 3's pose {stale} s old\n{gcs_log}"
        assert not manual, f"leader in MANUAL by a dropped attack?\n{gcs_log}"
    else:
        assert leader_disarmed and stale > 1.5 and manual, stale
    # 5) HOLD with target_system 0 on rover 3's key (signed with the fleet's key where signing is on:
    # an authorised client's mistake) moves rover 3 only
    sg = None
    if wire.signed:
        sg = Signing(KEY)
        sg.advance(time.time() + 5.0)
    c = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg)
    wire.pubs[3].put(c.do_set_mode(target_system=0, mode=P.RoverMode.HOLD))
    st = wire.wait(lambda st: _rover(st, 3)["mode"] == int(P.RoverMode.HOLD), 10.0, "rover 3 in HOLD")
    assert _rover(st, 1)["mode"] != int(P.RoverMode.HOLD) and _rover(st, 2)["mode"] != int(P.RoverMode.HOLD)
    # the rovers' own counts of what they dropped
    counters = wire.rover_counters()
    refused = {s: counters[str(s)]["unsigned"] + counters[str(s)]["bad_signature"] for s in (1, 2, 3)}
    receipts = (wire.tmp / "receipts.csv").read_text().splitlines()
    fake = sum(1 for line in receipts if line.startswith("2,") and int(line.split(",")[1]) == MARK)
    if wire.signed:
        assert refused == sent, (refused, sent, counters)
        assert all(counters[str(s)]["events"] > 10 for s in (1, 2, 3))  # the GCS's signed frames got through
        assert counters["2"]["bad_signature"] > 0 and counters["2"]["unsigned"] > 0 and fake == 0
    else:
        assert refused == {1: 0, 2: 0, 3: 0} and fake == sent[2]  # every 9.5 m/s setpoint reached rover 2
