"""The setpoint rows kept between ticks (protocols.codec.setpoint_rows) make the frames
``pack_setpoints`` makes (itself checked against ``MavCodec.setpoint`` in test_protocols_codec_fast), tick after tick, selection changes included;
a CRC table of the wrong position fails the comparison; and the station's cache
(gcs.fleet.wire.SetpointCache) gives the frames of the uncached path."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols import profile as P
from protocols.codec import MavCodec, Signing
from protocols.codec import setpoint_rows as sr
from protocols.codec.batch import pack_setpoints


def _station(n, seqs, signed, ms):
    sg = Signing(bytes(range(32)), link_id=7, timestamp=ms) if signed else None
    codecs = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=True, signing=sg)
              for _ in range(n)]
    for c, s in zip(codecs, seqs):
        c._packer.seq = s
    return codecs


def _ticks(rng, n, count):
    for _ in range(count):
        fwd = rng.uniform(-P.SETPOINT_MAX_SPEED_M_S, P.SETPOINT_MAX_SPEED_M_S, n)
        fwd[rng.random(n) < 0.2] = 0.0
        yr = rng.uniform(-P.SETPOINT_MAX_YAW_RATE_RAD_S, P.SETPOINT_MAX_YAW_RATE_RAD_S, n)
        yield fwd, yr, int(rng.integers(0, 2**40))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 30), seed=st.integers(0, 2**32 - 1), signed=st.booleans())
def test_packer_frames_are_pack_setpoints_frames(n, seed, signed):
    rng = np.random.default_rng(seed)
    seqs = rng.integers(0, 256, n).tolist()
    ref, got = _station(n, seqs, signed, 5), _station(n, seqs, signed, 5)
    packer = sr.SetpointPacker()
    targets = rng.integers(0, 256, n).tolist()
    for k, (fwd, yr, ms) in enumerate(_ticks(rng, n, 6)):
        if k == 3:  # other targets, same codecs
            targets = rng.integers(0, 256, n).tolist()
        pick = list(range(n)) if k != 4 else sorted(rng.choice(n, size=max(1, n // 2), replace=False).tolist())
        want = pack_setpoints([ref[i] for i in pick], [targets[i] for i in pick], fwd[pick], yr[pick], ms)
        assert packer.pack([got[i] for i in pick], [targets[i] for i in pick], fwd[pick], yr[pick], ms) == want
    assert [c._packer.seq for c in got] == [c._packer.seq for c in ref]


def test_packer_refuses_what_pack_setpoints_refuses():
    import pytest

    codecs = _station(3, [0, 0, 0], False, 0)
    packer = sr.SetpointPacker()
    for fwd, tg in (([0.0, np.nan, 0.0], [1, 2, 3]), ([0.0, P.SETPOINT_MAX_SPEED_M_S + 1, 0.0], [1, 2, 3]),
                    ([0.0, 0.0, 0.0], [1, 2, 300])):
        with pytest.raises(ValueError):
            packer.pack(codecs, tg, np.array(fwd), np.zeros(3), 0)
    assert [c._packer.seq for c in codecs] == [0, 0, 0]  # nothing advanced


def test_a_table_of_the_wrong_position_fails(monkeypatch):
    """The check can fail: the time_boot_ms word's table one byte off gives other CRCs."""
    rng = np.random.default_rng(3)
    codecs = _station(20, [0] * 20, False, 0)
    ref = _station(20, [0] * 20, False, 0)
    packer = sr.SetpointPacker()
    tb = sr._offset("time_boot_ms")
    packer._t_time = (sr._word_table(tb + 1), packer._t_time[1])
    fwd, yr, ms = next(_ticks(rng, 20, 1))
    assert packer.pack(codecs, list(range(1, 21)), fwd, yr, ms | 0xFF) != pack_setpoints(ref, list(range(1, 21)), fwd,
                                                                                          yr, ms | 0xFF)


def test_station_cache_gives_the_uncached_frames():
    """gcs.fleet.wire.setpoint_frames with the station's cache = without it, while the send mask changes."""
    from types import SimpleNamespace

    from gcs.fleet.wire import SetpointCache, setpoint_frames

    rng = np.random.default_rng(11)
    n = 12
    a, b = _station(n, list(range(n)), False, 0), _station(n, list(range(n)), False, 0)
    sysids = list(range(1, n + 1))
    cache = SetpointCache()
    for k, (fwd, yr, ms) in enumerate(_ticks(rng, n, 8)):
        mask = np.ones(n, dtype=bool) if k % 3 else rng.random(n) < 0.6
        out = SimpleNamespace(send_mask=mask, forward_m_s=fwd, yaw_rate_rad_s=yr)
        assert setpoint_frames(b, sysids, out, ms, None, cache) == setpoint_frames(a, sysids, out, ms)
    assert cache.packer.templates >= 2


def _interleaved(ticks, n, rng_seed, pack):
    """Setpoint ticks for n codecs with commands sent on some links between them, a smaller selection
    (a rover lost) at tick 3 and the order reversed at tick 5; every byte sent, in order."""
    rng = np.random.default_rng(rng_seed)
    codecs = _station(n, rng.integers(0, 256, n).tolist(), False, 0)
    sent = []
    for k, (fwd, yr, ms) in enumerate(_ticks(rng, n, ticks)):
        pick = list(range(n)) if k not in (3, 5) else list(range(1, n)) if k == 3 else list(range(n))[::-1]
        sent += list(pack([codecs[i] for i in pick], [i + 1 for i in pick], fwd[pick], yr[pick], ms))
        for i in rng.choice(n, size=2, replace=False).tolist():
            sent.append(codecs[i].arm(target_system=i + 1, arm=bool(k % 2)))
            sent.append(codecs[i].do_set_mode(target_system=i + 1, mode=P.RoverMode.HOLD))
    return sent, [c._packer.seq for c in codecs]


def test_banked_sequence_numbers_are_the_codecs_own():
    """The packer's array of sequence numbers (protocols.codec.seq_bank) and the commands sent on the
    same codecs between ticks: the same bytes as pack_setpoints on the codecs' attributes."""
    packer = sr.SetpointPacker()
    want = _interleaved(8, 9, 5, pack_setpoints)
    assert _interleaved(8, 9, 5, packer.pack) == want
    assert packer._bank is not None and packer.templates >= 3
    # two packers taking the same codecs in turn (a packer's codecs adopted by another)
    a, b = sr.SetpointPacker(), sr.SetpointPacker()
    turn = iter(range(1000))
    assert _interleaved(8, 9, 5, lambda *args: (a if next(turn) % 2 else b).pack(*args)) == want


def test_banked_sequence_numbers_fail_when_the_codecs_do_not_see_them(monkeypatch):
    """The check can fail: a bank that does not put its numbers behind the codecs' ``seq``."""
    from protocols.codec import seq_bank

    monkeypatch.setattr(seq_bank, "_banked_class", lambda cls: cls)
    assert _interleaved(8, 9, 5, sr.SetpointPacker().pack) != _interleaved(8, 9, 5, pack_setpoints)
