"""Links that cannot be hijacked: a ``udpin://`` link locks to its rover's HEARTBEAT (signed where
signing is required) and junk from another local port neither reaches the codec nor redirects our
sends (unlocked, as before, it does: the test can fail); ``udp://`` sends from loopback and takes only
its peer's datagrams; ``gcs bridge`` passes down only frames for its own vehicle, byte for byte."""

from __future__ import annotations

import queue
import socket

from fleetbase.links import UdpLink
from fleetbase.ports import free_port
from fleetbase.urls import UdpInUrl, UdpOutUrl
from gcs.io.bridge import for_vehicle, from_vehicle
from gcs.io.tlog import FrameSplitter
from protocols import profile as P
from protocols.codec import MavCodec, Signing
from protocols.codec.peer import has_heartbeat_of, target_system_of
from tests.helpers import wait_for

KEY = bytes(range(3, 35))


def rover_hb(sysid=1, key=None) -> bytes:
    sg = None if key is None else Signing(key, timestamp=10**12)
    return MavCodec(system_id=sysid, component_id=1, signing=sg).rover_heartbeat(mode=P.RoverMode.HOLD, armed=False)


def sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(5.0)
    return s


def _udpin(expect_sysid, key=None):
    port = free_port(socket.SOCK_DGRAM)
    got: queue.Queue = queue.Queue()
    link = UdpLink(UdpInUrl("127.0.0.1", port), expect_sysid=expect_sysid, signing_key=key)
    link.start(lambda data, rx: got.put(data))
    return link, port, got


def _hijack(expect_sysid):
    """Rover heartbeat, then junk from an attacker's port; returns (who got our reply, link)."""
    link, port, got = _udpin(expect_sysid)
    rover, evil = sock(), sock()
    try:
        rover.sendto(rover_hb(1), ("127.0.0.1", port))
        assert got.get(timeout=5.0) == rover_hb(1)
        for _ in range(20):
            evil.sendto(b"\xfd junk " * 3, ("127.0.0.1", port))
        evil.sendto(rover_hb(1), ("127.0.0.1", port))  # even a well-formed HEARTBEAT of the rover's sysid
        wait_for(lambda: link.counts["other_peer"] >= 21 or (expect_sysid is None and got.qsize() >= 21), 10.0,
                 "the attacker's datagrams handled")
        link.send(b"setpoint")
        rover.settimeout(0.5)
        evil.settimeout(0.5)
        heard = []
        for name, s in (("rover", rover), ("attacker", evil)):
            try:
                if s.recv(100) == b"setpoint":
                    heard.append(name)
            except socket.timeout:
                pass
        return heard, link, got
    finally:
        link.close()
        rover.close()
        evil.close()


def test_udpin_locked_to_the_rover_ignores_another_port_and_keeps_sending_to_the_rover():
    heard, link, got = _hijack(expect_sysid=1)
    assert heard == ["rover"]
    assert link.counts["other_peer"] == 21 and got.empty()  # nothing of the attacker's reached the codec


def test_unlocked_udpin_is_hijacked_by_junk_from_another_port():
    heard, _, _ = _hijack(expect_sysid=None)
    assert heard == ["attacker"]


def test_udpin_with_signing_locks_only_to_a_heartbeat_signed_with_the_key():
    link, port, got = _udpin(1, KEY)
    a = sock()
    try:
        a.sendto(rover_hb(1), ("127.0.0.1", port))  # unsigned
        a.sendto(rover_hb(1, key=bytes(range(60, 92))), ("127.0.0.1", port))  # wrong key
        a.sendto(rover_hb(2, key=KEY), ("127.0.0.1", port))  # another sysid
        wait_for(lambda: link.counts["no_peer_yet"] == 3, 10.0, "three refused datagrams")
        assert link.peer is None and got.empty() and "dropped 3" in link.state
        a.sendto(rover_hb(1, key=KEY), ("127.0.0.1", port))
        assert got.get(timeout=5.0) == rover_hb(1, key=KEY)
        assert link.peer == a.getsockname()
    finally:
        link.close()
        a.close()


def test_udp_out_binds_loopback_and_takes_only_its_peers_datagrams():
    peer, evil = sock(), sock()
    got: queue.Queue = queue.Queue()
    link = UdpLink(UdpOutUrl("127.0.0.1", peer.getsockname()[1]))
    try:
        assert link.sock.getsockname()[0] == "127.0.0.1"
        link.start(lambda data, rx: got.put(data))
        link.send(b"hello")
        _, addr = peer.recvfrom(100)
        evil.sendto(b"junk", addr)
        peer.sendto(b"reply", addr)
        assert got.get(timeout=5.0) == b"reply"
        wait_for(lambda: link.counts["other_peer"] == 1, 5.0, "the other port's datagram counted")
        assert got.empty()
    finally:
        link.close()
        peer.close()
        evil.close()


def test_heartbeat_check_needs_crc_sysid_and_signature():
    hb = rover_hb(4, key=KEY)
    assert has_heartbeat_of(hb, 4, KEY) and has_heartbeat_of(hb, 4) and not has_heartbeat_of(hb, 5, KEY)
    assert not has_heartbeat_of(rover_hb(4), 4, KEY)
    bad = bytearray(hb)
    bad[12] ^= 1
    assert not has_heartbeat_of(bytes(bad), 4, KEY) and not has_heartbeat_of(b"\xfd" * 40, 4)
    gcs = MavCodec(system_id=255, component_id=190)
    assert has_heartbeat_of(gcs.arm(target_system=4) + rover_hb(4), 4)  # any frame of the datagram
    from protocols.mavlink import fleet_v20 as _d

    v1 = bytes(_d.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3).pack(_d.MAVLink(None, 4, 1), force_mavlink1=True))
    assert v1[0] == 0xFE and has_heartbeat_of(v1, 4) and not has_heartbeat_of(v1, 4, KEY)


def test_bridge_passes_down_only_its_vehicles_frames_unchanged():
    sg = Signing(KEY, timestamp=5)
    gcs = MavCodec(system_id=255, component_id=190, signing=sg)
    mine = [gcs.setpoint(target_system=2, forward_m_s=1.0, yaw_rate_rad_s=0.0), gcs.do_set_mode(target_system=0, mode=4),
            gcs.gcs_heartbeat()]
    other = [gcs.arm(target_system=3), gcs.setpoint(target_system=1, forward_m_s=9.5, yaw_rate_rad_s=0.0)]
    frames, dropped = for_vehicle(b"".join([mine[0], other[0], mine[1], other[1], mine[2]]), 2)
    assert frames == mine and dropped == 2  # byte for byte: signatures intact
    assert [target_system_of(f) for f in mine + other] == [2, 0, None, 3, 1]


def test_bridge_carries_the_vehicles_signed_frames_up_byte_for_byte_even_cut_across_reads():
    rover = MavCodec(system_id=2, component_id=1, signing=Signing(KEY, timestamp=77))
    frames = [rover.rover_heartbeat(mode=P.RoverMode.GUIDED, armed=True),
              rover.global_position_int(time_boot_ms=5, lat_deg=47.0, lon_deg=8.0, alt_m=1.0, relative_alt_m=0.0,
                                        vn_m_s=0.1, ve_m_s=0.2, vd_m_s=0.0, heading_rad=1.0)]
    stranger = MavCodec(system_id=9, component_id=1).rover_heartbeat(mode=P.RoverMode.HOLD, armed=False)
    data = frames[0] + stranger + frames[1]
    split = FrameSplitter(stream=True)  # a TCP / serial vehicle: reads cut frames anywhere
    a, n_a = from_vehicle(split, data[:30], 2)
    b, n_b = from_vehicle(split, data[30:], 2)
    assert a + b == frames and n_a + n_b == 1
    gcs = MavCodec(system_id=255, component_id=190, datagrams=True, signing=Signing(KEY))
    assert len(gcs.feed(b"".join(a + b))) == 2  # still verify at the far end of Zenoh
