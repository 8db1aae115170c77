"""The ground station over the wire: real processes (Zenoh router, sim rovers,
`gcs run`, `gcs bridge`), real Zenoh sessions on loopback, real MAVLink bytes.

Time factors keep runs short; every wait has a deadline; every process is
ended in finally. Run alone with ``pytest -m integration tests/test_gcs_integration.py``.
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
from tests.helpers import INSECURE, INSECURE_TOML, wait_for

from gcs.commands.demo import GAINS, GCS, HOME, SCENARIO, stop_process
from gcs.scenario import load_scenario
from protocols import keys

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(SCENARIO)
pytestmark = pytest.mark.integration




class Rig:
    """Processes of one test; all ended (SIGTERM, then SIGKILL) on exit."""

    def __init__(self, tmp: Path, factor: float):
        self.tmp, self.factor = tmp, factor
        self.stack = ExitStack()
        self.port = free_port()
        self.session = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.session is not None:
            self.session.close()
        self.stack.close()

    def start(self, name, cmd, **kw):
        log = self.stack.enter_context(open(self.tmp / f"{name}.log", "w"))
        p = subprocess.Popen(cmd, cwd=ROOT, stderr=log, stdout=kw.pop("stdout", log), **kw)
        self.stack.callback(stop_process, p)
        return p

    def router(self):
        p = self.start("router", [sys.executable, "-m", "gcs.io.router", "--listen", f"tcp/127.0.0.1:{self.port}",
                                  *INSECURE],
                       stdout=subprocess.PIPE, text=True)
        assert "ready" in p.stdout.readline()
        return p

    def rovers(self, name, sysids, *extra, zenoh=True):
        cmd = [sys.executable, "-m", "sim.rover", "--fleet", "t", "--time-factor", str(self.factor),
               "--rate-hz", str(round(10 * self.factor)), "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]),
               "--log-level", "WARNING"]
        if zenoh:
            cmd += ["--zenoh-mode", "client", "--zenoh-connect", f"tcp/127.0.0.1:{self.port}", *INSECURE]
        for s in sysids:
            x, y, th = SC.robots[s - 1].start
            cmd += ["--sysid", str(s), f"--start={x},{y},{math.degrees(th)}"]
        return self.start(name, cmd + list(extra))

    def gcs(self, urls, duration_s, zenoh=True, out="out", extra=""):
        rovers = "".join(f'\n[[rovers]]\nrole = "{n}"\nurl = "{u}"\nsysid = {i + 1}\n'
                         for i, (n, u) in enumerate(zip(SC.names, urls)))
        z = f'\n[zenoh]\nmode = "client"\nconnect = ["tcp/127.0.0.1:{self.port}"]\n' + INSECURE_TOML if zenoh else ""
        cfg = self.tmp / "fleet.toml"
        cfg.write_text(f'[fleet]\nname = "t"\nscenario = "{SCENARIO}"\ngains = "{GAINS}"\ntime_factor = {self.factor}\n'
                       f'duration_s = {duration_s}\ntlog = "{self.tmp / "fleet.tlog"}"\n'
                       f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n{z}{extra}{rovers}')
        return self.start("gcs", [*GCS, "run", "--config", str(cfg), "--out", str(self.tmp / out), "--no-figures"])

    def subscribe(self, key):
        from fleetbase.zenoh_session import open_zenoh

        if self.session is None:
            self.session = open_zenoh("client", [f"tcp/127.0.0.1:{self.port}"], (), 10.0)
        q: queue.SimpleQueue = queue.SimpleQueue()
        sub = self.session.declare_subscriber(key, lambda s: q.put((time.monotonic(), s.payload.to_bytes())))
        self.stack.callback(sub.undeclare)
        return q


def latest_status(q, pred, timeout_s, what):
    def poll():
        while True:
            try:
                t, payload = q.get_nowait()
            except queue.Empty:
                return None
            st = keys.check_status_schema(payload)
            if pred(st):
                return t, st
    return wait_for(poll, timeout_s, what)


def reference(duration_s):
    from gcs.lab.closedloop import run
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import load_gains
    from gcs.metrics import summarize

    return summarize(run(SC, FuzzyFormationController(SC.formation(), load_gains(GAINS), surface=True),
                         duration_s=duration_s), SC)


def finished(proc, timeout_s):
    proc.wait(timeout=timeout_s)
    return proc.returncode


# Over 200 s the followers are still converging (RMS over the second half ~25 and
# ~90 units); the wire adds telemetry age (<= 0.1 s, dead-reckoned away), setpoint
# latency and the rover's own tick phase (<= 0.1 s sim), and ticks skipped under
# load: within 10 % here when the machine is otherwise idle. With other heavy jobs on
# the two cores we measured -13 % and -16 % (ticks skipped, rover ticks late), so the
# test allows 20 % to stay a regression check rather than a load meter. Late in the
# paper run, where the in-process RMS is a fraction of a unit, the same few-centimetre
# effects are +30..110 % (make demo prints it).
# Time factor 5 (a tick every 20 ms of wall time), not 10: at 10 the GCS's and the rovers'
# 10 ms deadlines are shorter than a loaded machine's scheduling delay, so the GCS skipped
# 559-672 of its 2000 ticks (a 0.4-core CPU quota; 28 at factor 5) and the formation RMS
# came out +22..80 % (the flake under load > 13); it then measured the CPU, not the wire.
def test_three_rover_formation_over_the_wire_matches_in_process(tmp_path):
    dur = 200.0
    with Rig(tmp_path, factor=5.0) as rig:
        rig.router()
        rig.rovers("rovers", [1, 2, 3])
        status = rig.subscribe(keys.status("t"))
        gcs = rig.gcs([f"zenoh://t/{i}" for i in (1, 2, 3)], dur)
        latest_status(status, lambda st: st["mission"]["started"], 20, "mission start")
        assert finished(gcs, dur / rig.factor + 30) == 0
    m = json.loads((tmp_path / "out/metrics.json").read_text())
    ref = reference(dur)
    assert m["duration_s"] == pytest.approx(dur, abs=0.5)
    assert m["leader"]["cross_track_iae"] == pytest.approx(ref["leader"]["cross_track_iae"], rel=0.10)
    for name in ("right", "left"):
        assert m["followers"][name]["formation_rms"] == pytest.approx(ref["followers"][name]["formation_rms"],
                                                                      rel=0.20), name
    assert all(r["final_phase"] == "STOPPED" for r in m["over_the_wire"]["rovers"].values())


def test_killed_rover_is_reported_lost_within_3_s_and_the_others_keep_formation(tmp_path):
    """Run the way a fleet of 256 rovers or more runs (``[limits] inputs_per_tick_rovers``: what was heard
    applied once per tick, the Zenoh FIFOs looked at every 45 ms between ticks): no other test covers it
    (bench/fleet_scale.py does, at 1000 rovers); the formation test above runs the small fleet's way."""
    dur = 120.0
    with Rig(tmp_path, factor=5.0) as rig:  # not 10: see the formation test above (677 of 1470 ticks late)
        rig.router()
        rig.rovers("rovers12", [1, 2])
        victim = rig.rovers("rover3", [3])
        status = rig.subscribe(keys.status("t"))
        gcs = rig.gcs([f"zenoh://t/{i}" for i in (1, 2, 3)], dur, extra="[limits]\ninputs_per_tick_rovers = 1\n")
        latest_status(status, lambda st: (st["mission"]["t_s"] or 0) > 40, 30, "mission time > 40 s")
        victim.kill()
        t_kill = time.monotonic()
        t_lost, st = latest_status(status, lambda st: st["rovers"][2]["link"] == "lost", 3.0, "rover 3 reported lost")
        assert t_lost - t_kill < 3.0
        assert [r["phase"] for r in st["rovers"][:2]] == ["ACTIVE", "ACTIVE"]
        assert finished(gcs, dur / rig.factor + 30) == 0
    assert "inputs applied once per tick (3 rovers" in (tmp_path / "gcs.log").read_text()
    m = json.loads((tmp_path / "out/metrics.json").read_text())
    ref = reference(dur)
    assert m["over_the_wire"]["rovers"]["left"]["final_phase"] == "STOPPED"
    assert m["leader"]["cross_track_iae"] == pytest.approx(ref["leader"]["cross_track_iae"], rel=0.10)
    assert m["followers"]["right"]["formation_rms"] == pytest.approx(ref["followers"]["right"]["formation_rms"],
                                                                     rel=0.10)


def test_rover_whose_setpoints_stop_comes_to_a_standstill(tmp_path):
    from protocols.codec import GlobalPosition, MavCodec

    factor = 5.0
    with Rig(tmp_path, factor=factor) as rig:
        rig.router()
        rig.rovers("rovers", [1, 2, 3])
        status = rig.subscribe(keys.status("t"))
        up = rig.subscribe(keys.mavlink_up("t", 1))
        gcs = rig.gcs([f"zenoh://t/{i}" for i in (1, 2, 3)], 1000.0)
        codec = MavCodec(system_id=255, component_id=190, datagrams=True)

        def speed():
            v = None
            while True:
                try:
                    _, data = up.get_nowait()
                except queue.Empty:
                    return v
                for ev in codec.feed(data):
                    if isinstance(ev, GlobalPosition):
                        v = math.hypot(ev.vn_m_s, ev.ve_m_s)

        latest_status(status, lambda st: (st["mission"]["t_s"] or 0) > 10, 30, "mission time > 10 s")
        wait_for(lambda: (speed() or 0) > 4.0, 5, "leader driving at ~v_d")
        gcs.send_signal(signal.SIGSTOP)  # setpoints stop; the process is frozen, not gone
        try:
            t0 = time.monotonic()
            # ArduPilot: stop 3 s after the last setpoint, then decelerate (v_d / max_accel = 2.5 s), sim time
            budget_s = (3.0 + 5.0 / SC.actuator.max_accel + 1.0) / factor
            wait_for(lambda: (v := speed()) is not None and v < 0.05, budget_s + 2.0, "leader at a standstill")
            assert time.monotonic() - t0 > 2.0 / factor  # it did not stop before its timeout
        finally:
            gcs.send_signal(signal.SIGCONT)


def test_gcs_commands_rovers_over_udp_directly_and_through_the_bridge(tmp_path):
    from gcs.io.tlog import read_tlog
    from protocols.codec import MavCodec

    factor = 5.0
    p1 = free_port(socket.SOCK_DGRAM)
    b2 = free_port(socket.SOCK_DGRAM)
    with Rig(tmp_path, factor=factor) as rig:
        rig.router()
        rig.rovers("rover1", [1], "--no-zenoh", "--mavlink", f"udpin:127.0.0.1:{p1}", zenoh=False)
        rig.rovers("rover2", [2], "--no-zenoh", "--mavlink", f"udpout:127.0.0.1:{b2}", zenoh=False)
        rig.start("bridge", [*GCS, "bridge", "--mavlink", f"udpin:127.0.0.1:{b2}", "--fleet", "t", "--sysid", "2",
                             "--zenoh-mode", "client", "--zenoh-connect", f"tcp/127.0.0.1:{rig.port}", *INSECURE])
        rig.rovers("rover3", [3])
        gcs = rig.gcs([f"udp://127.0.0.1:{p1}", "zenoh://t/2", "zenoh://t/3"], 20.0)
        assert finished(gcs, 60) == 0
    m = json.loads((tmp_path / "out/metrics.json").read_text())
    assert 0.8 * 20.0 <= m["duration_s"] <= 20.0 + 0.5  # telemetry ends a few rover ticks before the clock
    assert {r["final_phase"] for r in m["over_the_wire"]["rovers"].values()} == {"STOPPED"}
    # the tlog holds both directions: frames from the three rovers and ours (255) to them
    codec = MavCodec(system_id=255, component_id=190, accept_targets={1, 2, 3, 255}, datagrams=True)
    sources = {ev.sysid for _, fr in read_tlog(tmp_path / "fleet.tlog") for ev in codec.feed(fr)}
    assert sources == {1, 2, 3, 255} and codec.counters.dropped == 0


def test_junk_from_a_peer_is_counted_in_fleet_status_and_the_gcs_keeps_commanding(tmp_path):
    """A misbehaving peer publishes junk on rover 3's up key: random bytes, a frame
    with a bad CRC, an unknown message id, a frame for another target system and a
    NaN setpoint. The GCS drops and counts all of it (visible in fleet status) and
    keeps all three rovers ACTIVE."""
    import numpy as np

    from protocols.codec import MavCodec

    factor = 5.0
    with Rig(tmp_path, factor=factor) as rig:
        rig.router()
        rig.rovers("rovers", [1, 2, 3])
        status = rig.subscribe(keys.status("t"))
        gcs = rig.gcs([f"zenoh://t/{i}" for i in (1, 2, 3)], 1000.0)
        latest_status(status, lambda st: all(r["phase"] == "ACTIVE" for r in st["rovers"]), 40, "all rovers ACTIVE")
        pub = rig.session.declare_publisher(keys.mavlink_up("t", 3))
        rig.stack.callback(pub.undeclare)
        rover3 = MavCodec(system_id=3, component_id=1)
        rng = np.random.default_rng(0)
        good = rover3.rover_heartbeat(mode=15, armed=True)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        unknown = bytearray(good)
        unknown[7:10] = (0x7F, 0x7F, 0x7F)  # message id nobody knows (CRC then fails or id unknown)
        other_target = rover3.arm(target_system=42)
        nan_setpoint = rover3.position_target_raw(target_system=255, vx=float("nan"))
        junk = [rng.integers(0, 256, 300, dtype=np.uint8).tobytes(), bytes(bad_crc), bytes(unknown),
                other_target, nan_setpoint, good[: len(good) // 2]]
        for _ in range(5):
            for j in junk:
                pub.put(j)

        def counted(st):
            d = st["rovers"][2].get("drops") or {}
            return d.get("dropped", 0) >= 5 and d.get("garbage_bytes", 0) > 0
        _, st = latest_status(status, counted, 20, "rover 3's drops in fleet status")
        d = st["rovers"][2]["drops"]
        assert d["bad_crc"] + d["unknown_id"] > 0 and d["other_target"] + d["invalid_value"] > 0, d
        _, st = latest_status(status, lambda s: True, 10, "a later status")
        assert all(r["phase"] == "ACTIVE" for r in st["rovers"]), [r["phase"] for r in st["rovers"]]
        assert gcs.poll() is None  # still running
