"""The shell's grouped sends (gcs.io.send_batch.LinkSender, Outgoing.chunks): the rover hosts'
samples carry the same records in the same order as sending link by link, the other links get
the same datagrams; a station's chunks are its frames joined, in the same order."""

from __future__ import annotations

import numpy as np
import pytest

from fleetbase.links import ZenohRoverLink
from fleetbase.urls import ZenohUrl
from gcs.fleet.core import Send, TickOutput
from gcs.fleet.bringup import Action
from gcs.io.send_batch import MIN_GROUPED, LinkSender
from gcs.station import Outgoing
from tests.test_station_columns import station


class FakeHost:
    """A ZenohHostSender without a session: what was added, and the attachment at each flush."""

    def __init__(self) -> None:
        self.records: list[tuple[int, bytes]] = []
        self.attachment = None

    def add(self, sysid, data) -> None:
        self.records.append((sysid, data))

    def add_many(self, sysids, datas) -> None:
        self.records.extend(zip(sysids, datas))


class PlainLink:
    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send(self, data) -> None:
        self.sent.append(data)


def fleet(n_hosts: int, n_rovers: int, rng):
    hosts = [FakeHost() for _ in range(n_hosts)]
    links = []
    for i in range(n_rovers):
        k = int(rng.integers(-1, n_hosts))  # -1: a link of another kind
        if k < 0:
            links.append(PlainLink())
            continue
        link = ZenohRoverLink(ZenohUrl("f", i + 1, f"h{k}"), None)
        link.host_out = hosts[k]
        link.attachment = b"token-%d" % k
        links.append(link)
    return hosts, links


def observed(hosts, links):
    return [h.records for h in hosts], [getattr(link, "sent", None) for link in links], \
        [h.attachment for h in hosts]


@pytest.mark.parametrize("seed", range(12))
def test_grouped_sends_equal_link_by_link(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 120))
    chunks = []
    for _ in range(int(rng.integers(1, 6))):
        m = int(rng.integers(1, 2 * n + MIN_GROUPED))
        idx = rng.integers(0, n, m).tolist() if rng.integers(0, 2) else rng.permutation(n).tolist()
        chunks.append((idx, [rng.bytes(int(rng.integers(1, 40))) for _ in idx]))
    nh = int(rng.integers(1, 5))
    ref_hosts, ref_links = fleet(nh, n, np.random.default_rng(seed + 100))
    for idx, datas in chunks:
        for i, d in zip(idx, datas):
            ref_links[i].send(d)
    hosts, links = fleet(nh, n, np.random.default_rng(seed + 100))
    sender = LinkSender(links)
    for idx, datas in chunks:
        sender.send(idx, datas)
    assert observed(hosts, links) == observed(ref_hosts, ref_links)


def test_a_big_chunk_goes_to_each_host_in_one_call():
    hosts, links = fleet(3, 300, np.random.default_rng(1))
    sender = LinkSender(links)
    sender.send(list(range(300)), [bytes([i % 256]) for i in range(300)])
    assert sender.grouped == 3
    assert sum(len(h.records) for h in hosts) + sum(len(link.sent) for link in links if hasattr(link, "sent")) == 300


def test_station_chunks_are_its_frames_joined_in_order():
    """A tick's Outgoing (one representation: its chunks; iterating is derived from them) carries the
    frames the codecs give one by one (gcs.fleet.wire.iter_setpoints, then each link's heartbeat)."""
    from gcs.fleet.wire import iter_setpoints

    a, b = station(), station()
    for s in (a, b):
        for k, c in enumerate(s.codecs):
            c._packer.seq = 250 + k  # the sequence numbers wrap inside the tick
    mask = np.array([True, False, True])
    out = TickOutput((), mask, np.array([0.5, 0.0, -1.2]), np.array([0.1, 0.0, -0.3]), False)
    sends = [Send(1, Action.HOLD)]
    reference = [(i, [b"".join(f)]) for i, f in a._encode(sends)]
    reference += [(i, [f]) for i, f in iter_setpoints(a.codecs, a.sysids, out, 1234, a.signing)]
    reference += [(i, [c.gcs_heartbeat()]) for i, c in enumerate(a.codecs)]

    def tick(s):
        return Outgoing(s._encode(sends), out, False, 1234, lambda o: s._lazy_chunks(out, o.stamp_ms, True))

    chunks = list(tick(b).chunks())
    flat = [(i, [d]) for idx, datas in chunks for i, d in zip(idx, datas)]
    assert flat == reference
    assert [len(idx) for idx, _ in chunks] == [1, 2, 3]  # the HOLD, the two setpoints, three heartbeats
    assert [c.counters for c in a.codecs] == [c.counters for c in b.codecs]
    c = station()
    for k, codec in enumerate(c.codecs):
        codec._packer.seq = 250 + k
    assert [(i, [b"".join(f)]) for i, f in tick(c)] == reference  # iterating: the same frames, link by link


@pytest.mark.parametrize("seed", range(6))
def test_the_same_links_again_are_sent_as_link_by_link(seed):
    """A tick's chunk is nearly always the same links as the last tick's (LinkSender keeps its plan):
    the same links, the same list object or an equal one, new data each time, mixed with other chunks."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(MIN_GROUPED, 120))
    same = rng.permutation(n).tolist() if seed % 2 else list(range(n))
    other = rng.integers(0, n, n + MIN_GROUPED).tolist()
    chunks = []
    for k in range(6):
        idx = other if k == 3 else (same if k % 2 else list(same))
        chunks.append((idx, [rng.bytes(int(rng.integers(1, 40))) for _ in idx]))
    nh = int(rng.integers(1, 5))
    ref_hosts, ref_links = fleet(nh, n, np.random.default_rng(seed + 200))
    for idx, datas in chunks:
        for i, d in zip(idx, datas):
            ref_links[i].send(d)
    hosts, links = fleet(nh, n, np.random.default_rng(seed + 200))
    sender = LinkSender(links)
    for idx, datas in chunks:
        sender.send(idx, datas)
    assert observed(hosts, links) == observed(ref_hosts, ref_links)
