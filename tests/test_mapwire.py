import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from protocols import mapwire as mw


def layers(shape):
    return hnp.arrays(np.uint8, shape, elements=st.integers(0, 1))


@st.composite
def snapshots(draw):
    rows = draw(st.integers(1, 40))
    cols = draw(st.integers(1, 40))
    return (draw(st.integers(0, 2**64 - 1)), draw(st.floats(1e-3, 1e3)), draw(st.floats(-1e6, 1e6)),
            draw(st.floats(-1e6, 1e6)), draw(layers((rows, cols))), draw(layers((rows, cols))),
            draw(layers((rows, cols))))


@settings(max_examples=80, deadline=None)
@given(snapshots())
def test_snapshot_roundtrip(s):
    seq, cell, ox, oy, rock, mine, swept = s
    snap = mw.decode_snapshot(mw.encode_snapshot(seq, cell, ox, oy, rock, mine, swept))
    assert (snap.seq, snap.cell_size_m, snap.origin_x_m, snap.origin_y_m) == (seq, cell, ox, oy)
    np.testing.assert_array_equal(snap.rock, rock)
    np.testing.assert_array_equal(snap.mine, mine)
    np.testing.assert_array_equal(snap.swept, swept)
    np.testing.assert_array_equal(snap.T, rock | mine)


@st.composite
def deltas(draw):
    rows = draw(st.integers(1, 300))
    cols = draw(st.integers(1, 300))
    flat = draw(st.lists(st.integers(0, rows * cols - 1), unique=True, max_size=50))
    vals = draw(st.lists(st.integers(0, 7), min_size=len(flat), max_size=len(flat)))
    r, c = np.divmod(np.array(flat, dtype=np.int64), cols)
    return draw(st.integers(0, 2**64 - 1)), (rows, cols), r, c, np.array(vals, dtype=np.uint8)


@settings(max_examples=80, deadline=None)
@given(deltas())
def test_delta_roundtrip(d):
    seq, shape, r, c, v = d
    out = mw.decode_delta(mw.encode_delta(seq, shape, r, c, v))
    assert out.seq == seq and out.shape == shape
    np.testing.assert_array_equal(out.rows, r)
    np.testing.assert_array_equal(out.cols, c)
    np.testing.assert_array_equal(out.values, v)


def test_header_bytes_match_document():
    b = mw.encode_snapshot(7, 0.5, 1.0, 2.0, np.ones((3, 5), np.uint8), np.zeros((3, 5), np.uint8),
                           np.zeros((3, 5), np.uint8))
    assert b[:4] == b"FMAP" and b[4] == 1 and b[5] == mw.KIND_SNAPSHOT
    assert struct.unpack_from("<HIIdddQB", b, 6) == (0, 3, 5, 0.5, 1.0, 2.0, 7, 3)
    assert b[49] == 0   # first layer id
    (zlen,) = struct.unpack_from("<I", b, 50)
    assert zlib.decompress(b[54:54 + zlen]) == np.packbits(np.ones(15, np.uint8)).tobytes()
    assert struct.unpack("<I", b[-4:])[0] == zlib.crc32(b[:-4])
    d = mw.encode_delta(9, (3, 5), [2], [4], [mw.BIT_ROCK | mw.BIT_SWEPT])
    assert d[5] == mw.KIND_DELTA
    assert struct.unpack_from("<IIQIIIB", d, 8) == (3, 5, 9, 1, 2, 4, 5)
    assert len(d) == 28 + 9 + 4


def _resign(b: bytes) -> bytes:
    """Recompute the CRC so that a test reaches the check behind it."""
    return b[:-4] + struct.pack("<I", zlib.crc32(b[:-4]))


SNAP = mw.encode_snapshot(3, 1.0, 0.0, 0.0, np.eye(8, dtype=np.uint8), np.zeros((8, 8), np.uint8),
                          np.ones((8, 8), np.uint8))
DELTA = mw.encode_delta(4, (8, 8), [1, 2], [3, 4], [1, 2])


@pytest.mark.parametrize("mutate, exc", [
    (lambda b: b"XMAP" + b[4:], mw.BadMagicError),
    (lambda b: _resign(b[:4] + bytes([2]) + b[5:]), mw.UnsupportedVersionError),
    (lambda b: _resign(b[:5] + bytes([9]) + b[6:]), mw.BadKindError),
    (lambda b: _resign(b[:6] + b"\x01\x00" + b[8:]), mw.MapWireError),           # reserved flags
    (lambda b: b[:10], mw.LengthError),
    (lambda b: b[:-5] + b[-4:], mw.ChecksumError),
    (lambda b: b[:30] + bytes([b[30] ^ 0x40]) + b[31:], mw.ChecksumError),
    (lambda b: _resign(b[:-4] + b"\x00" + b[-4:]), mw.LengthError),               # trailing byte
    (lambda b: _resign(b[:8] + struct.pack("<I", 9) + b[12:]), mw.LayerError),    # rows changed
    (lambda b: _resign(b[:48] + bytes([2]) + b[49:]), mw.LayerError),             # n_layers
    (lambda b: _resign(b[:49] + bytes([1]) + b[50:]), mw.LayerError),             # layer id order
    (lambda b: _resign(b[:50] + struct.pack("<I", 10**6) + b[54:]), mw.LengthError),
    (lambda b: _resign(b[:8] + struct.pack("<I", 0) + b[12:]), mw.LengthError),   # rows = 0
])
def test_corrupted_snapshot_rejected(mutate, exc):
    with pytest.raises(exc):
        mw.decode_snapshot(mutate(SNAP))


def test_zlib_garbage_layer_rejected():
    body = bytearray(SNAP[:-4])
    body[54:58] = b"\xff\xff\xff\xff"
    with pytest.raises(mw.LayerError):
        mw.decode_snapshot(_resign(bytes(body) + b"\0\0\0\0"))


def test_decompression_bomb_rejected():
    rows = cols = 8
    big = zlib.compress(b"\xff" * 10_000)
    body = (struct.pack("<4sBBHI", b"FMAP", 1, 1, 0, rows) + struct.pack("<IdddQB", cols, 1.0, 0, 0, 0, 3)
            + struct.pack("<BI", 0, len(big)) + big)
    with pytest.raises(mw.LayerError, match="wrong size"):
        mw.decode_snapshot(body + struct.pack("<I", zlib.crc32(body)))


@pytest.mark.parametrize("mutate, exc", [
    (lambda b: _resign(b[:24] + struct.pack("<I", 3) + b[28:]), mw.LengthError),    # count too big
    (lambda b: _resign(b[:28] + struct.pack("<I", 8) + b[32:]), mw.CellIndexError),  # row 8 of 8
    (lambda b: _resign(b[:36] + struct.pack("<I", 99) + b[40:]), mw.CellIndexError),
    (lambda b: _resign(b[:44] + bytes([8]) + b[45:]), mw.CellIndexError),            # undefined bit
    (lambda b: _resign(b[:28] + struct.pack("<II", 1, 1) + b[36:36] + struct.pack("<II", 3, 3) + b[44:]),
     mw.CellIndexError),                                                            # duplicate cell
    (lambda b: b[:-1], mw.ChecksumError),
])
def test_corrupted_delta_rejected(mutate, exc):
    with pytest.raises(exc):
        mw.decode_delta(mutate(DELTA))


def test_kind_mismatch():
    with pytest.raises(mw.BadKindError):
        mw.decode_snapshot(DELTA)
    with pytest.raises(mw.BadKindError):
        mw.decode_delta(SNAP)
    assert isinstance(mw.decode(SNAP), mw.Snapshot) and isinstance(mw.decode(DELTA), mw.Delta)


def test_apply_delta_sequence_rules():
    snap = mw.decode_snapshot(SNAP)
    rock, mine, swept = snap.rock.copy(), snap.mine.copy(), snap.swept.copy()
    d = mw.decode_delta(DELTA)                                # seq 4 follows snapshot seq 3
    assert mw.apply_delta(rock, mine, swept, snap.seq, d) == 4
    assert rock[1, 3] == 1 and mine[2, 4] == 1 and swept[1, 3] == 0 and swept[2, 4] == 0
    assert mw.apply_delta(rock, mine, swept, 4, d) == 4       # duplicate ignored
    with pytest.raises(mw.SequenceError, match="gap"):
        mw.apply_delta(rock, mine, swept, 1, d)
    with pytest.raises(mw.SequenceError):
        mw.apply_delta(rock[:4], mine[:4], swept[:4], 3, d)


@pytest.mark.parametrize("call", [
    lambda: mw.encode_snapshot(0, 0.0, 0, 0, np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2))),
    lambda: mw.encode_snapshot(0, 1.0, 0, 0, np.full((2, 2), 2), np.zeros((2, 2)), np.zeros((2, 2))),
    lambda: mw.encode_snapshot(0, 1.0, 0, 0, np.zeros((2, 2)), np.zeros((2, 3)), np.zeros((2, 2))),
    lambda: mw.encode_snapshot(-1, 1.0, 0, 0, np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2))),
    lambda: mw.encode_delta(0, (2, 2), [2], [0], [1]),
    lambda: mw.encode_delta(0, (2, 2), [0, 0], [1, 1], [1, 1]),
    lambda: mw.encode_delta(0, (2, 2), [0], [0], [8]),
])
def test_encoder_rejects_our_own_bugs(call):
    with pytest.raises(ValueError):
        call()


def test_document_example_bytes():
    """The hex in protocols/MAPWIRE.md's example is what the codec produces."""
    ones = np.ones((3, 5), np.uint8)
    z = np.zeros((3, 5), np.uint8)
    b = mw.encode_snapshot(7, 0.5, 1.0, 2.0, ones, z, z)
    assert b[:49].hex() == ("464d415001010000" "03000000" "05000000" "000000000000e03f" "000000000000f03f"
                            "0000000000000040" "0700000000000000" "03")
    assert zlib.decompress(b[54:54 + struct.unpack_from("<I", b, 50)[0]]) == b"\xff\xfe"
    d = mw.encode_delta(9, (3, 5), [2], [4], [5])
    assert d[:-4].hex() == "464d41500102000003000000" "05000000" "0900000000000000" "01000000" "02000000" \
                           "04000000" "05"


@settings(max_examples=150, deadline=None)
@given(which=st.sampled_from(["snap", "delta"]), pos=st.integers(0, 10**6), bit=st.integers(0, 7))
def test_any_single_bit_flip_is_a_mapwire_error(which, pos, bit):
    b = bytearray(SNAP if which == "snap" else DELTA)
    b[pos % len(b)] ^= 1 << bit
    with pytest.raises(mw.MapWireError):
        mw.decode(bytes(b))


@settings(max_examples=100, deadline=None)
@given(which=st.sampled_from(["snap", "delta"]), n=st.integers(0, 200))
def test_every_truncation_is_a_mapwire_error(which, n):
    b = SNAP if which == "snap" else DELTA
    with pytest.raises(mw.MapWireError):
        mw.decode(b[: n % len(b)])


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash_the_decoder(data):
    try:
        mw.decode(data)
    except mw.MapWireError:
        pass
