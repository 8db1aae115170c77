"""Signing with independent peers, real processes on loopback.

* MAVProxy (its own signing module, key = SHA-256 of a passphrase) with the rover's key arms a
  signed simulated rover and switches it to GUIDED; MAVProxy with another key changes nothing and
  the rover counts its frames as bad signatures.
* `gcs run` with [signing] and three UDP rovers: a signed sim rover on udpin while junk datagrams
  hit that port from another local port (the GCS stays locked to the rover: the attacker gets not
  one frame, the rover gets the GCS's); a plain pymavlink peer without the key on udp:// (every
  frame dropped as unsigned, counted) and one on udpin:// (never locked to, counted); and every
  frame the GCS sends is signed.
"""

from __future__ import annotations

import ast
import hashlib
import math
import os
import re
import socket
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from fleetbase.signing_key import write_key_file
from gcs.commands.demo import GAINS, GCS, HOME, SCENARIO, stop_process
from gcs.scenario import load_scenario
from protocols import profile as P
from protocols.codec import Heartbeat, MavCodec, Signing
from protocols.codec.signing import IFLAG_SIGNED
from protocols.mavlink import fleet_v20 as _d
from tests.helpers import Processes, wait_for

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(SCENARIO)
PASSPHRASE = "fleet-interop"
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()  # MAVProxy's passphrase_to_key
pytestmark = pytest.mark.integration


def udp(port: int = 0, timeout_s: float = 0.1) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(timeout_s)
    return s


def sim_rover(procs, name, sysid, mavlink, key_file, *extra):
    x, y, th = SC.robots[sysid - 1].start
    return procs.start(name, [sys.executable, "-m", "sim.rover", "--fleet", "t", "--sysid", str(sysid),
                              f"--start={x},{y},{math.degrees(th)}", "--no-zenoh", "--mavlink", mavlink,
                              "--signing-key-file", str(key_file), "--home-lat", str(HOME[0]),
                              "--home-lon", str(HOME[1]), *extra])


def sim_counters(procs, proc, name) -> dict:
    stop_process(proc)
    m = re.search(r"link counters (\{.*\})", procs.log(name))
    assert m, procs.log(name)[-2000:]
    return ast.literal_eval(m.group(1))["shared"]


def test_mavproxy_with_the_key_arms_and_sets_guided_and_with_another_key_nothing(tmp_path):
    pytest.importorskip("MAVProxy")
    mavproxy = Path(sys.executable).parent / "mavproxy.py"
    key_file = tmp_path / "k.key"
    write_key_file(key_file, KEY)
    with ExitStack() as stack:
        procs = Processes(stack, tmp_path, tmp_path)
        state, listeners = {}, {}
        for name, phrase in (("right", PASSPHRASE), ("wrong", "not-the-passphrase")):
            port = free_port(socket.SOCK_DGRAM)
            listeners[name] = stack.enter_context(udp())
            state[name] = {"sim": sim_rover(procs, f"sim-{name}", 1, f"udpin:127.0.0.1:{port}", key_file),
                           "codec": MavCodec(system_id=255, component_id=190, datagrams=True, signing=Signing(KEY)),
                           "hb": None}
            wait_for(lambda n=name: " up: " in procs.log(f"sim-{n}"), 20.0, f"sim rover {name} up")
            procs.start(f"mavproxy-{name}", [str(mavproxy), f"--master=udpout:127.0.0.1:{port}",
                        f"--out=udpout:127.0.0.1:{listeners[name].getsockname()[1]}", "--daemon",
                        "--non-interactive", "--no-state",
                        f"--cmd=signing key {phrase}; long MAV_CMD_COMPONENT_ARM_DISARM 1; "
                        f"long MAV_CMD_DO_SET_MODE 1 {int(P.RoverMode.GUIDED)}"],
                        env={**os.environ, "MAVLINK20": "1"})

        def poll():
            for name, s in state.items():
                try:
                    data = listeners[name].recv(65535)  # the rover's frames, forwarded by MAVProxy
                except socket.timeout:
                    continue
                for ev in s["codec"].feed(data):
                    if isinstance(ev, Heartbeat) and ev.sysid == 1:
                        s["hb"] = ev
            hb = state["right"]["hb"]
            return (hb is not None and hb.armed and hb.custom_mode == int(P.RoverMode.GUIDED)
                    and state["wrong"]["hb"] is not None)

        wait_for(poll, 30.0, "the rover armed in GUIDED by MAVProxy (signed with the key), the other one heard")
        wrong = state["wrong"]["hb"]
        assert wrong is not None and not wrong.armed and wrong.custom_mode == int(P.RoverMode.HOLD)
        right_c = sim_counters(procs, state["right"]["sim"], "sim-right")
        wrong_c = sim_counters(procs, state["wrong"]["sim"], "sim-wrong")
    assert right_c["bad_signature"] == right_c["unsigned"] == 0 and right_c["events"] >= 2
    assert wrong_c["bad_signature"] >= 2 and wrong_c["events"] == 0, wrong_c


def _peer_loop(stop, sock_, sysid, dest=None, seen=None):
    """A pymavlink peer without the key: a rover's HEARTBEAT and position, unsigned, 10 Hz (to
    ``dest``, or back to whoever sent to ``sock_``); what it receives goes to ``seen``."""
    mav = _d.MAVLink(None, sysid, 1)
    hb = _d.MAVLink_heartbeat_message(P.MAV_TYPE_GROUND_ROVER, P.MAV_AUTOPILOT_ARDUPILOTMEGA, 1, 4, 3, 3)
    pos = _d.MAVLink_global_position_int_message(0, int(HOME[0] * 1e7), int(HOME[1] * 1e7), 0, 0, 0, 0, 0, 0)
    while not stop.is_set():
        try:
            data, addr = sock_.recvfrom(65535)
            if seen is not None:
                seen.append(data)
            dest = dest or addr
        except socket.timeout:
            pass
        if dest is not None:
            sock_.sendto(bytes(hb.pack(mav)) + bytes(pos.pack(mav)), dest)


def _frames(datagrams):
    out = []
    for d in datagrams:
        i = 0
        while i + 12 <= len(d) and d[i] == 0xFD:
            n = 12 + d[i + 1] + (13 if d[i + 2] & IFLAG_SIGNED else 0)
            out.append(d[i:i + n])
            i += n
    return out


def test_gcs_keeps_its_rover_under_junk_and_drops_unsigned_peers(tmp_path):
    key_file = tmp_path / "mavlink-signing.key"
    write_key_file(key_file, KEY)
    g1, g3 = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    stop = threading.Event()
    with ExitStack() as stack:
        procs = Processes(stack, tmp_path, ROOT)
        peer2, peer3, evil = stack.enter_context(udp()), stack.enter_context(udp()), stack.enter_context(udp())
        threads: list[threading.Thread] = []

        def end_threads():
            stop.set()
            for t in threads:
                t.join(timeout=5.0)

        stack.callback(end_threads)  # before the sockets close
        urls = [f"udpin://127.0.0.1:{g1}", f"udp://127.0.0.1:{peer2.getsockname()[1]}", f"udpin://127.0.0.1:{g3}"]
        rovers = "".join(f'\n[[rovers]]\nrole = "{n}"\nurl = "{u}"\nsysid = {i + 1}\n'
                         for i, (n, u) in enumerate(zip(SC.names, urls)))
        cfg = tmp_path / "fleet.toml"
        cfg.write_text(f'[fleet]\nname = "t"\nscenario = "{SCENARIO}"\ngains = "{GAINS}"\n'
                       f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                       f'[signing]\nkey_file = "{key_file.name}"\n{rovers}')
        seen2: list[bytes] = []
        threads += [threading.Thread(target=_peer_loop, args=(stop, peer2, 2, None, seen2), daemon=True),
                    threading.Thread(target=_peer_loop, args=(stop, peer3, 3, ("127.0.0.1", g3)), daemon=True)]

        def junk():  # ~185 datagrams/s at the GCS's udpin port of rover 1, from another local port
            while not stop.is_set():
                evil.sendto(b"\xfd\x09\x00junk" * 4, ("127.0.0.1", g1))
                time.sleep(1 / 185)

        threads.append(threading.Thread(target=junk, daemon=True))
        gcs = procs.start("gcs", [*GCS, "run", "--config", str(cfg)])
        for t in threads:
            t.start()
        sim = sim_rover(procs, "sim", 1, f"udpout:127.0.0.1:{g1}", key_file)
        wait_for(lambda: "locked to" in procs.log("gcs") and len(seen2) >= 6, 30.0, "the GCS locked and talking")
        time.sleep(0.5)  # junk and unsigned peers keep going while the GCS runs (not an assertion)
        stolen = []
        evil.settimeout(0.01)
        for _ in range(50):
            try:
                stolen.append(evil.recv(65535))
            except socket.timeout:
                pass
        stop_process(gcs)
        rover = sim_counters(procs, sim, "sim")
        log = procs.log("gcs")
    counters = ast.literal_eval(re.search(r"link counters (\{.*\})", log).group(1))
    links = ast.literal_eval(re.search(r"links: (\{.*\})", log).group(1))
    assert stolen == []  # not one GCS frame went to the junk's port
    assert rover["events"] >= 3 and rover["unsigned"] == rover["bad_signature"] == 0  # the GCS's frames, signed
    assert counters[0]["events"] > 0 and "dropped" in links[0], links[0]  # the rover's frames; junk counted
    assert counters[1]["unsigned"] > 0 and counters[1]["events"] == 0  # the unsigned peer on udp://
    assert "listening (dropped" in links[2] and "signed with our key" in links[2]  # never locked
    frames = _frames(seen2)
    assert frames and all(f[2] & IFLAG_SIGNED for f in frames)  # the GCS signs every frame
