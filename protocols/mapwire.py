"""MAPWIRE v1: the binary map format published on ``fleet/<fleet>/map``.

Sans-I/O: bytes in, arrays out; arrays in, bytes out.  No pickle.  The byte
layout is specified in ``protocols/MAPWIRE.md``; this module is the reference
implementation.  Summary (all integers little-endian)::

    common header (12 bytes)
      0  4s  magic      b"FMAP"
      4  u8  version    1
      5  u8  kind       1 = SNAPSHOT, 2 = DELTA
      6  u16 flags      0 (reserved; must be 0 in v1)
      8  u32 rows       N_rows  (>= 1)
    SNAPSHOT body
     12  u32 cols
     16  f64 cell_size_m   (> 0, finite)
     24  f64 origin_x_m
     32  f64 origin_y_m
     40  u64 seq
     48  u8  n_layers   3 (rock, mine, swept, in this order)
         then per layer: u8 layer_id, u32 zlen, zlen bytes zlib(packbits(layer, C order, MSB first))
    DELTA body
     12  u32 cols
     16  u64 seq        (applies to a map at seq - 1)
     24  u32 count
     28  u32[count] rows, u32[count] cols, u8[count] values (bit0 rock, bit1 mine, bit2 swept);
         each cell at most once
    trailer: u32 CRC-32 (zlib.crc32) of every preceding byte

T (the paper's binary matrix) is ``rock | mine``.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

import numpy as np

__all__ = [
    "MAGIC", "VERSION", "KIND_SNAPSHOT", "KIND_DELTA",
    "LAYER_ROCK", "LAYER_MINE", "LAYER_SWEPT", "LAYER_NAMES",
    "BIT_ROCK", "BIT_MINE", "BIT_SWEPT",
    "MapWireError", "BadMagicError", "UnsupportedVersionError", "BadKindError",
    "LengthError", "ChecksumError", "LayerError", "CellIndexError", "SequenceError",
    "Snapshot", "Delta",
    "encode_snapshot", "decode_snapshot", "encode_delta", "decode_delta", "decode", "peek_kind",
    "apply_delta",
]

MAGIC = b"FMAP"
VERSION = 1
KIND_SNAPSHOT = 1
KIND_DELTA = 2
LAYER_ROCK, LAYER_MINE, LAYER_SWEPT = 0, 1, 2
LAYER_NAMES = ("rock", "mine", "swept")
BIT_ROCK, BIT_MINE, BIT_SWEPT = 1, 2, 4
MAX_DIM = 1 << 16          # rows, cols <= 65536 (a 4 Gbit layer is not a map we send)

_HDR = struct.Struct("<4sBBHI")          # magic, version, kind, flags, rows
_SNAP = struct.Struct("<IdddQB")         # cols, cell_size, origin_x, origin_y, seq, n_layers
_LAYER = struct.Struct("<BI")            # layer_id, zlen
_DELTA = struct.Struct("<IQI")           # cols, seq, count
_CRC = struct.Struct("<I")


class MapWireError(ValueError):
    """Base class: the bytes are not a valid MAPWIRE v1 message."""


class BadMagicError(MapWireError):
    pass


class UnsupportedVersionError(MapWireError):
    pass


class BadKindError(MapWireError):
    pass


class LengthError(MapWireError):
    """Truncated message, trailing bytes, or a length field that does not add up."""


class ChecksumError(MapWireError):
    pass


class LayerError(MapWireError):
    """A layer is missing, duplicated, mis-ordered or does not decompress to rows*cols bits."""


class CellIndexError(MapWireError):
    """A delta names a cell outside rows x cols, or a value with undefined bits."""


class SequenceError(MapWireError):
    """A delta does not follow the map it is applied to (gap, or dims mismatch)."""


@dataclass(frozen=True, eq=False)
class Snapshot:
    """Full map: rock, mine, swept are (rows, cols) uint8 0/1 arrays."""

    seq: int
    cell_size_m: float
    origin_x_m: float
    origin_y_m: float
    rock: np.ndarray
    mine: np.ndarray
    swept: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.rock.shape

    @property
    def T(self) -> np.ndarray:
        return (self.rock | self.mine).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class Delta:
    """Changed cells: rows, cols (K,) uint32; values (K,) uint8 (BIT_* flags, the cell's new value)."""

    seq: int
    shape: tuple[int, int]
    rows: np.ndarray
    cols: np.ndarray
    values: np.ndarray


def _header(kind: int, rows: int) -> bytes:
    return _HDR.pack(MAGIC, VERSION, kind, 0, rows)


def _check_dims(rows: int, cols: int) -> None:
    if not (1 <= rows <= MAX_DIM and 1 <= cols <= MAX_DIM):
        raise ValueError(f"map dims must be in [1, {MAX_DIM}], got {rows} x {cols}")


def _as_layer(a, name: str, shape=None) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 2:
        raise ValueError(f"layer {name} must be 2-D, got shape {a.shape}")
    if shape is not None and a.shape != shape:
        raise ValueError(f"layer {name} shape {a.shape} != rock layer shape {shape}")
    if a.size and not np.all((a == 0) | (a == 1)):
        raise ValueError(f"layer {name} must be 0/1")
    return a.astype(np.uint8)


def encode_snapshot(seq: int, cell_size_m: float, origin_x_m: float, origin_y_m: float,
                    rock, mine, swept, *, level: int = 6) -> bytes:
    """Encode a full snapshot. Layers: (rows, cols) 0/1 arrays of the same shape."""
    rock = _as_layer(rock, "rock")
    mine = _as_layer(mine, "mine", rock.shape)
    swept = _as_layer(swept, "swept", rock.shape)
    rows, cols = rock.shape
    _check_dims(rows, cols)
    if not (np.isfinite(cell_size_m) and cell_size_m > 0):
        raise ValueError(f"cell_size_m must be finite and > 0, got {cell_size_m}")
    if not (np.isfinite(origin_x_m) and np.isfinite(origin_y_m)):
        raise ValueError("origin must be finite")
    if not (0 <= seq < 1 << 64):
        raise ValueError(f"seq must be a u64, got {seq}")
    parts = [_header(KIND_SNAPSHOT, rows),
             _SNAP.pack(cols, float(cell_size_m), float(origin_x_m), float(origin_y_m), int(seq), 3)]
    for lid, layer in enumerate((rock, mine, swept)):
        z = zlib.compress(np.packbits(layer.ravel(), bitorder="big").tobytes(), level)
        parts.append(_LAYER.pack(lid, len(z)))
        parts.append(z)
    body = b"".join(parts)
    return body + _CRC.pack(zlib.crc32(body))


def encode_delta(seq: int, shape: tuple[int, int], rows, cols, values) -> bytes:
    """Encode an incremental update: K changed cells and their new BIT_* values."""
    n_rows, n_cols = (int(v) for v in shape)
    _check_dims(n_rows, n_cols)
    r = np.asarray(rows).ravel()
    c = np.asarray(cols).ravel()
    v = np.asarray(values).ravel()
    if not (r.shape == c.shape == v.shape):
        raise ValueError(f"rows {r.shape}, cols {c.shape}, values {v.shape} must match")
    if r.size and (r.min() < 0 or r.max() >= n_rows or c.min() < 0 or c.max() >= n_cols):
        raise ValueError("delta cell index outside the map")
    if v.size and (v.min() < 0 or v.max() > 7):
        raise ValueError("delta values must be BIT_* flags in 0..7")
    if r.size > 1 and np.unique(r.astype(np.int64) * n_cols + c).size != r.size:
        raise ValueError("delta names the same cell twice")
    if not (0 <= seq < 1 << 64):
        raise ValueError(f"seq must be a u64, got {seq}")
    body = b"".join([
        _header(KIND_DELTA, n_rows),
        _DELTA.pack(n_cols, int(seq), r.size),
        r.astype("<u4").tobytes(), c.astype("<u4").tobytes(), v.astype("u1").tobytes(),
    ])
    return body + _CRC.pack(zlib.crc32(body))


def _open(data: bytes, want_kind: int | None) -> tuple[int, int, memoryview]:
    """Validate header and CRC; returns (kind, rows, body-without-crc)."""
    mv = memoryview(bytes(data))
    if len(mv) < _HDR.size + _CRC.size:
        raise LengthError(f"message of {len(mv)} bytes is shorter than header + crc ({_HDR.size + _CRC.size})")
    magic, version, kind, flags, rows = _HDR.unpack_from(mv, 0)
    if magic != MAGIC:
        raise BadMagicError(f"bad magic {bytes(magic)!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise UnsupportedVersionError(f"MAPWIRE version {version} not supported (this is v{VERSION})")
    if kind not in (KIND_SNAPSHOT, KIND_DELTA):
        raise BadKindError(f"unknown message kind {kind}")
    if want_kind is not None and kind != want_kind:
        raise BadKindError(f"expected kind {want_kind}, got {kind}")
    (crc,) = _CRC.unpack_from(mv, len(mv) - _CRC.size)
    body = mv[: len(mv) - _CRC.size]
    if zlib.crc32(body) != crc:
        raise ChecksumError("CRC-32 mismatch")
    if flags != 0:
        raise MapWireError(f"reserved flags must be 0 in v1, got {flags:#x}")
    if not 1 <= rows <= MAX_DIM:
        raise LengthError(f"rows {rows} outside [1, {MAX_DIM}]")
    return kind, rows, body


def peek_kind(data: bytes) -> int:
    """KIND_SNAPSHOT or KIND_DELTA after validating header and CRC."""
    return _open(data, None)[0]


def decode_snapshot(data: bytes) -> Snapshot:
    _, rows, body = _open(data, KIND_SNAPSHOT)
    off = _HDR.size
    if len(body) < off + _SNAP.size:
        raise LengthError("snapshot truncated inside its header")
    cols, cell, ox, oy, seq, n_layers = _SNAP.unpack_from(body, off)
    off += _SNAP.size
    if not 1 <= cols <= MAX_DIM:
        raise LengthError(f"cols {cols} outside [1, {MAX_DIM}]")
    if not (np.isfinite(cell) and cell > 0) or not (np.isfinite(ox) and np.isfinite(oy)):
        raise MapWireError(f"bad geometry: cell_size {cell}, origin ({ox}, {oy})")
    if n_layers != 3:
        raise LayerError(f"v1 snapshots carry 3 layers, got {n_layers}")
    nbits = rows * cols
    nbytes = (nbits + 7) // 8
    layers = []
    for want in range(3):
        if len(body) < off + _LAYER.size:
            raise LengthError(f"snapshot truncated before layer {want}")
        lid, zlen = _LAYER.unpack_from(body, off)
        off += _LAYER.size
        if lid != want:
            raise LayerError(f"layer {want} expected, got id {lid}")
        if len(body) < off + zlen:
            raise LengthError(f"layer {lid}: zlen {zlen} runs past the end")
        d = zlib.decompressobj()
        try:
            raw = d.decompress(bytes(body[off:off + zlen]), nbytes)
        except zlib.error as e:
            raise LayerError(f"layer {lid}: zlib error: {e}") from None
        if len(raw) != nbytes or d.unconsumed_tail or not d.eof:
            raise LayerError(f"layer {lid}: decompresses to the wrong size (want {nbytes} bytes)")
        off += zlen
        bits = np.unpackbits(np.frombuffer(raw, dtype=np.uint8), count=nbits, bitorder="big")
        layers.append(bits.reshape(rows, cols))
    if off != len(body):
        raise LengthError(f"{len(body) - off} trailing bytes after the last layer")
    return Snapshot(seq=seq, cell_size_m=cell, origin_x_m=ox, origin_y_m=oy,
                    rock=layers[0], mine=layers[1], swept=layers[2])


def decode_delta(data: bytes) -> Delta:
    _, rows, body = _open(data, KIND_DELTA)
    off = _HDR.size
    if len(body) < off + _DELTA.size:
        raise LengthError("delta truncated inside its header")
    cols, seq, count = _DELTA.unpack_from(body, off)
    off += _DELTA.size
    if not 1 <= cols <= MAX_DIM:
        raise LengthError(f"cols {cols} outside [1, {MAX_DIM}]")
    if len(body) - off != 9 * count:
        raise LengthError(f"delta of {count} cells needs {9 * count} bytes, has {len(body) - off}")
    r = np.frombuffer(body, dtype="<u4", count=count, offset=off).astype(np.uint32)
    c = np.frombuffer(body, dtype="<u4", count=count, offset=off + 4 * count).astype(np.uint32)
    v = np.frombuffer(body, dtype="u1", count=count, offset=off + 8 * count).copy()
    if count and (r.max() >= rows or c.max() >= cols):
        raise CellIndexError(f"delta cell outside {rows} x {cols}")
    if count and v.max() > 7:
        raise CellIndexError(f"delta value {int(v.max())} has undefined bits")
    if count > 1 and np.unique(r.astype(np.uint64) * cols + c).size != count:
        raise CellIndexError("delta names the same cell twice")
    return Delta(seq=seq, shape=(rows, cols), rows=r, cols=c, values=v)


def decode(data: bytes) -> Snapshot | Delta:
    """Decode either kind."""
    return decode_snapshot(data) if peek_kind(data) == KIND_SNAPSHOT else decode_delta(data)


def apply_delta(rock: np.ndarray, mine: np.ndarray, swept: np.ndarray, seq: int, delta: Delta) -> int:
    """Apply ``delta`` in place to a subscriber's layers at ``seq``; returns the new seq.

    A delta with ``delta.seq <= seq`` is a duplicate and is ignored (returns seq);
    ``delta.seq > seq + 1`` raises SequenceError (a gap: fetch a snapshot).
    """
    if rock.shape != tuple(delta.shape):
        raise SequenceError(f"delta for a {delta.shape} map applied to {rock.shape}")
    if delta.seq <= seq:
        return seq
    if delta.seq != seq + 1:
        raise SequenceError(f"gap: map at seq {seq}, delta is seq {delta.seq}")
    r, c, v = delta.rows.astype(np.intp), delta.cols.astype(np.intp), delta.values
    rock[r, c] = (v & BIT_ROCK) != 0
    mine[r, c] = (v & BIT_MINE) != 0
    swept[r, c] = (v & BIT_SWEPT) != 0
    return delta.seq
