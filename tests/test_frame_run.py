"""The send side's whole-buffer path (session 8): the tick's setpoint frames as one FrameRun
(protocols.codec.frame_run), a rover host's sample built from its run of that buffer
(protocols.hostwire.pack_parts, fleetbase.zenoh_fleet.ZenohHostSender): the same bytes on the wire as
the frames listed, added and packed one by one; a run that hands out the wrong part of its buffer fails.
And the columnar walk's row gather (protocols.codec.row_gather): the same rows as the fancy index, and
a gather one byte off or a payload-length table one short fails the steady-inbox check."""

from __future__ import annotations

import numpy as np
import pytest

from fleetbase.links import ZenohRoverLink
from fleetbase.urls import ZenohUrl
from fleetbase.zenoh_fleet import ZenohHostSender
from gcs.io.send_batch import LinkSender
from protocols import hostwire
from protocols.codec import batch_walk as bw
from protocols.codec.frame_run import FrameRun
from protocols.codec.row_gather import rows_at


def frames_of(rng, n: int, size: int) -> tuple[bytes, list[bytes]]:
    buf = rng.bytes(n * size)
    return buf, [buf[k: k + size] for k in range(0, n * size, size)]


@pytest.mark.parametrize("seed", range(6))
def test_a_run_is_the_list_of_its_frames(seed):
    rng = np.random.default_rng(seed)
    n, size = int(rng.integers(0, 40)), int(rng.integers(1, 50))
    buf, ref = frames_of(rng, n, size)
    run = FrameRun(buf, size)
    assert len(run) == n and list(run) == ref and run == ref and ref == run and run.joined() == b"".join(ref)
    for k in range(-n, n):
        assert run[k] == ref[k]
    with pytest.raises(IndexError):
        run[n]
    for _ in range(20):
        a, b = sorted(rng.integers(-n - 2, n + 3, 2).tolist())
        step = int(rng.choice([1, 1, 2, -1]))
        assert list(run[a:b:step]) == ref[a:b:step] and run[a:b].joined() == b"".join(ref[a:b])
    assert FrameRun(buf, size)[1:] == ref[1:] and (n < 2 or run[1:] != ref[:-1])


class FakePub:
    def __init__(self) -> None:
        self.puts: list[tuple[bytes, bytes | None]] = []

    def put(self, payload, attachment=None) -> None:
        self.puts.append((payload, attachment))

    def undeclare(self) -> None:
        pass


class FakeSession:
    def __init__(self) -> None:
        self.pubs: dict[str, FakePub] = {}

    def declare_publisher(self, key, congestion_control=None):
        return self.pubs.setdefault(key, FakePub())


def host_samples(seed: int):
    """Per host: the payloads of two flushes of the tick's frames (a FrameRun, as the station hands them
    out, through LinkSender) with a command added link by link in between; and the reference: the same
    records packed from lists."""
    rng = np.random.default_rng(seed)
    n, size, n_hosts = int(rng.integers(16, 90)), 37, int(rng.integers(1, 4))
    session = FakeSession()
    senders = [ZenohHostSender(session, "f", f"h{k}") for k in range(n_hosts)]
    links = []
    host = [i * n_hosts // n for i in range(n)]  # each host's rovers one run of the links, as bench/fleet_scale's
    for i in range(n):
        link = ZenohRoverLink(ZenohUrl("f", i % 250 + 1, f"h{host[i]}"), None)
        link.host_out = senders[host[i]]
        links.append(link)
    sender = LinkSender(links)
    ref: list[list[tuple[int, bytes]]] = [[] for _ in range(n_hosts)]
    for tick in range(2):
        idx = sorted(rng.choice(n, size=int(rng.integers(MIN := 16, n + 1)), replace=False).tolist())
        buf, frames = frames_of(rng, len(idx), size)
        if tick:  # a command before the tick's setpoints, link by link
            cmd = rng.bytes(int(rng.integers(1, 60)))
            links[idx[0]].send(cmd)
            ref[host[idx[0]]].append((links[idx[0]].url.sysid, cmd))
        sender.send(idx, FrameRun(buf, size))
        for i, f in zip(idx, frames):
            ref[host[i]].append((links[i].url.sysid, f))
        for s in senders:
            s.flush()
        assert MIN <= len(idx)
    got = [[p for p, _ in session.pubs[s.key].puts] for s in senders]
    return got, ref


def check_host_samples(seed: int) -> None:
    got, ref = host_samples(seed)
    for payloads, records in zip(got, ref):
        taken = [r for p in payloads for r in zip(*hostwire.demux(p, hostwire.slot_table({s: s for s in range(1, 256)}),
                                                                  hostwire.new_counts()))]
        assert taken == records
        assert b"".join(payloads) == b"".join(hostwire.pack(*zip(*part)) for part in _flushes(payloads, records))


def _flushes(payloads, records):
    """The reference records cut as the flushes cut them (each payload's record count)."""
    at, out = 0, []
    for p in payloads:
        n = p[1] | p[2] << 8
        out.append(records[at: at + n])
        at += n
    return out


@pytest.mark.parametrize("seed", range(8))
def test_host_samples_from_runs_are_the_samples_from_lists(seed):
    check_host_samples(seed)


def test_pack_parts_is_pack_of_the_records_in_order():
    rng = np.random.default_rng(7)
    parts, flat = [], []
    for k in range(6):
        buf, frames = frames_of(rng, int(rng.integers(1, 9)), int(rng.integers(1, 40)))
        part = FrameRun(buf, len(frames[0]))[1:] if k % 2 else frames
        parts.append(part)
        flat += list(part)
    sysids = rng.integers(1, 256, len(flat)).tolist()
    assert hostwire.pack_parts(sysids, parts) == hostwire.pack(sysids, flat)
    with pytest.raises(ValueError):
        hostwire.pack_parts(sysids[:-1], parts)


def test_the_check_fails_against_a_run_that_hands_out_its_whole_buffer(monkeypatch):
    """A FrameRun whose ``joined`` ignores its slice (every host would get the whole tick's buffer)."""
    assert len(host_samples(4)[0]) > 1  # (two or more hosts: each takes a slice of the run)
    check_host_samples(4)
    monkeypatch.setattr(FrameRun, "joined", lambda self: self.buf)
    with pytest.raises(AssertionError):
        check_host_samples(4)


@pytest.mark.parametrize("seed", range(6))
def test_rows_at_is_the_fancy_index(seed):
    rng = np.random.default_rng(seed)
    size = int(rng.integers(1, 400))
    buf = np.frombuffer(rng.bytes(size), dtype=np.uint8)
    for base in (buf, np.arange(2 * size, dtype=np.uint8)[::2]):  # (a strided buffer too)
        for width in (1, 10, int(rng.integers(1, size + 1))):
            starts = rng.integers(0, base.size - width + 1, int(rng.integers(0, 50)))
            assert np.array_equal(rows_at(base, starts, width), base[starts[:, None] + np.arange(width)])
            with pytest.raises(IndexError):
                rows_at(base, np.array([base.size - width + 1]), width)


def test_the_steady_check_fails_against_a_gather_one_byte_off(monkeypatch):
    from tests.test_batch_walk import test_a_steady_inbox_is_walked_without_the_codecs as steady_check

    steady_check()
    monkeypatch.setattr(bw, "rows_at", lambda buf, starts, width, win=None: rows_at(buf, starts - 1, width))
    with pytest.raises((AssertionError, TypeError)):  # (the codecs' feed, set to None there, is reached)
        steady_check()


def test_the_steady_check_fails_against_a_length_table_one_short(monkeypatch):
    """The walk's table of payload lengths each kind takes (batch_walk._LEN_OK): without the full length,
    untruncated frames go to the codecs."""
    from tests.test_batch_walk import test_a_steady_inbox_is_walked_without_the_codecs as steady_check

    short = bw._LEN_OK.copy()
    for k in range(len(bw._MIDS)):
        short[k + 1, bw._SIZES[k]] = False
    monkeypatch.setattr(bw, "_LEN_OK", short)
    with pytest.raises((AssertionError, TypeError)):
        steady_check()
