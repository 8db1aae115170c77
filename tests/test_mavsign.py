"""protocols/codec/_mavsign.c, the C loop that makes a batch's MAVLink signatures with OpenSSL's SHA-256
(protocols.codec.signing_batch.signatures), against hashlib on arbitrary input; its bounds checks; the
hashlib fallback (used where the module was not built) gives the same bytes; and `make venv` built it."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocols.codec import Signing
from protocols.codec import signing_batch as sb


def hashlib_signatures(key: bytes, buf: bytes, starts, lengths) -> bytes:
    return b"".join(hashlib.sha256(key + buf[s: s + n]).digest()[:6] for s, n in zip(starts, lengths))


def test_the_c_module_is_built():
    """An install with a C compiler and OpenSSL's headers (Debian: gcc, libssl-dev) builds it; without
    them the signed path still works (hashlib), ~0.6 us per frame slower at 2500 frames a tick."""
    assert sb.SHA256_BATCH == "openssl-c", "protocols/codec/_mavsign.c was not built: see pyproject.toml ext-modules"


@st.composite
def batches(draw):
    buf = draw(st.binary(min_size=0, max_size=600))
    frames = draw(st.lists(st.tuples(st.integers(0, len(buf)), st.integers(0, 300)), max_size=40))
    starts = [s for s, _ in frames]
    lengths = [min(n, len(buf) - s) for s, n in frames]  # every frame inside the buffer
    return draw(st.binary(min_size=0, max_size=70)), buf, starts, lengths


@settings(max_examples=300, deadline=None)
@given(batch=batches())
def test_the_signatures_are_hashlibs(batch):
    key, buf, starts, lengths = batch
    want = hashlib_signatures(key, buf, starts, lengths)
    s, n = np.array(starts, dtype=np.int64), np.array(lengths, dtype=np.int64)
    assert sb.signatures(key, buf, s, n).tobytes() == want
    assert sb.signatures(key, np.frombuffer(buf, dtype=np.uint8), s, n).tobytes() == want  # a uint8 array
    assert sb._py_signatures(key, buf, s, n) == want


def test_a_frame_past_either_end_of_the_buffer_is_refused_by_both():
    buf, key = bytes(100), bytes(32)
    for starts, lengths in (([0, 95], [10, 6]), ([-1], [3]), ([5], [-2]), ([101], [0]), ([0], [1 << 62])):
        s, n = np.array(starts, dtype=np.int64), np.array(lengths, dtype=np.int64)
        with pytest.raises(ValueError, match="outside the 100-byte buffer"):
            sb.signatures(key, buf, s, n)
        with pytest.raises(ValueError, match="outside the 100-byte buffer"):
            sb._py_signatures(key, buf, s, n)
    with pytest.raises(ValueError, match="starts has 2 values, lengths 1"):
        sb.signatures(key, buf, np.array([0, 1]), np.array([1]))


def test_the_hashlib_fallback_signs_the_same_frames(monkeypatch):
    """signed_frames (the signed setpoints and heartbeats) with the module and without it: the bytes of
    ``Signing.signature`` one frame at a time, both."""
    rng = np.random.default_rng(7)
    rows = rng.integers(0, 256, size=(50, 21), dtype=np.uint8)
    rows[:, 0], rows[:, 2] = 0xFD, 0x01
    one = Signing(bytes(range(32)), link_id=3, timestamp=12345)
    want = [bytes(r) + one.signature(bytes(r)) for r in rows]
    got_c = sb.signed_frames(Signing(bytes(range(32)), link_id=3, timestamp=12345), rows)
    monkeypatch.setattr(sb, "_c_signatures", None)
    got_py = sb.signed_frames(Signing(bytes(range(32)), link_id=3, timestamp=12345), rows)
    assert list(got_c) == want and list(got_py) == want
