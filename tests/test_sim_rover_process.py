"""The rover process (python -m sim.rover): CLI errors, and integration tests
with real processes, real sockets and real Zenoh sessions on loopback.

Every wait has a deadline; no fixed sleeps; every process is ended in finally.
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
from contextlib import contextmanager
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from fleetbase.urls import UdpOutUrl
from tests.helpers import INSECURE, wait_for

from protocols import keys
from protocols import profile as P
from protocols.codec import CommandAck, GlobalPosition, Heartbeat, MavCodec
from protocols.frames import WorldFrame

ROOT = Path(__file__).resolve().parents[1]


def rover_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "sim.rover", *args]


@contextmanager
def running(cmd: list[str], **kw):
    """Start a process; always end it (SIGTERM, then SIGKILL) and reap it."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        for stream in (proc.stdout, proc.stderr):
            if stream:
                stream.close()




# ------------------------------------------------------------------ CLI


@pytest.mark.parametrize(
    "args, message",
    [
        (["--fleet", "a/b", "--sysid", "1"], "invalid fleet name"),
        (["--fleet", "f"], "no rovers"),
        (["--fleet", "f", "--sysid", "0"], "invalid sysid 0"),
        (["--fleet", "f", "--sysid", "1", "--sysid", "1"], "duplicate --sysid"),
        (["--fleet", "f", "--sysid", "1", "--start", "1,2"], "x,y,theta_deg"),
        (["--fleet", "f", "--count", "2", "--start", "0,0,0"], "1 --start poses for 2 rovers"),
        (["--fleet", "f", "--sysid", "1", "--mavlink", "tcp:1.2.3.4:5"], "udpout:HOST:PORT"),
        (["--fleet", "f", "--sysid", "1", "--rate-hz", "0"], "--rate-hz must be a positive"),
        (["--fleet", "f", "--sysid", "1", "--no-zenoh"], "unreachable"),
        (["--fleet", "f", "--sysid", "1", "--metres-per-unit", "-1"], "metres_per_unit"),
        (["--fleet", "f", "--sysid", "1", "--fault-tx-loss", "2"], "tx_loss"),
        (["--fleet", "f", "--sysid", "x"], "invalid int value"),
    ],
)
def test_bad_arguments_exit_2_with_a_message_and_no_traceback(args, message):
    r = subprocess.run(rover_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert message in r.stderr
    assert "Traceback" not in r.stderr


def test_parse_args_builds_one_validated_config():
    from sim.rover import parse_args

    cfg, level = parse_args(["--fleet", "f", "--count", "3", "--first-sysid", "10", "--metres-per-unit", "0.5",
                             "--home-lat", "47", "--home-lon", "8", "--mavlink", "udpout:127.0.0.1:14550"])
    assert cfg.sysids == (10, 11, 12) and cfg.starts[2] == (10.0, 0.0, 0.0)
    assert cfg.frame == WorldFrame(home_lat_deg=47.0, home_lon_deg=8.0, metres_per_unit=0.5)
    assert cfg.zenoh_connect == ("tls/127.0.0.1:7447",) and cfg.zenoh_mode == "client"  # secure by default
    assert cfg.mavlink == UdpOutUrl("127.0.0.1", 14550)
    assert level == "INFO"


def test_negative_start_poses_parse_with_a_space_or_an_equals_sign():
    from sim.rover import parse_args

    cfg, _ = parse_args(["--fleet", "f", "--sysid", "1", "--sysid", "2", "--start", "-300,-200,90",
                         "--start=-700.5,900,-45"])
    assert cfg.starts[0][:2] == (-300.0, -200.0) and cfg.starts[1][:2] == (-700.5, 900.0)
    assert math.isclose(cfg.starts[0][2], math.pi / 2) and math.isclose(cfg.starts[1][2], -math.pi / 4)
    # a negative value that is not a pose is still reported, not swallowed
    with pytest.raises(SystemExit) as e:
        parse_args(["--fleet", "f", "--sysid", "1", "--start", "-300,-200"])
    assert e.value.code == 2


# ---------------------------------------------------------- integration

_MAVSDK_CLIENT = r"""
import json, queue, sys
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.telemetry import Telemetry

def out(**kw):
    print(json.dumps(kw), flush=True)

m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
out(connection=str(m.add_any_connection(sys.argv[1])))
system = m.first_autopilot(20.0)
if system is None:
    out(error="no autopilot found"); sys.exit(1)
out(sysid=system.get_system_id(), autopilot=str(system.autopilot_type()))
positions = queue.Queue()
tel = Telemetry(system)
tel.subscribe_position(lambda p, _ud: positions.put((p.latitude_deg, p.longitude_deg)))
lat, lon = positions.get(timeout=20)
out(lat=lat, lon=lon)
Action(system).arm()
out(arm="ok")
"""


@pytest.mark.integration
def test_mavsdk_connects_over_udp_reads_position_and_arms():
    """An independent MAVLink implementation (MAVSDK, C++ via its PyPI wheel)
    discovers the simulated rover over plain UDP, reads its position from
    GLOBAL_POSITION_INT and arms it with COMMAND_LONG 400."""
    import mavsdk  # noqa: F401  (a test dependency: fail, never skip, if it is missing)
    port = free_port(socket.SOCK_DGRAM)
    frame = WorldFrame(home_lat_deg=47.1, home_lon_deg=8.2, metres_per_unit=2.0)
    client = [sys.executable, "-c", _MAVSDK_CLIENT, f"udpin://127.0.0.1:{port}"]
    with running(client) as sdk, running(rover_cmd(
            "--fleet", "it", "--sysid", "7", "--no-zenoh", "--mavlink", f"udpout:127.0.0.1:{port}",
            "--home-lat", "47.1", "--home-lon", "8.2", "--metres-per-unit", "2", "--start", "10,20,90")) as rover:
        lines = []

        def until(key):
            def pred():
                line = sdk.stdout.readline()  # the client ends itself within its own deadlines
                if not line:
                    raise AssertionError(f"MAVSDK client ended early: {lines}; stderr: {sdk.stderr.read()[-2000:]}")
                lines.append(json.loads(line))
                return lines[-1] if key in lines[-1] else None
            return wait_for(pred, 60, key)

        assert until("sysid")["sysid"] == 7
        pos = until("lat")
        lat, lon, _ = frame.world_to_global(10.0, 20.0, 0.0)
        assert pos["lat"] == pytest.approx(lat, abs=2e-7) and pos["lon"] == pytest.approx(lon, abs=2e-7)
        assert until("arm")["arm"] == "ok"
        assert sdk.wait(timeout=30) == 0
        assert rover.poll() is None  # still running; ended by the context manager


class UdpGcs:
    """A test GCS on a UDP socket using our codec."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.codec = MavCodec(system_id=255, component_id=190, datagrams=True)
        self.peer = None

    def poll(self):
        try:
            data, self.peer = self.sock.recvfrom(65535)
        except socket.timeout:
            return []
        return self.codec.feed(data)

    def send(self, data: bytes):
        self.sock.sendto(data, self.peer)

    def close(self):
        self.sock.close()


@pytest.mark.integration
def test_udp_arm_guided_drive_and_stop_after_the_timeout():
    """Over plain UDP: arm, GUIDED, drive with setpoints, stop sending; the rover
    reports zero speed once its (sim-time) 3 s timeout has passed. The sim runs
    4x faster than real time, so the timeout is 0.75 s of wall time."""
    gcs = UdpGcs()
    try:
        with running(rover_cmd("--fleet", "it", "--sysid", "2", "--no-zenoh", "--mavlink",
                               f"udpout:127.0.0.1:{gcs.port}", "--time-factor", "4", "--max-accel", "50",
                               "--home-lat", "10", "--home-lon", "20")):
            wait_for(lambda: any(isinstance(e, Heartbeat) for e in gcs.poll()), 30, "first HEARTBEAT")
            g = gcs.codec
            gcs.send(g.arm(target_system=2) + g.set_mode(target_system=2, mode=P.RoverMode.GUIDED))
            acks = []

            def two_acks():
                acks.extend(e for e in gcs.poll() if isinstance(e, CommandAck))
                return len(acks) >= 2

            wait_for(two_acks, 10, "two COMMAND_ACKs")
            assert {(a.command, a.result) for a in acks[:2]} == {(400, 0), (11, 0)}

            seen = {}

            def moving():
                gcs.send(g.setpoint(target_system=2, forward_m_s=2.0, yaw_rate_rad_s=0.0))
                for e in gcs.poll():
                    if isinstance(e, GlobalPosition) and e.ve_m_s > 1.9:
                        seen["moving_ms"] = e.time_boot_ms
                return "moving_ms" in seen

            wait_for(moving, 10, "the rover driving east at 2 m/s")
            # no more setpoints from here on

            def stopped():
                for e in gcs.poll():
                    if isinstance(e, GlobalPosition) and e.ve_m_s == 0.0 and e.vn_m_s == 0.0:
                        seen["stopped_ms"] = e.time_boot_ms
                        return True
                return False

            wait_for(stopped, 10, "the rover to stop after its setpoint timeout")
            # Not before the timeout, in the rover's own (sim) clock: the last setpoint
            # arrived no earlier than the moving report, and reports come every <= 0.5 s.
            assert seen["stopped_ms"] - seen["moving_ms"] >= (P.SETPOINT_TIMEOUT_S - 0.5) * 1000
    finally:
        gcs.close()


@pytest.mark.integration
def test_zenoh_liveliness_commands_and_telemetry_and_clean_exit():
    import zenoh
    from fleetbase.zenoh_session import zenoh_config

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    fleet = "zit"
    session = zenoh.open(zenoh_config("peer", (), (endpoint,)))
    inbox: queue.Queue = queue.Queue()
    alive: queue.Queue = queue.Queue()
    decls = []
    try:
        decls.append(session.declare_subscriber(keys.all_mavlink_up(fleet),
                                                lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes()))))
        decls.append(session.liveliness().declare_subscriber(keys.all_alive(fleet),
                                                             lambda s: alive.put((str(s.key_expr), str(s.kind))),
                                                             history=True))
        codecs = {s: MavCodec(system_id=255, component_id=190, datagrams=True) for s in (5, 6)}
        with running(rover_cmd("--fleet", fleet, "--sysid", "5", "--sysid", "6", "--zenoh-connect", endpoint,
                               "--start", "0,0,0", "--start", "10,0,0", *INSECURE)) as rover:
            seen = set()

            def both_alive():
                try:
                    key, kind = alive.get(timeout=0.2)
                except queue.Empty:
                    return False
                if kind.endswith("PUT"):
                    seen.add(keys.parse_rover_key(key).sysid)
                return seen == {5, 6}

            wait_for(both_alive, 30, "liveliness tokens of rovers 5 and 6")

            def events():
                try:
                    key, data = inbox.get(timeout=0.2)
                except queue.Empty:
                    return []
                sysid = keys.parse_rover_key(key).sysid
                return codecs[sysid].feed(data)

            wait_for(lambda: any(isinstance(e, Heartbeat) and e.sysid == 6 for e in events()), 30, "HEARTBEAT of 6")
            session.put(keys.mavlink_down(fleet, 6), codecs[6].arm(target_system=6),
                        congestion_control=zenoh.CongestionControl.BLOCK)
            ack = wait_for(lambda: next((e for e in events() if isinstance(e, CommandAck)), None), 10, "ack")
            assert (ack.sysid, ack.command, ack.result) == (6, 400, P.MavResult.ACCEPTED)
            # a frame for rover 5 on rover 6's key is dropped (counted by the rover), not executed
            session.put(keys.mavlink_down(fleet, 6), codecs[6].arm(target_system=5),
                        congestion_control=zenoh.CongestionControl.BLOCK)
            hb5 = wait_for(lambda: next((e for e in events() if isinstance(e, Heartbeat) and e.sysid == 5), None),
                           10, "HEARTBEAT of 5")
            assert not hb5.armed
            rover.send_signal(signal.SIGTERM)
            assert rover.wait(timeout=20) == 0
            gone = set()

            def both_gone():
                try:
                    key, kind = alive.get(timeout=0.2)
                except queue.Empty:
                    return False
                if kind.endswith("DELETE"):
                    gone.add(keys.parse_rover_key(key).sysid)
                return gone == {5, 6}

            wait_for(both_gone, 10, "liveliness tokens to go away after SIGTERM")
            err = rover.stderr.read()
            assert "Traceback" not in err and "other_target': 1" in err
    finally:
        for d in decls:
            d.undeclare()
        session.close()


@pytest.mark.integration
def test_receipts_file_gives_latency_from_the_gcs_stamp(tmp_path):
    """The latency receipts: the GCS stamps time_boot_ms with its monotonic ms;
    the rover appends (sysid, stamp, rx monotonic s) to the receipts file."""
    gcs = UdpGcs()
    receipts = tmp_path / "receipts.csv"
    try:
        with running(rover_cmd("--fleet", "it", "--sysid", "9", "--no-zenoh", "--mavlink",
                               f"udpout:127.0.0.1:{gcs.port}", "--receipts", str(receipts))) as rover:
            wait_for(lambda: any(isinstance(e, Heartbeat) for e in gcs.poll()), 30, "first HEARTBEAT")
            for _ in range(5):
                gcs.send(gcs.codec.setpoint(target_system=9, forward_m_s=0.0, yaw_rate_rad_s=0.0,
                                            time_boot_ms=int(time.monotonic() * 1000)))
            # frames on one socket are handled in order: the ack means the setpoints were too
            gcs.send(gcs.codec.arm(target_system=9))
            wait_for(lambda: any(isinstance(e, CommandAck) for e in gcs.poll()), 10, "COMMAND_ACK")
            rover.send_signal(signal.SIGINT)
            assert rover.wait(timeout=20) == 0
        rows = [line.split(",") for line in receipts.read_text().splitlines()]
        assert len(rows) == 5 and all(r[0] == "9" for r in rows)
        lat_ms = [(float(r[2]) * 1000 - int(r[1])) % 2**32 for r in rows]
        assert all(0 <= x < 10_000 for x in lat_ms)  # sane, not asserting a timing
        assert not any(math.isnan(x) for x in lat_ms)
    finally:
        gcs.close()
