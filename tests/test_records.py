"""The receive side's whole-sample path (session 8): rover-host datagrams left in their samples
(protocols.records.Records, protocols.hostwire.demux_records) are the list ``demux`` makes (same slots,
records, order, counters, also for malformed, corrupted and foreign records), and the columnar walk
over them decodes the same events with the same counters as over the list (batch_walk.joined_of);
a Records whose starts are one byte off fails that check."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import hostwire
from protocols import records as rec
from protocols.codec import batch_walk as bw
from protocols.codec.batch import _slow_into
from protocols.records import Records
from tests.test_batch_walk import gcs_codecs, sim_sample

TABLE = hostwire.slot_table({1: 0, 2: 1, 3: 2})


def host_payloads(records, hosts: int, rng) -> list[bytes]:
    out = []
    for part in np.array_split(np.arange(len(records)), hosts):
        if len(part):
            p = hostwire.pack([records[k][0] for k in part], [records[k][1] or b"\0" for k in part])
            kind = int(rng.integers(0, 8))
            if kind == 0:  # changed on the way
                p = p[:5] + bytes([p[5] ^ 1]) + p[6:]
            elif kind == 1:  # not a sample
                p = b"\1" + p[1:]
            out.append(p)
    return out


def both(payloads):
    ca, cb = hostwire.new_counts(), hostwire.new_counts()
    la, da, lb, db = [], [], [], Records()
    for p in payloads:
        s, d = hostwire.demux(p, TABLE, ca)
        la += s
        da += d
        s, d = hostwire.demux_records(p, TABLE, cb)
        lb += s
        db += d
    return (la, da, ca), (lb, db, cb)


def walk_repr(links, datas):
    """The walk's events per sample (as ``batch_walk.feed_many`` puts them back) and the codecs' counters."""
    codecs = gcs_codecs()
    out, block, slow = bw.walk(codecs, links, datas)
    out = [list(evs) for evs in out]
    if slow is not None:
        _slow_into(out, slow, block)
    elif block is not None:
        for k, ev in zip(block.order.tolist(), block.events()):
            out[k] = [ev, *out[k]]
    return [[repr(e) for e in evs] for evs in out], [c.counters for c in codecs]


def check(payloads) -> None:
    (la, da, ca), (lb, db, cb) = both(payloads)
    assert la == lb and ca == cb and db == da and list(db) == da and len(db) == len(da)
    assert all(db[k] == da[k] for k in range(-len(da), len(da)))
    joined, starts, lens = rec.joined_of(db)
    assert [joined[a: a + m] for a, m in zip(starts.tolist(), lens.tolist())] == da
    if la:
        assert walk_repr(lb, db) == walk_repr(la, da)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(records=st.lists(st.tuples(st.sampled_from([1, 2, 3, 4]), sim_sample()), min_size=1, max_size=50),
       hosts=st.integers(1, 4), seed=st.integers(0, 2**32 - 1))
def test_records_in_their_samples_are_the_demuxed_list(records, hosts, seed):
    check(host_payloads(records, hosts, np.random.default_rng(seed)))


def test_records_take_lists_too_and_index_like_one():
    r = Records()
    r += [b"ab", b"", b"cde"]
    r.extend(Records.in_buffer(b"xxhello", np.array([2, 0]), np.array([5, 2])))
    want = [b"ab", b"", b"cde", b"hello", b"xx"]
    assert r == want and r[-1] == b"xx" and r[1:4] == want[1:4] and len(r) == 5
    assert rec.joined_of(r)[0] == b"abcdexxhello" and rec.joined_of(r)[1].tolist() == [0, 2, 2, 7, 5]
    with pytest.raises(IndexError):
        r[5]


def test_the_check_fails_against_records_one_byte_off(monkeypatch):
    from tests.test_batch_walk import steady

    links, datas = steady()
    payloads = [hostwire.pack([link + 1 for link in links], datas)]
    check(payloads)
    real = Records.joined

    def off(self):
        joined, starts, lens = real(self)
        return joined, starts + 1, lens

    monkeypatch.setattr(Records, "joined", off)
    with pytest.raises(AssertionError):
        check(payloads)
