"""`gcs run` commands a simulated rover over its tcp:// and serial:// links.

Real ArduPilot rovers are often reached over TCP (SITL's tcp:5760, a telemetry
radio's network bridge) or a serial telemetry radio. Here the leader (sysid 1)
is reached through a byte-stream link and a small relay in the test moves the
bytes between that stream and the simulated rover's UDP endpoint
(``--mavlink udpin:...``), like a telemetry bridge would:

* tcp:// -- the relay is the TCP server; the GCS connects to it;
* serial:// -- a pseudo-terminal pair; the GCS opens the slave /dev/pts/N with
  pyserial (a real tty), the relay holds the master.

The relay only moves bytes (stream -> cut into whole MAVLink frames, one per
datagram, because the rover's UDP endpoint is datagram-oriented; datagram ->
written to the stream as is); both MAVLink peers are our GCS and the sim rover.
The two followers are reached over plain UDP. Every wait has a deadline; the
relay thread, its sockets / fds and all processes are closed in finally.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import socket
import threading
import tty

import pytest

from gcs.io.tlog import FrameSplitter, read_tlog
from protocols import profile as P
from protocols.codec import CommandLong, GlobalPosition, Heartbeat, MavCodec, PositionTargetLocalNed, SetMode

from fleetbase.ports import free_port
from test_gcs_integration import Rig, finished

pytestmark = pytest.mark.integration
SET_POSITION_TARGET = 84  # SET_POSITION_TARGET_LOCAL_NED message id


class Relay:
    """Moves bytes between one byte stream (an accepted TCP connection, or a pty
    master fd) and a UDP peer (the rover's udpin endpoint), on one thread."""

    def __init__(self, rover_port: int, *, listen: socket.socket | None = None, fd: int | None = None,
                 drop_after_setpoints: int | None = None):
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.connect(("127.0.0.1", rover_port))
        self.listen, self.fd, self.conn = listen, fd, None
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.udp, selectors.EVENT_READ, "udp")
        if listen is not None:
            self.sel.register(listen, selectors.EVENT_READ, "accept")
        else:
            self.sel.register(fd, selectors.EVENT_READ, "stream")
        self.splitter = FrameSplitter(stream=True)
        self.to_rover = self.to_gcs = self.accepts = 0  # bytes relayed, TCP connections accepted
        self.error: BaseException | None = None
        self.drop_after = drop_after_setpoints  # cut the TCP connection once after this many setpoints
        self.setpoints = 0  # SET_POSITION_TARGET_LOCAL_NED frames relayed to the rover
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)
        self._thread.start()

    def _write_stream(self, data: bytes) -> None:
        if self.listen is not None:
            if self.conn is not None:
                try:
                    self.conn.sendall(data)
                except (BrokenPipeError, ConnectionResetError):  # GCS gone; its close shows up on recv
                    pass
            return
        view = memoryview(data)
        while view:
            view = view[os.write(self.fd, view):]

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                for key, _ in self.sel.select(timeout=0.05):
                    if key.data == "accept":
                        conn, _ = self.listen.accept()
                        if self.conn is not None:  # the GCS reconnected: the newest connection wins
                            self.sel.unregister(self.conn)
                            self.conn.close()
                        self.conn, self.accepts = conn, self.accepts + 1
                        self.sel.register(conn, selectors.EVENT_READ, "stream")
                    elif key.data == "stream":
                        if self.listen is not None:
                            if key.fileobj is not self.conn:  # closed or replaced earlier in this batch of events
                                continue
                            try:
                                data = self.conn.recv(65536)
                            except ConnectionResetError:  # the GCS closed with bytes unread (at exit)
                                data = b""
                            if not data:
                                self.sel.unregister(self.conn)
                                self.conn.close()
                                self.conn = None
                                continue
                        else:
                            data = os.read(self.fd, 65536)
                        for frame in self.splitter.split(data):
                            self.to_rover += len(frame)
                            if frame[0] == 0xFD and int.from_bytes(frame[7:10], "little") == SET_POSITION_TARGET:
                                self.setpoints += 1
                            try:
                                self.udp.send(frame)
                            except ConnectionRefusedError:  # rover not bound yet
                                pass
                    else:
                        try:
                            data = self.udp.recv(65535)
                        except ConnectionRefusedError:
                            continue
                        self.to_gcs += len(data)
                        self._write_stream(data)
                        if self.drop_after is not None and self.setpoints >= self.drop_after and self.conn:
                            self.drop_after = None  # the bridge drops the connection mid-mission
                            self.sel.unregister(self.conn)
                            self.conn.close()
                            self.conn = None
        except BaseException as exc:  # reported by close(), the test fails there
            self.error = exc

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        assert not self._thread.is_alive(), "relay thread did not stop"
        self.sel.close()
        for s in (self.conn, self.udp):
            if s is not None:
                s.close()


def run_leader_over(tmp_path, kind: str, drop_after_setpoints: int | None = None):
    factor, dur = 5.0, 12.0  # 2.4 s of mission; process start-up is most of the ~8 s
    p1, p2, p3 = (free_port(socket.SOCK_DGRAM) for _ in range(3))
    stats = {}
    fds_before = sorted(os.listdir("/proc/self/fd"))
    with Rig(tmp_path, factor=factor) as rig:
        if kind == "tcp":
            listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            rig.stack.callback(listen.close)
            listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            listen.bind(("127.0.0.1", 0))
            listen.listen(1)
            url = f"tcp://127.0.0.1:{listen.getsockname()[1]}"
            relay = Relay(p1, listen=listen, drop_after_setpoints=drop_after_setpoints)
        else:
            master, slave = os.openpty()
            rig.stack.callback(os.close, master)
            rig.stack.callback(os.close, slave)  # held open: the master reads EIO while no slave is open
            tty.setraw(master)
            tty.setraw(slave)  # no echo or line editing before pyserial opens (and sets raw) itself
            url = f"serial://{os.ttyname(slave)}?baud=57600"
            relay = Relay(p1, fd=master)
        rig.stack.callback(relay.close)  # runs before the fds above are closed (LIFO)
        rig.rovers("rover1", [1], "--no-zenoh", "--mavlink", f"udpin:127.0.0.1:{p1}", zenoh=False)
        rig.rovers("rover2", [2], "--no-zenoh", "--mavlink", f"udpin:127.0.0.1:{p2}", zenoh=False)
        rig.rovers("rover3", [3], "--no-zenoh", "--mavlink", f"udpin:127.0.0.1:{p3}", zenoh=False)
        gcs = rig.gcs([url, f"udp://127.0.0.1:{p2}", f"udp://127.0.0.1:{p3}"], dur, zenoh=False)
        rc = finished(gcs, 60)
        stats.update(to_rover=relay.to_rover, to_gcs=relay.to_gcs, accepts=relay.accepts, relayed_setpoints=relay.setpoints)
        assert relay.error is None, repr(relay.error)
        assert rc == 0, (tmp_path / "gcs.log").read_text()[-3000:]
    assert sorted(os.listdir("/proc/self/fd")) == fds_before  # relay sockets, pty, logs all closed
    m = json.loads((tmp_path / "out/metrics.json").read_text())
    # metrics.json is written only when every rover reached ACTIVE and the mission ran
    # the recorded telemetry ends a few rover ticks before the mission clock does
    # (at x5 one wall-clock hiccup is 0.5 s of sim time): ran most of the mission, not more
    assert 0.8 * dur <= m["duration_s"] <= dur + 0.5
    rovers = m["over_the_wire"]["rovers"]
    assert rovers["leader"]["url"] == url
    assert {r["final_phase"] for r in rovers.values()} == {"STOPPED"}, rovers
    # the tlog: rover 1's frames can only have come over the stream link; ours to
    # system 1 (arm, GUIDED, stream requests, setpoints) only went out over it
    codec = MavCodec(system_id=255, component_id=190, accept_targets={1, 2, 3, 255}, datagrams=True)
    events = [ev for _, fr in read_tlog(tmp_path / "fleet.tlog") for ev in codec.feed(fr)]
    assert codec.counters.dropped == 0, codec.counters
    up = [ev for ev in events if ev.sysid == 1]
    down = [ev for ev in events if ev.sysid == 255 and getattr(ev, "target_system", None) == 1]
    pos = [ev for ev in up if isinstance(ev, GlobalPosition)]
    setpoints = [ev for ev in down if isinstance(ev, PositionTargetLocalNed)]
    commands = {ev.command for ev in down if isinstance(ev, CommandLong)}
    assert any(isinstance(ev, Heartbeat) for ev in up) and pos, "no telemetry from rover 1 in the tlog"
    assert P.MAV_CMD_COMPONENT_ARM_DISARM in commands and P.MAV_CMD_SET_MESSAGE_INTERVAL in commands, commands
    assert any(isinstance(ev, SetMode) for ev in down) or P.MAV_CMD_DO_SET_MODE in commands
    assert len(setpoints) > 10 and max(sp.forward_m_s for sp in setpoints) > 1.0
    # it drove: ground speed reported by the rover, and the distance between its first and last fix
    lat0 = math.radians(pos[0].lat_deg)
    moved_m = 6371e3 * math.hypot(math.radians(pos[-1].lat_deg - pos[0].lat_deg),
                                  math.radians(pos[-1].lon_deg - pos[0].lon_deg) * math.cos(lat0))
    v_max = max(math.hypot(p.vn_m_s, p.ve_m_s) for p in pos)
    assert v_max > 1.0 and moved_m > 10.0, (v_max, moved_m)
    stats.update(moved_m=round(moved_m, 1), v_max=round(v_max, 2), up_frames=len(up), down_frames=len(down),
                 setpoints=len(setpoints))
    return m, stats


@pytest.mark.parametrize("kind", ["tcp", "serial"])
def test_gcs_commands_a_rover_over_a_byte_stream_link(tmp_path, kind):
    _, stats = run_leader_over(tmp_path, kind)
    print(kind, stats)  # shown with -s


def test_gcs_reconnects_when_the_tcp_bridge_drops_the_connection_mid_mission(tmp_path):
    """The bridge closes the GCS's connection once, mid-mission (after it has
    relayed 8 setpoints, so the leader is ACTIVE); the GCS connects again and the
    mission finishes with every rover still commanded (no rover lost: STOPPED)."""
    _, stats = run_leader_over(tmp_path, "tcp", drop_after_setpoints=8)
    assert stats["accepts"] == 2, stats
    print("tcp drop", stats)
