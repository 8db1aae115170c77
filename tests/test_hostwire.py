"""Rover-host links (protocols.hostwire, fleetbase.zenoh_fleet): one Zenoh sample per host and
tick carries what the rovers' own keys would have carried. The same traffic through per-rover
keys and through host samples gives the same fleet state, counters and sends at the GCS
(Station.feed_batch, the columns path) and the same state, counters and receipts at the sim
(sim.rover_batch.receive_many); records for rovers that are not on the host are dropped and
counted, never delivered; the fencing token applies to a host sample as a whole. The Zenoh
side runs on an in-memory bus (the real receiver / sender / vehicle classes, a fake session)."""

from __future__ import annotations

import zlib

import re
from collections import deque

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fleetbase import fence
from fleetbase.links import ZenohRoverLink
from fleetbase.urls import UrlError, ZenohUrl, parse_url
from fleetbase.zenoh_fleet import HostVehicles, ZenohVehicles, ground_wiring
from protocols import hostwire, keys
from sim.rover_batch import receive_many
from tests import test_sim_rover_batch as simb
from tests import test_station_columns as stc

FLEET = "hw"


# ------------------------------------------------------------------ an in-memory Zenoh bus


class _Bytes:
    def __init__(self, b: bytes) -> None:
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


class _Sample:
    def __init__(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        self.key_expr, self.payload = key, _Bytes(payload)
        self.attachment = None if attachment is None else _Bytes(attachment)


class _Decl:
    def undeclare(self) -> None:
        pass


class Bus:
    """Key expressions with ``*`` chunks; every put goes to every matching FIFO subscriber."""

    def __init__(self) -> None:
        self.subs: list = []
        self.puts: list[tuple[str, bytes]] = []

    def session(self) -> "Session":
        return Session(self)


class _Sub(_Decl):
    def __init__(self, expr: str) -> None:
        self.re = re.compile("^" + re.escape(expr).replace(r"\*", "[^/]+") + "$")
        self.q: deque = deque()

    def try_recv(self):
        return self.q.popleft() if self.q else None


class _Pub(_Decl):
    def __init__(self, bus: Bus, key: str) -> None:
        self.bus, self.key = bus, key

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        self.bus.puts.append((self.key, payload))
        for s in self.bus.subs:
            if s.re.match(self.key):
                s.q.append(_Sample(self.key, payload, attachment))


class Session:
    def __init__(self, bus: Bus) -> None:
        self.bus = bus

    def declare_subscriber(self, expr, handler=None, **_):
        sub = _Sub(expr)
        self.bus.subs.append(sub)
        return sub

    def declare_publisher(self, key, **_):
        return _Pub(self.bus, key)

    def liveliness(self):
        return self

    def declare_token(self, key):
        return _Decl()


def put(bus: Bus, key: str, payload: bytes, attachment: bytes | None = None) -> None:
    _Pub(bus, key).put(payload, attachment)


# ------------------------------------------------------------------ the wire format


def test_pack_unpack_and_what_demux_refuses():
    p = hostwire.pack([3, 5, 3], [b"abc", b"", b"xyz12"])
    ids, datas = hostwire.unpack(p)
    assert ids.tolist() == [3, 5, 3] and datas == [b"abc", b"", b"xyz12"]
    c = hostwire.new_counts()
    table = hostwire.slot_table({3: 7})
    assert hostwire.demux(p, table, c) == ([7, 7], [b"abc", b"xyz12"])
    assert c == {"samples": 1, "records": 2, "malformed": 0, "corrupted": 0, "foreign_rover": 1}

    def sealed(body: bytes) -> bytes:  # a structurally bad sample with a right CRC-32
        return body + zlib.crc32(body).to_bytes(4, "little")

    for junk in (b"", b"\x02", b"\x01" + p[1:], sealed(p[:-5]), sealed(bytes([2, 1, 0, 0, 0, 0])),
                 sealed(b"\x02\x00\x00"), sealed(p[:-4] + b"x")):
        with pytest.raises(ValueError, match="host-frames/2"):
            hostwire.unpack(junk)
        assert hostwire.demux(junk, table, c) == ([], [])
    assert c["malformed"] == 7 and c["corrupted"] == 0 and c["samples"] == 1
    # changed on the way: cut, grown, a flipped byte, and the session-4 signature (the table of one sample
    # over the body of another of the same size: every record whole, on the wrong rover) -> corrupted
    a = hostwire.pack([1, 2, 3], [b"\xfd" + bytes([1]) * 9, b"\xfd" + bytes([2]) * 29, b"\xfd" + bytes([3]) * 9])
    b = hostwire.pack([1, 2, 3], [b"\xfd" + bytes([1]) * 29, b"\xfd" + bytes([2]) * 9, b"\xfd" + bytes([3]) * 9])
    mixed = a[:12] + b[12:]
    for junk in (p[:-1], p + b"x", p[:9] + bytes([p[9] ^ 1]) + p[10:], mixed):
        with pytest.raises(hostwire.CorruptSample, match="CRC-32"):
            hostwire.unpack(junk)
        assert hostwire.demux(junk, table, c) == ([], [])
    assert c["corrupted"] == 4 and c["malformed"] == 7
    for bad in (([0], [b"a"]), ([1, 2], [b"a"]), ([], []), ([1], [bytes(70000)])):
        with pytest.raises(ValueError):
            hostwire.pack(*bad)


def test_keys_urls_and_config():
    from gcs.io.config import ConfigError, config_from_dict

    assert keys.host_up("f", "h-1") == "fleet/f/host/h-1/mavlink/up"
    assert keys.host_down("f", "h") == "fleet/f/host/h/mavlink/down"
    assert keys.all_host_up("f") == "fleet/f/host/*/mavlink/up"
    for bad in ("", "a/b", "*", "a b", "x" * 65):
        with pytest.raises(ValueError, match="invalid host name"):
            keys.host_up("f", bad)
    assert parse_url("zenoh://f/3?host=h") == ZenohUrl("f", 3, "h")
    assert str(ZenohUrl("f", 3, "h")) == "zenoh://f/3?host=h" and str(ZenohUrl("f", 3)) == "zenoh://f/3"
    for bad in ("zenoh://f/3?host=", "zenoh://f/3?host=a/b", "zenoh://f/3?hosts=a", "zenoh://f/3?host=a&host=b"):
        with pytest.raises(UrlError, match="connection URL"):
            parse_url(bad)
    data = {"fleet": {"name": FLEET, "scenario": str(stc.ROOT / "deploy/scenarios/paper.toml")},
            "zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:7447"]}, "security": {"insecure": True},
            "rover_range": [{"fleet": FLEET, "count": 3, "role_prefix": "r", "host": "h1"}]}
    cfg = config_from_dict(data, stc.ROOT / "x.toml")
    assert [str(r.url) for r in cfg.rovers] == [f"zenoh://{FLEET}/{s}?host=h1" for s in (1, 2, 3)]
    data["rover_range"][0]["host"] = "h/1"
    with pytest.raises(ConfigError, match=r"x\.toml: key 'rover_range\[0\]\.host': invalid host name") as e:
        config_from_dict(data, stc.ROOT / "x.toml")
    assert e.value.exit_code == 2


# ------------------------------------------------------------------ GCS side: same traffic, same station


def _ground(bus: Bus, hosted: bool):
    """The GCS's receivers for rovers 1, 2 (host "ha") and 3 (host "hb"), or their own keys."""
    urls = [ZenohUrl(FLEET, s, ("ha" if s < 3 else "hb") if hosted else None) for s in (1, 2, 3)]
    receivers, senders = ground_wiring(bus.session(), [(i, u, u.sysid) for i, u in enumerate(urls)])
    return receivers[0], senders, urls


def _host_samples(batch, cut: int, foreign: int) -> list[tuple[str, list[tuple[int, bytes]]]]:
    """The batch's samples as the hosts' samples (host, records): each host's records in arrival
    order, a host's sample closed every ``cut`` records; ``foreign`` extra records for another
    host's rover (and one for a sysid nobody has) that the GCS must drop."""
    out, pend = [], {"ha": [], "hb": []}
    for k, (link, data, _) in enumerate(batch):
        h = "ha" if link < 2 else "hb"
        pend[h].append((link + 1, data))
        if k < foreign:
            pend[h].append((3 if h == "ha" else 1, data))  # the other host's rover: counted, dropped
            pend[h].append((9, data))
        if len(pend[h]) >= cut:
            out.append((h, pend[h]))
            pend[h] = []
    return out + [(h, r) for h, r in pend.items() if r]


def _on(host: str, sysid: int) -> bool:
    return (host == "ha") == (sysid < 3) and sysid != 9


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batches=st.lists(st.lists(stc.sample(), min_size=16, max_size=40), min_size=1, max_size=3),
       cut=st.integers(1, 50), foreign=st.integers(0, 3))
def test_gcs_host_samples_match_per_rover_keys(batches, cut, foreign):
    """The per-rover reference gets the same datagrams in the order the host samples bring them
    (a host sample's records arrive together)."""
    own_bus, host_bus = Bus(), Bus()
    own_rx, _, _ = _ground(own_bus, False)
    host_rx, _, _ = _ground(host_bus, True)
    one, host = stc.station(), stc.station()
    dropped = 0
    for k, batch in enumerate(batches):
        for h, records in _host_samples(batch, cut, foreign):
            put(host_bus, keys.host_up(FLEET, h), hostwire.pack(*zip(*records)))
            for sysid, data in records:
                if _on(h, sysid):
                    put(own_bus, keys.mavlink_up(FLEET, sysid), data)
                else:
                    dropped += 1
        for rx, s in ((own_rx, one), (host_rx, host)):
            links, datas = rx.take(4096)
            s.feed_batch(links, datas, 1.0 + k)
        assert stc.state(host, host.flush()) == stc.state(one, one.flush())
    assert sum(c["foreign_rover"] for c in host_rx.counts.values()) == dropped


def test_a_record_routed_to_the_wrong_rover_changes_the_station():
    """The comparison above sees a misrouted frame: the same positions with rovers 1 and 2 swapped."""
    batch = [(k % 2, _position(k % 2 + 1, 5.0 * k), 0.0) for k in range(16)]
    one, swapped = stc.station(), stc.station()
    one.feed_batch([b[0] for b in batch], [b[1] for b in batch], 1.0)
    swapped.feed_batch([1 - b[0] for b in batch], [b[1] for b in batch], 1.0)
    assert stc.state(swapped, swapped.flush()) != stc.state(one, one.flush())


def _position(sysid: int, x: float) -> bytes:
    from protocols import profile as P
    from protocols.codec import MavCodec

    lat, lon, _ = stc.FRAME.world_to_global(x, 0.0, 0.0)
    return MavCodec(system_id=sysid, component_id=P.AUTOPILOT_COMPONENT_ID).global_position_int(
        time_boot_ms=1000, lat_deg=float(lat), lon_deg=float(lon), alt_m=0.0, relative_alt_m=0.0, vn_m_s=0.0,
        ve_m_s=0.0, vd_m_s=0.0, heading_rad=0.1)


def test_gcs_sends_one_sample_per_host_with_the_per_rover_bytes():
    """ZenohRoverLink?host=H buffers into H's sender; one flush, one put per host, the records the
    rovers' own down keys would have carried (in order, the fencing token attached)."""
    own_bus, host_bus = Bus(), Bus()
    _, _, own_urls = _ground(own_bus, False)
    _, senders, host_urls = _ground(host_bus, True)
    own = [ZenohRoverLink(u, own_bus.session()) for u in own_urls]
    hosted = [ZenohRoverLink(u, host_bus.session()) for u in host_urls]
    for i, link in enumerate(hosted):
        link.host_out = senders[i]
    for link in own + hosted:
        link.start(None)
        link.attachment = fence.encode_token(5, "gcs-a")
    sends = [(0, b"a1"), (2, b"c1"), (0, b"a2"), (1, b"b1")]
    for i, data in sends:
        own[i].send(data)
        hosted[i].send(data)
    assert host_bus.puts == []  # nothing until the flush
    for s in {id(s): s for s in senders.values()}.values():
        s.flush()
    by_host = {k: hostwire.unpack(p) for k, p in host_bus.puts}
    assert len(host_bus.puts) == 2
    ids, datas = by_host[keys.host_down(FLEET, "ha")]
    assert list(zip(ids.tolist(), datas)) == [(1, b"a1"), (1, b"a2"), (2, b"b1")]
    per_rover = [(keys.parse_rover_key(k).sysid, p) for k, p in own_bus.puts]
    assert [(s, d) for s, d in per_rover if s < 3] == list(zip(ids.tolist(), datas))
    assert by_host[keys.host_down(FLEET, "hb")][1] == [b"c1"]


# ------------------------------------------------------------------ sim side: same traffic, same rovers


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batches=st.lists(st.lists(simb.sample(), max_size=12), min_size=1, max_size=3), signing=st.booleans(),
       foreign=st.integers(0, 2))
def test_sim_host_samples_match_per_rover_keys(batches, signing, foreign):
    own_bus, host_bus = Bus(), Bus()
    own_v = ZenohVehicles(own_bus.session(), FLEET, simb.SYSIDS)
    host_v = HostVehicles(host_bus.session(), FLEET, "ha", simb.SYSIDS)
    one, many = simb.fleet(signing), simb.fleet(signing)
    now_s = 0.0
    for batch in batches:
        now_s += 1.0
        vias, datas = simb.build(batch, signing)
        for via, data in zip(vias, datas):
            put(own_bus, keys.mavlink_down(FLEET, via), data)
        if datas:
            # first, records for rover 7 (another host's): counted, dropped
            put(host_bus, keys.host_down(FLEET, "ha"), hostwire.pack([7] * foreign + vias, [datas[0]] * foreign + datas))
        v1, d1 = own_v.take(4096)
        v2, d2 = host_v.take(4096)
        assert (v2, d2) == (v1, d1)
        out_one = receive_many(one, v1, d1, now_s, min_batch=1)
        out_many = receive_many(many, v2, d2, now_s, min_batch=1)
        assert simb.state(many, out_many) == simb.state(one, out_one)
    assert host_v.counts["foreign_rover"] == foreign * sum(1 for b in batches if b)


def test_sim_sends_one_sample_and_the_fence_takes_or_drops_a_host_sample_whole():
    bus = Bus()
    rx, _, _ = _ground(bus, True)
    v = HostVehicles(bus.session(), FLEET, "ha", (1, 2))
    v.send_many([1, 2, 1], [b"p1", b"p2", b"q1"])
    assert len(bus.puts) == 1 and rx.take(10) == ([0, 1, 0], [b"p1", b"p2", b"q1"])
    down = keys.host_down(FLEET, "ha")
    put(bus, down, hostwire.pack([1, 2], [b"x", b"y"]), fence.encode_token(9, "b"))
    put(bus, down, hostwire.pack([1, 2], [b"old1", b"old2"]), fence.encode_token(8, "a"))  # a stale GCS
    put(bus, down, hostwire.pack([2], [b"z"]))  # no token once one was seen
    assert v.take(10) == ([1, 2], [b"x", b"y"])
    assert v.fence.counts["stale_epoch"] == 1 and v.fence.counts["no_epoch"] == 1
    np.testing.assert_equal(v.counts["samples"], 1)
