"""ArduPilot Rover SITL in the loop (issue 9 item 5): optional, ``pytest -m sitl``.

Runs only when FLEET_SITL_BIN names the ``ardurover`` binary (build it with
``deploy/sitl/build.sh CHECKOUT``); skips with that reason otherwise. One SITL fleet of three
rovers (instances -I0..-I2, TCP 5760/5770/5780 and SERIAL1 5762/5772/5782) is shared by the
checks, in this order:

1. signing set up through the GCS (`gcs signing setup` over SERIAL0): SERIAL1 then rejects an
   unsigned peer (a rover without a key still answers it: the check can fail), and accepts
   frames signed with the key;
2. `gcs run` over tcp:// SERIAL1, signed, drives the three rovers through a formation mission
   (GUIDED before arming, the vehicle-ready wait) and disarms them at the end;
3. a SIGKILLed `gcs run`: every rover, moving when the GCS died, keeps its last setpoint for the
   firmware's 3 s, then stops (below 0.1 m/s by ~4.5 s: its deceleration ramp).

The launcher's unit checks (homes, command line) need no SITL and always run.
"""

from __future__ import annotations

import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from helpers import Processes, wait_for
from protocols import profile as P
from protocols.codec import CommandAck, GlobalPosition, Heartbeat, MavCodec, Signing
from protocols.codec.signing import timestamp_at

ROOT = Path(__file__).resolve().parents[1]
SITL_DIR = ROOT / "deploy" / "sitl"
sys.path.insert(0, str(SITL_DIR))
import launch  # noqa: E402  (deploy/sitl/launch.py)

SITL_BIN = os.environ.get("FLEET_SITL_BIN")
INSTANCES = (0, 1, 2)
KEY = bytes(range(1, 33))
needs_sitl = pytest.mark.skipif(not (SITL_BIN and os.access(SITL_BIN, os.X_OK)),
                                reason="FLEET_SITL_BIN does not name an executable ardurover (deploy/sitl/build.sh)")


# ------------------------------------------------------------------ launcher, no SITL needed

def test_launcher_homes_follow_the_scenario_starts():
    poses = launch.scenario_poses_m(SITL_DIR / "sitl_line.toml")
    homes = launch.homes_from_poses(poses, (-35.0, 149.0))
    from protocols.frames import WorldFrame

    f = WorldFrame(-35.0, 149.0)
    for (x, y, th), (lat, lon, _alt, hdg) in zip(poses, homes):
        n, e = f.latlon_to_ned(lat, lon)
        assert (e, n) == pytest.approx((x, y), abs=1e-6)
        assert hdg == pytest.approx((90.0 - math.degrees(th)) % 360.0)
    assert [h[3] for h in homes] == [0.0, 0.0, 0.0]  # heading north
    gaps = [math.dist(poses[0][:2], p[:2]) for p in poses[1:]]
    assert all(3.0 < g < 15.0 for g in gaps)  # a few metres apart


def test_launcher_command_line():
    cmd = launch.sitl_command("/x/ardurover", 2, 3, (-35.1, 149.2, 584.0, 90.0), "/x/rover.parm", wipe=True)
    assert cmd[:5] == ["/x/ardurover", "--model", "rover", "--speedup", "1"]
    assert cmd[cmd.index("-I") + 1] == "2" and cmd[cmd.index("--sysid") + 1] == "3"
    assert cmd[cmd.index("--serial0") + 1] == "tcp:0" and cmd[-1] == "-w"
    assert cmd[cmd.index("--home") + 1] == "-35.10000000,149.20000000,584,90"
    assert launch.port_of(2) == 5780


# ------------------------------------------------------------------ a MAVLink probe

class Probe:
    """A TCP MAVLink client (sysid 250) recording what one SITL port sends, in a thread."""

    def __init__(self, port: int, signing: Signing | None = None) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        self.sock.settimeout(0.5)
        self.codec = MavCodec(system_id=250, component_id=190, signing=signing)
        self.events: list[tuple[float, object]] = []
        self._stop = False
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop:
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                continue
            except OSError:
                return
            if not data:
                return
            now = time.monotonic()
            self.events += [(now, ev) for ev in self.codec.feed(data)]

    def send(self, frame: bytes) -> None:
        self.sock.sendall(frame)

    def of(self, cls, since: float = 0.0):
        return [ev for t, ev in list(self.events) if isinstance(ev, cls) and t >= since]

    def close(self):
        self._stop = True
        self.sock.close()
        self._t.join(2)


def _ask_interval(probe: Probe, sysid: int) -> float:
    t = time.monotonic()
    probe.send(probe.codec.set_message_interval(target_system=sysid, message_id=P.MSG_ID_GLOBAL_POSITION_INT,
                                                interval_s=0.1))
    return t


def _acked(probe: Probe, since: float) -> bool:
    return any(a.command == P.MAV_CMD_SET_MESSAGE_INTERVAL for a in probe.of(CommandAck, since))


def _answered(probe: Probe, sysid: int, within_s: float = 1.0) -> bool:
    """Ask once; True if the vehicle answers within ``within_s``."""
    t = _ask_interval(probe, sysid)
    while time.monotonic() - t < within_s:
        if _acked(probe, t):
            return True
        time.sleep(0.02)
    return False


# ------------------------------------------------------------------ the SITL fleet

@pytest.fixture(scope="module")
def sitl(tmp_path_factory):
    if not (SITL_BIN and os.access(SITL_BIN, os.X_OK)):
        pytest.skip("FLEET_SITL_BIN does not name an executable ardurover (deploy/sitl/build.sh)")
    tmp = tmp_path_factory.mktemp("sitl")
    with ExitStack() as stack:
        procs = Processes(stack, tmp, ROOT)
        procs.start("launch", [sys.executable, str(SITL_DIR / "launch.py"), "--bin", SITL_BIN, "--scenario",
                               str(SITL_DIR / "sitl_line.toml"), "--instances", ",".join(map(str, INSTANCES)),
                               "--workdir", str(tmp / "work"), "--origin=-35.363261,149.165230"])
        wait_for(lambda: '"launched"' in procs.log("launch"), 30, "the SITL launcher")
        for i in INSTANCES:  # SITL waits for a client on SERIAL0, then opens its other ports
            for port in (launch.port_of(i), launch.port_of(i) + 2):
                wait_for(lambda: _can_connect(port), 60, f"SITL instance {i} on {port}", 0.5)
        yield tmp, procs


def _can_connect(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
        return True
    except OSError:
        return False


def _fleet_config(tmp: Path, ports, duration_s: float, signed: bool) -> Path:
    text = (SITL_DIR / "fleet-sitl.toml").read_text()
    for k, port in enumerate(ports):
        text = text.replace(f"tcp://127.0.0.1:{launch.port_of(k)}", f"tcp://127.0.0.1:{port}")
    text = text.replace('scenario = "sitl_line.toml"', f'scenario = "{SITL_DIR / "sitl_line.toml"}"')
    text = re.sub(r'gains = "\.\./gains/([\w.-]+)"', lambda m: f'gains = "{ROOT / "deploy/gains" / m.group(1)}"', text)
    text = text.replace('tlog = "../../out/sitl/fleet.tlog"', f'tlog = "{tmp / "fleet.tlog"}"\nduration_s = {duration_s}')
    if signed:
        (tmp / "key").write_text(KEY.hex() + "\n")
        text += f'\n[signing]\nkey_file = "{tmp / "key"}"\n'
    cfg = tmp / f"fleet-{'signed' if signed else 'plain'}.toml"
    cfg.write_text(text)
    return cfg


@needs_sitl
@pytest.mark.sitl
def test_signing_set_up_through_the_gcs_serial1_rejects_unsigned(sitl):
    tmp, procs = sitl
    (tmp / "key").write_text(KEY.hex() + "\n")
    serial1 = [launch.port_of(i) + 2 for i in INSTANCES]
    # before: rover 2's SERIAL1 answers an unsigned peer (what the signed rover must not do)
    p = Probe(serial1[1])
    try:
        wait_for(lambda: _answered(p, 2), 30, "rover 2 answering unsigned on SERIAL1")
    finally:
        p.close()
    for i in INSTANCES:
        r = subprocess.run([sys.executable, "-m", "gcs.cli", "signing", "setup", "--url",
                            f"tcp://127.0.0.1:{launch.port_of(i)}", "--sysid", str(i + 1), "--key-file",
                            str(tmp / "key"), "--timeout-s", "60"], cwd=ROOT, capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0, r.stderr
    unsigned = Probe(serial1[0])
    try:
        t0 = _ask_interval(unsigned, 1)
        hb = wait_for(lambda: unsigned.of(Heartbeat, t0), 10, "a heartbeat on SERIAL1")  # it talks, signed
        assert hb
        time.sleep(3.0)  # a window for an answer that must not come (the signed probe gets one at once)
        assert not _acked(unsigned, t0)
    finally:
        unsigned.close()
    signed = Probe(serial1[0], Signing(KEY, timestamp=timestamp_at(time.time())))
    try:
        wait_for(lambda: _answered(signed, 1), 15, "an answer to a signed frame")
    finally:
        signed.close()


@needs_sitl
@pytest.mark.sitl
def test_gcs_run_drives_three_sitl_rovers_in_formation_signed(sitl):
    tmp, procs = sitl
    cfg = _fleet_config(tmp, [launch.port_of(i) + 2 for i in INSTANCES], duration_s=30.0, signed=True)
    p = procs.start("gcs-formation", [sys.executable, "-m", "gcs.cli", "run", "--config", str(cfg), "--out",
                                      str(tmp / "out"), "--no-figures"])
    p.wait(timeout=240)
    log = procs.log("gcs-formation")
    assert p.returncode == 0, log[-3000:]
    for name in ("leader", "right", "left"):
        lines = [ln for ln in log.splitlines() if f"rover '{name}'" in ln]
        order = [ph for ln in lines for ph in ("-> SET_GUIDED", "-> WAIT_READY", "-> ARMING", "-> ACTIVE") if ph in ln]
        assert order[:4] == ["-> SET_GUIDED", "-> WAIT_READY", "-> ARMING", "-> ACTIVE"], lines
    assert "mission over" in log
    import json

    m = json.loads((tmp / "out" / "metrics.json").read_text())
    assert m["followers"]["right"]["formation_rms"] < 7.2 and m["followers"]["left"]["formation_rms"] < 7.2
    # disarmed at the end ([mission] disarm_at_end), in HOLD
    for i in INSTANCES:
        pr = Probe(launch.port_of(i))
        try:
            hb = wait_for(lambda: [h for h in pr.of(Heartbeat) if h.sysid == i + 1], 10, "a heartbeat")[-1]
            assert not hb.armed and hb.custom_mode == P.RoverMode.HOLD
        finally:
            pr.close()


@needs_sitl
@pytest.mark.sitl
def test_killed_gcs_every_rover_stops_within_its_3_s(sitl):
    tmp, procs = sitl
    cfg = _fleet_config(tmp, [launch.port_of(i) + 2 for i in INSTANCES], duration_s=600.0, signed=True)
    probes = [Probe(launch.port_of(i)) for i in INSTANCES]  # SERIAL0: unsigned is fine there
    try:
        p = procs.start("gcs-kill", [sys.executable, "-m", "gcs.cli", "run", "--config", str(cfg), "--no-figures"])
        wait_for(lambda: procs.log("gcs-kill").count("-> ACTIVE") >= 3, 120, "three ACTIVE rovers", 0.5)
        for i, pr in enumerate(probes):
            _ask_interval(pr, i + 1)

        def speeds(since):
            return [[math.hypot(g.vn_m_s, g.ve_m_s) for g in pr.of(GlobalPosition, since) if g.sysid == i + 1]
                    for i, pr in enumerate(probes)]

        wait_for(lambda: all(s and s[-1] > 0.5 for s in speeds(time.monotonic() - 0.5)), 30, "all rovers moving", 0.2)
        t_kill = time.monotonic()
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        time.sleep(7.0)  # the firmware's 3 s, its deceleration ramp (~1.5 s from 1.5 m/s), then standing
        stopped_after_s = []
        for i, pr in enumerate(probes):
            fixes = [(t, math.hypot(g.vn_m_s, g.ve_m_s)) for t, g in list(pr.events)
                     if isinstance(g, GlobalPosition) and g.sysid == i + 1 and t >= t_kill]
            moving = [t for t, v in fixes if v >= 0.1]
            stopped_after_s.append(round((max(moving) if moving else t_kill) - t_kill, 2))
            assert all(v < 0.1 for t, v in fixes if t > t_kill + 5.5), (i, fixes[-20:])
        # it kept going until its own setpoint timeout (the stop came from the firmware), then stopped
        assert all(3.0 <= s_ < 5.5 for s_ in stopped_after_s), stopped_after_s
        print(f"rovers stopped {stopped_after_s} s after the GCS was killed")
    finally:
        for pr in probes:
            pr.close()
