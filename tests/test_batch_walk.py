"""The columnar walk over a whole inbox (protocols.codec.batch_walk): decoded events, their order and
every codec counter identical to feeding each codec one sample at a time, and the events identical
to pymavlink's parser (fast path off), on arbitrary inboxes: the sims' samples (HEARTBEAT, position,
slow streams, truncated payloads), pymavlink-packed frames of any type with random field values
(positions out of range, NaN attitudes, COMMAND_LONG, PARAM_REQUEST_LIST), signed frames on a plain
link, flipped bytes, cut frames, junk, two positions in one sample, records carried in host-frames/1
samples for rovers on and off the host. A walk that skips the decoder's range check fails."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import hostwire
from protocols import profile as P
from protocols.codec import MavCodec, Signing
from protocols.codec import batch_walk as bw
from tests.test_protocols_codec_fast import frame, junk

LINKS = 3
KEY = bytes(range(32))


def gcs_codecs(fast: bool = True, signed: bool = False) -> list[MavCodec]:
    sg = Signing(KEY, timestamp=20) if signed else None  # one Signing shared by the links, as a Station's
    return [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=True,
                     accept_targets={1, 2, 255}, fast_path=fast, signing=sg, signing_space=i) for i in range(LINKS)]


@st.composite
def sim_sample(draw, signed: bool = False):
    """What a sim puts in one rover's record: [HEARTBEAT] GLOBAL_POSITION_INT [slow streams], maybe damaged;
    ``signed``: mostly signed, with the fleet's key (timestamps at random: some old, some replayed) or another."""
    sysid = draw(st.sampled_from([1, 2, 3, 9]))
    sg = None
    if signed and draw(st.integers(0, 5)):
        sg = Signing(KEY if draw(st.integers(0, 7)) else bytes(range(1, 33)), timestamp=draw(st.integers(1, 40)))
    r = MavCodec(system_id=sysid, component_id=P.AUTOPILOT_COMPONENT_ID, signing=sg)
    r._packer.seq = draw(st.integers(0, 255))
    data = r.rover_heartbeat(mode=int(P.RoverMode.GUIDED), armed=draw(st.booleans())) if draw(st.booleans()) else b""
    for _ in range(draw(st.integers(0, 2))):  # (a second position: the codec's)
        data += r.global_position_int(time_boot_ms=draw(st.integers(0, 2**32 - 1)), lat_deg=draw(st.floats(-90, 90)),
                                      lon_deg=draw(st.floats(-180, 180)), alt_m=0.0, relative_alt_m=0.0,
                                      vn_m_s=draw(st.floats(-5, 5)), ve_m_s=0.0, vd_m_s=0.0,
                                      heading_rad=draw(st.one_of(st.none(), st.floats(0, 6.28))))
    for _ in range(draw(st.integers(0, 4))):
        k = draw(st.integers(0, 3))
        if k == 0:
            data += r.attitude(time_boot_ms=5, roll_rad=0.0, pitch_rad=0.0, yaw_rad=draw(st.floats(-3, 3)),
                               roll_rate_rad_s=0.0, pitch_rate_rad_s=0.0, yaw_rate_rad_s=draw(st.sampled_from([0.0, 0.1])))
        elif k == 1:
            data += r.local_position_ned(time_boot_ms=5, north_m=draw(st.floats(-9, 9)), east_m=1.0, down_m=0.0,
                                         vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0)
        elif k == 2:
            data += r.sys_status(voltage_v=draw(st.sampled_from([None, 12.6])), battery_remaining_pct=draw(
                st.sampled_from([None, 0, 55])))
        else:
            data += r.statustext(severity=6, text="hi")
    damage = draw(st.integers(0, 9))
    if damage == 0 and data:
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif damage == 1 and data:
        k = draw(st.integers(0, len(data) - 1))
        data = data[:k] + bytes([data[k] ^ draw(st.integers(1, 255))]) + data[k + 1:]
    elif damage == 2:
        data += draw(junk)
    return data


any_sample = st.one_of(sim_sample(), sim_sample(), st.lists(st.one_of(frame(), frame(), junk), max_size=5).map(b"".join))
inboxes = st.lists(st.tuples(st.integers(0, LINKS - 1), any_sample), min_size=bw.WALK_MIN, max_size=60)


def per_sample(codecs, links, datas):
    return [[repr(e) for e in codecs[k].feed(d)] for k, d in zip(links, datas)]


def walked(codecs, links, datas):
    return [[repr(e) for e in evs] for evs in bw.feed_many(codecs, links, datas)]


def check(links, datas):
    a, b, py = gcs_codecs(), gcs_codecs(), gcs_codecs(fast=False)
    assert walked(a, links, datas) == per_sample(b, links, datas) == per_sample(py, links, datas)
    assert [c.counters for c in a] == [c.counters for c in b]
    assert [c.ignored_types for c in a] == [c.ignored_types for c in b]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(inbox=inboxes)
def test_the_walk_matches_the_codecs_one_by_one_and_pymavlink(inbox):
    check([k for k, _ in inbox], [d for _, d in inbox])


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(records=st.lists(st.tuples(st.sampled_from([1, 2, 3, 4]), sim_sample()), min_size=bw.WALK_MIN, max_size=50),
       hosts=st.integers(1, 3))
def test_host_samples_walked_match_the_records_one_by_one(records, hosts):
    """host-frames/1 samples (sysid 4 is not on the host: dropped, counted) demultiplexed, then walked."""
    table = hostwire.slot_table({1: 0, 2: 1, 3: 2})
    counts = hostwire.new_counts()
    links: list[int] = []
    datas: list[bytes] = []
    for part in np.array_split(np.arange(len(records)), hosts):
        s, d = hostwire.demux(hostwire.pack([records[k][0] for k in part], [records[k][1] or b"\0" for k in part]),
                              table, counts)
        links += s
        datas += d
    assert counts["foreign_rover"] == sum(r[0] == 4 for r in records)
    if len(datas) >= bw.WALK_MIN:
        check(links, datas)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(inbox=st.lists(st.tuples(st.integers(0, LINKS - 1), st.one_of(sim_sample(True), sim_sample(True), any_sample)),
                      min_size=bw.WALK_MIN, max_size=50))
def test_the_signed_walk_matches_the_codecs_one_by_one(inbox):
    """Signing on (one Signing for all links): signatures checked in arrival order, between the samples'
    own feeds; bad signatures, other keys, old and replayed timestamps, unsigned frames refused alike."""
    links, datas = [k for k, _ in inbox], [d for _, d in inbox]
    a, b = gcs_codecs(signed=True), gcs_codecs(signed=True)
    got = [[repr(e) for e in evs] for evs in bw.feed_many(a, links, datas, signed=True)]
    assert got == per_sample(b, links, datas)
    assert [c.counters for c in a] == [c.counters for c in b]
    assert a[0].signing.timestamp == b[0].signing.timestamp and a[0].signing.streams == b[0].signing.streams


def steady():
    """The common case: 20 sims' samples, nothing damaged."""
    out = []
    for k in range(20):
        r = MavCodec(system_id=k % 3 + 1, component_id=P.AUTOPILOT_COMPONENT_ID)
        data = r.rover_heartbeat(mode=int(P.RoverMode.GUIDED), armed=True) if k % 4 == 0 else b""
        data += r.global_position_int(time_boot_ms=k, lat_deg=47.0 + k * 1e-5, lon_deg=8.0, alt_m=0.0,
                                      relative_alt_m=0.0, vn_m_s=0.5, ve_m_s=0.0, vd_m_s=0.0, heading_rad=1.0)
        if k % 2:
            data += r.attitude(time_boot_ms=k, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.5, roll_rate_rad_s=0.0,
                               pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.0)
        out.append((k % 3, data))
    return [k for k, _ in out], [d for _, d in out]


def test_a_steady_inbox_is_walked_without_the_codecs():
    """No sample reaches a codec's feed: all of it is columns (one PositionBlock, one SlowBlock)."""
    links, datas = steady()
    codecs = gcs_codecs()
    for c in codecs:
        c.feed = None  # the per-frame path would fail
    out, block, slow = bw.feed_inbox(codecs, links, datas)
    assert len(block) == 20 and len(slow) == 15 and all(not evs for evs in out)
    assert block.order.tolist() == list(range(20)) and slow.lead.sum() == 5
    check(links, datas)


def test_the_check_fails_against_a_walk_that_takes_refused_positions(monkeypatch):
    """A position with its latitude out of range (pymavlink packs it, the decoder refuses it: counted
    invalid_value); a walk that skips the range check takes it, and the comparison fails."""
    from protocols.mavlink import fleet_v20 as _d

    links, datas = steady()
    mav = _d.MAVLink(None, 1, P.AUTOPILOT_COMPONENT_ID)
    bad = _d.MAVLink_global_position_int_message(7, 950_000_000, 80_000_000, 0, 0, 50, 0, 0, 100)
    datas[3] = bytes(bad.pack(mav)) + datas[3][40:]
    check(links, datas)
    monkeypatch.setattr(bw, "_in_range", lambda payload, length: np.ones(len(payload), dtype=bool))
    with pytest.raises(AssertionError):
        check(links, datas)


@settings(max_examples=40, deadline=None)
@given(seqs=st.lists(st.integers(0, 255), min_size=1, max_size=8), signed=st.booleans(), ts=st.integers(1, 2**40))
def test_the_heartbeats_from_a_table_equal_the_codecs_one_by_one(seqs, signed, ts):
    """protocols.codec.batch.gcs_heartbeats: the GCS HEARTBEAT to every link, same bytes, sequence numbers
    and signing timestamps as ``gcs_heartbeat`` one by one."""
    from protocols.codec.batch import gcs_heartbeats

    def codecs():
        sg = Signing(KEY, timestamp=ts) if signed else None
        cs = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg) for _ in seqs]
        for c, q in zip(cs, seqs):
            c._packer.seq = q
        return cs

    a, b = codecs(), codecs()
    assert gcs_heartbeats(a) == [c.gcs_heartbeat() for c in b]
    assert [c._packer.seq for c in a] == [c._packer.seq for c in b]
    assert (a[0].signing is None) or a[0].signing.timestamp == b[0].signing.timestamp
