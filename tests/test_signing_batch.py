"""protocols.codec.signing_batch: the verdicts of a whole batch, the streams' timestamps and ours
identical to ``Signing.check`` of the frames one by one, on arbitrary frames (the key or another,
altered bytes, replays and reordering inside the batch, old timestamps of new streams, streams known
before the batch, unsigned frames with and without ``require``, allowed ids, several stream spaces).
A replay check that ignores the earlier frames of the batch, and an age check that takes our
timestamp from before the batch, fail it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import profile as P
from protocols.codec import MavCodec, Signing
from protocols.codec import batch_walk as bw
from protocols.codec import signing_batch as sb
from protocols.codec.signing import DROP_REASONS, NEW_STREAM_MAX_AGE, stream_key
from tests.test_batch_walk import LINKS, gcs_codecs, per_sample

KEY = bytes(range(32))  # (the key of tests.test_batch_walk.gcs_codecs)
OTHER = bytes(range(1, 33))
T0 = 10 * NEW_STREAM_MAX_AGE


def heartbeat(sysid: int, key: bytes | None, ts: int, link_id: int = 0) -> bytes:
    sg = None if key is None else Signing(key, timestamp=ts, link_id=link_id)
    return MavCodec(system_id=sysid, component_id=P.AUTOPILOT_COMPONENT_ID, signing=sg).rover_heartbeat(
        mode=int(P.RoverMode.GUIDED), armed=True)


def sequential(sg: Signing, frames, spaces) -> list[int]:
    out = []
    for f, sp in zip(frames, spaces):
        r = sg.check(f, f[5], f[6], f[7] | f[8] << 8 | f[9] << 16, sp)
        out.append(0 if r is None else 1 + DROP_REASONS.index(r))
    return out


def batched(sg: Signing, frames, spaces, as_ints: bool = False):
    """``sb.verdicts`` of the frames; ``as_ints``: the spaces as ``int_spaces``' array (a station's)."""
    lens = np.array([len(f) for f in frames], dtype=np.int64)
    ends = np.cumsum(lens)
    buf = np.frombuffer(b"".join(frames), dtype=np.uint8)
    fields = sb.frame_fields(sg.key, buf, ends - lens, ends)
    got = sb.verdicts(sg, *fields, sb.int_spaces(list(spaces)) if as_ints else list(spaces))
    return None if got is None else got.tolist()


def same_as_one_by_one(frames, spaces, require=True, allow=(109, 166), known=()):
    a, b, c = (Signing(KEY, timestamp=T0, require=require, allow_unsigned=allow) for _ in range(3))
    for sg in (a, b, c):  # streams known before the batch (each stored timestamp once ours, as checks leave them)
        sequential(sg, [f for f, _ in known], [s for _, s in known])
    ints = sb.int_spaces(list(spaces)) is not None
    got = batched(b, frames, spaces)
    want = sequential(a, frames, spaces)
    if got is None:  # (never with these streams: a stored timestamp above ours)
        return False
    if ints and (batched(c, frames, spaces, True) != want or c.streams != a.streams or c.timestamp != a.timestamp):
        return False  # the int-array spaces (a station's codecs): the same verdicts and state
    return got == want and a.streams == b.streams and a.timestamp == b.timestamp


@st.composite
def batches(draw):
    pool = []
    for _ in range(draw(st.integers(1, 12))):
        key = draw(st.sampled_from([KEY, KEY, KEY, OTHER, None]))
        ts = T0 + draw(st.integers(-2 * NEW_STREAM_MAX_AGE, 50))
        f = heartbeat(draw(st.integers(1, 3)), key, ts, draw(st.integers(0, 1)))
        if draw(st.integers(0, 9)) == 0:  # altered byte
            k = draw(st.integers(0, len(f) - 1))
            f = f[:k] + bytes([f[k] ^ 0x40]) + f[k + 1:]
            if k in (0, 2):
                continue  # (magic, flags: no longer a MAVLink 2 frame of this kind, which the walk never hands)
        pool.append(f)
    if not pool:
        pool.append(heartbeat(1, KEY, T0))
    picks = draw(st.lists(st.integers(0, len(pool) - 1), min_size=1, max_size=30))  # replays, reordering
    # spaces: ints (a station's link indices: int stream keys), others (tuple keys), and ones equal to an int
    # but not of type int (True, 1.0) or out of int_spaces' range: streams of their own, in both checks
    kinds = draw(st.sampled_from([[0, 1, 2], [0, 1, None], [0, 1, True, 1.0, 1 << 30, "a", None]]))
    return [pool[i] for i in picks], [draw(st.sampled_from(kinds)) for _ in picks]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batch=batches(), known=batches(), require=st.booleans(), allow=st.sampled_from([(109, 166), (0,), ()]))
def test_the_batch_verdicts_equal_the_checks_one_by_one(batch, known, require, allow):
    frames, spaces = batch
    assert same_as_one_by_one(frames, spaces, require, allow, list(zip(*known)))


def test_signatures_are_the_keys_only():
    frames = [heartbeat(1, KEY, T0), heartbeat(1, OTHER, T0), heartbeat(2, KEY, T0 + 5)]
    frames[2] = frames[2][:12] + bytes([frames[2][12] ^ 1]) + frames[2][13:]
    buf = np.frombuffer(b"".join(frames), dtype=np.uint8)
    ends = np.cumsum([len(f) for f in frames])
    assert sb.good_signatures(KEY, buf, ends - len(frames[0]), ends).tolist() == [True, False, False]


REPLAY = [heartbeat(1, KEY, T0 + 1), heartbeat(1, KEY, T0 + 1), heartbeat(1, KEY, T0)]  # the same, then older
OLD = [heartbeat(2, KEY, T0 + 2 * NEW_STREAM_MAX_AGE), heartbeat(3, KEY, T0 + 1)]  # 2 moves ours: 3 is too old


def test_replays_and_old_streams_within_one_batch():
    sg = Signing(KEY, timestamp=T0)
    assert batched(sg, REPLAY, [0] * 3) == [0, sb.REPLAYED, sb.REPLAYED]
    assert batched(Signing(KEY, timestamp=T0), OLD, [0, 0]) == [0, sb.OLD_TIMESTAMP]


def test_a_stored_timestamp_above_ours_goes_one_by_one():
    sg = Signing(KEY, timestamp=T0)
    sg.streams[stream_key(0, 0, 1, P.AUTOPILOT_COMPONENT_ID)] = T0 + 10
    assert batched(sg, REPLAY[:1], [0]) is None and sg.timestamp == T0


@pytest.mark.parametrize("broken", ["no_earlier_frames", "our_timestamp_before_the_batch"])
def test_the_check_fails_against_a_broken_batch(monkeypatch, broken):
    if broken == "no_earlier_frames":  # the replay check sees the stored timestamps only
        monkeypatch.setattr(sb, "_prefix_max_in_groups", lambda g, ts: np.full(g.size, -1, dtype=np.int64))
    else:  # the age check of a new stream against our timestamp from before the batch
        monkeypatch.setattr(sb, "_ours_before", lambda t, t0: np.full(t.size, t0, dtype=np.int64))
    assert not (same_as_one_by_one(REPLAY, [0] * 3) and same_as_one_by_one(OLD, [0, 0]))


@st.composite
def signed_inbox(draw):
    """A signed fleet's inbox as the walk takes it whole (heartbeat, position, attitude per sample), with
    captured samples replayed, samples of another key, altered signatures, unsigned and old samples."""
    rovers = {s: MavCodec(system_id=s, component_id=P.AUTOPILOT_COMPONENT_ID, signing=Signing(KEY, timestamp=T0))
              for s in (1, 2, 3)}
    links, datas = [], []
    for _ in range(draw(st.integers(bw.WALK_MIN, 40))):
        what = draw(st.integers(0, 12))
        if what == 0 and datas:  # a captured sample again
            k = draw(st.integers(0, len(datas) - 1))
            links.append(links[k])
            datas.append(datas[k])
            continue
        s = draw(st.sampled_from(sorted(rovers)))
        r = rovers[s] if what > 3 else MavCodec(system_id=s, component_id=P.AUTOPILOT_COMPONENT_ID, signing=(
            None if what == 1 else Signing(OTHER if what == 2 else KEY, timestamp=T0 - 2 * NEW_STREAM_MAX_AGE)))
        data = r.rover_heartbeat(mode=int(P.RoverMode.GUIDED), armed=True) if draw(st.booleans()) else b""
        data += r.global_position_int(time_boot_ms=5, lat_deg=47.0, lon_deg=8.0, alt_m=0.0, relative_alt_m=0.0,
                                      vn_m_s=0.5, ve_m_s=0.0, vd_m_s=0.0, heading_rad=1.0)
        if what == 3:  # altered signature
            data = data[:-1] + bytes([data[-1] ^ 1])
        if draw(st.booleans()):
            data += r.attitude(time_boot_ms=5, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.5, roll_rate_rad_s=0.0,
                               pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.0)
        links.append(draw(st.integers(0, LINKS - 1)))
        datas.append(data)
    return links, datas


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inbox=signed_inbox())
def test_the_signed_walk_checks_the_batch_as_the_codecs_one_by_one(inbox):
    """The walk's batch check against each codec's own feed of its samples."""
    links, datas = inbox
    a, b = gcs_codecs(signed=True), gcs_codecs(signed=True)
    for c in (*a, *b):
        c.signing.timestamp = T0
    got = [[repr(e) for e in evs] for evs in bw.feed_many(a, links, datas, signed=True)]
    assert got == per_sample(b, links, datas)
    assert [c.counters for c in a] == [c.counters for c in b]
    assert a[0].signing.timestamp == b[0].signing.timestamp and a[0].signing.streams == b[0].signing.streams


def test_a_clean_signed_inbox_takes_the_batch_check(monkeypatch):
    """(So the test above tests the batch check: a signed inbox with no rests takes it, whole.)"""
    real, calls = sb.verdicts, []
    monkeypatch.setattr(sb, "verdicts", lambda sg, *a: calls.append(a[0].size) or real(sg, *a))
    rovers = [MavCodec(system_id=s, component_id=P.AUTOPILOT_COMPONENT_ID, signing=Signing(KEY, timestamp=T0))
              for s in (1, 2, 3)]
    datas = [rovers[k % 3].global_position_int(time_boot_ms=5, lat_deg=47.0, lon_deg=8.0, alt_m=0.0,
                                               relative_alt_m=0.0, vn_m_s=0.5, ve_m_s=0.0, vd_m_s=0.0, heading_rad=1.0)
             for k in range(30)]
    a = gcs_codecs(signed=True)
    evs = bw.feed_many(a, [k % LINKS for k in range(30)], datas + [], signed=True)
    assert calls == [30] and sum(map(len, evs)) == 30


@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 40), length=st.integers(12, 80), link_id=st.integers(0, 255),
       ts=st.one_of(st.integers(0, 2**40), st.integers(2**48 - 50, 2**48 + 50)), seed=st.integers(0, 2**32 - 1))
def test_frames_signed_in_one_block_are_the_signatures_one_by_one(n, length, link_id, ts, seed):
    """(``Signing.signature`` is pymavlink's sign_packet: tests/test_protocols_signing.py.) Timestamps past 48
    bits wrap as there."""
    rows = np.random.default_rng(seed).integers(0, 256, (n, length), dtype=np.uint8)
    a, b = Signing(KEY, link_id=link_id, timestamp=ts), Signing(KEY, link_id=link_id, timestamp=ts)
    want = [f + a.signature(f) for f in map(bytes, rows)]
    assert sb.signed_frames(b, rows) == want and a.timestamp == b.timestamp


def test_the_signing_check_fails_against_one_timestamp_for_the_block(monkeypatch):
    rows = np.zeros((3, 20), dtype=np.uint8)
    a, b = Signing(KEY, timestamp=5), Signing(KEY, timestamp=5)
    want = [f + a.signature(f) for f in map(bytes, rows)]
    monkeypatch.setattr(sb, "_next_timestamps", lambda t0, n: np.full(n, t0, dtype=np.int64))
    assert sb.signed_frames(b, rows) != want
