"""``Signing.check`` of many frames at once: the verdicts, the streams' timestamps and ours exactly as
checking the frames one by one in their order (protocols.codec.signing), the SHA-256 of every signed
frame in one C call (:func:`signatures`: protocols/codec/_mavsign.c, hashlib per frame where it was not
built) and the rest (signature compare, timestamps, streams, replay and age checks) in numpy; and the
signature blocks of many frames to send (:func:`sign_rows`, :func:`signed_frames`).

Why the sequential verdicts can be computed without a loop (``Signing.check``'s state changes only on
an accepted frame: its stream's last timestamp and ours move up to its timestamp):

* Our timestamp before frame j is the max of the initial one and of the timestamps of the earlier
  frames with a good signature: a good-signature frame refused as ``replayed`` has a timestamp not above
  its stream's last, itself not above ours (every stored timestamp was ours once; checked: when a
  stream of the batch holds one above ours, :func:`verdicts` answers None and the caller goes one by
  one); one refused as ``old_timestamp`` is a minute below ours.
* A stream known before the batch: frame j is accepted iff its timestamp is above the stored one and
  above every earlier good-signature timestamp of its stream (the refused ones are not above the
  stream's last at their time, so they change no max).
* A new stream: its good-signature frames are refused ``old_timestamp`` while their timestamp is more
  than NEW_STREAM_MAX_AGE behind ours; the first that is not is accepted; from then on the stream is
  known and the rule above holds (the old ones before it are below it: they change no max).
* Unsigned frames (incompat_flags without 0x01): ``unsigned`` when required and not of an allowed id,
  else accepted; nothing moves. MAVLink 1 frames are never walked (the caller's frames are MAVLink 2).

tests/test_signing_batch.py checks the verdicts and the state against ``Signing.check`` one by one on
arbitrary frames (other keys, altered bytes, replays, reordering, old and new streams, unsigned
frames, several spaces), and that a replay check that ignores the earlier frames of the batch fails.
"""

from __future__ import annotations

from collections.abc import Sequence
from hashlib import sha256
from itertools import repeat

import numpy as np

from .frame_run import FrameRun
from .signing import DROP_REASONS, INT_SPACES, NEW_STREAM_MAX_AGE, Signing, stream_key

try:
    from ._mavsign import signatures as _c_signatures
except ImportError:  # not built (no C compiler or OpenSSL headers at install): hashlib, the same bytes
    _c_signatures = None
#: how a batch's SHA-256s are made: "openssl-c" (protocols/codec/_mavsign.c) or "hashlib"
SHA256_BATCH = "hashlib" if _c_signatures is None else "openssl-c"

#: verdict codes: 0 accepted, k + 1 = DROP_REASONS[k]
UNSIGNED, BAD_SIGNATURE, REPLAYED, OLD_TIMESTAMP = (1 + DROP_REASONS.index(r) for r in DROP_REASONS)
_TS_MAX = (1 << 48) - 1
_SIX = np.arange(6)
_TS_BYTES = np.array([1 << (8 * i) for i in range(6)], dtype=np.int64)


def signatures(key: bytes, buf, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(N, 6) uint8: the first 6 bytes of SHA-256(key + buf[starts[i]:starts[i] + lengths[i]]) (``buf``:
    bytes or a uint8 array), in one C loop over OpenSSL (protocols/codec/_mavsign.c) when it was built,
    else one hashlib call per frame (the same bytes; :data:`SHA256_BATCH` says which)."""
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    lengths = np.ascontiguousarray(lengths, dtype=np.int64)
    if _c_signatures is not None:
        out = _c_signatures(key, buf, starts, lengths)
    else:
        out = _py_signatures(key, buf, starts, lengths)
    return np.frombuffer(out, dtype=np.uint8).reshape(starts.size, 6)


def _py_signatures(key: bytes, buf, starts: np.ndarray, lengths: np.ndarray) -> bytes:
    """What ``_mavsign.signatures`` returns, with hashlib (also its reference in tests/test_mavsign.py)."""
    mv = memoryview(buf).cast("B")
    if starts.size != lengths.size:
        raise ValueError(f"starts has {starts.size} values, lengths {lengths.size}")
    if starts.size and (starts.min() < 0 or lengths.min() < 0 or (starts + lengths).max() > len(mv)):
        raise ValueError(f"a frame is outside the {len(mv)}-byte buffer")
    return b"".join([sha256(key + mv[s: s + n]).digest()[:6] for s, n in zip(starts.tolist(), lengths.tolist())])


def good_signatures(key: bytes, buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """(N,) bool: the signed frames ``buf[starts[i]:ends[i]]`` (signature block included) whose last 6
    bytes are the first 6 of SHA-256(key + the rest of the frame), as ``Signing.check``'s compare."""
    if len(starts) == 0:
        return np.zeros(0, dtype=bool)
    mac = signatures(key, buf, starts, ends - starts - 6)
    return (mac == buf[ends[:, None] - 6 + _SIX]).all(axis=1)


def _stream_ids(spaces, link_id: np.ndarray, src: np.ndarray, comp: np.ndarray):
    """(stream number per frame, the streams' keys as ``Signing.streams`` has them (``stream_key``),
    stream count). ``spaces``: per frame, a list of the codecs' spaces, or an int array of
    :func:`int_spaces` (a station's: then each frame's stream code is its key)."""
    if isinstance(spaces, np.ndarray):
        code = ((spaces.astype(np.int64, copy=False) * 256 + link_id) * 256 + src) * 256 + comp
        uniq, inv = np.unique(code, return_inverse=True)
        return inv.reshape(-1), uniq.tolist(), uniq.size
    sid: dict = {}  # one number per distinct stream_key space (the keys' own equality)
    space_n = np.fromiter((sid.setdefault(stream_key(s, 0, 0, 0), len(sid)) for s in spaces), dtype=np.int64,
                          count=len(spaces))
    code = ((space_n * 256 + link_id) * 256 + src) * 256 + comp
    uniq, first, inv = np.unique(code, return_index=True, return_inverse=True)
    keys = list(map(stream_key, [spaces[i] for i in first.tolist()], link_id[first].tolist(), src[first].tolist(),
                    comp[first].tolist()))
    return inv.reshape(-1), keys, uniq.size


def int_spaces(spaces: list) -> np.ndarray | None:
    """``spaces`` (one per codec) as an int array when every one is an int in 0 .. INT_SPACES - 1 (then a
    frame's stream code is its ``stream_key``), else None."""
    if not all(type(s) is int and 0 <= s < INT_SPACES for s in spaces):
        return None
    return np.array(spaces, dtype=np.int64).reshape(-1)


def _prefix_max_in_groups(g: np.ndarray, ts: np.ndarray) -> np.ndarray:
    """(N,) per frame: the max ts of the earlier frames of its group (-1 for the first); ``g`` sorted."""
    n = g.size
    by_ts = np.argsort(ts, kind="stable")
    rank = np.empty(n, dtype=np.int64)
    rank[by_ts] = np.arange(n)  # ts -> rank: the same order, and g * n + rank cannot overflow
    v = np.maximum.accumulate(g * n + rank)  # g sorted: a group's values are above every earlier group's
    out = np.full(n, -1, dtype=np.int64)
    same = np.flatnonzero(g[1:] == g[:-1]) + 1
    out[same] = ts[by_ts[v[same - 1] - g[same] * n]]
    return out


def _ours_before(t: np.ndarray, t0: int) -> np.ndarray:
    """Our timestamp before each good-signature frame: the max of ``t0`` and the earlier ones' ``t``."""
    ours = np.empty(t.size, dtype=np.int64)
    ours[0] = t0
    np.maximum(np.maximum.accumulate(t)[:-1], t0, out=ours[1:])
    return ours


def verdicts(sg: Signing, signed: np.ndarray, good: np.ndarray, ts: np.ndarray, link_id: np.ndarray,
             src: np.ndarray, comp: np.ndarray, mid: np.ndarray, spaces: list) -> np.ndarray | None:
    """The verdict codes (0 accepted, else 1 + DROP_REASONS index) of ``sg.check`` of N frames in this
    order (``signed``: the frame's incompat_flags say signed; ``good``: its signature is the key's; ``ts``,
    ``link_id``: its signature block; ``spaces``: its codec's stream space, a list, or an int array of
    ``int_spaces``), ``sg``'s streams and
    timestamp moved as those checks would. None (nothing moved) when a stream of the batch holds a
    timestamp above ours: the caller checks one by one."""
    n = signed.size
    code = np.zeros(n, dtype=np.int8)
    if sg.require and n:
        u = np.flatnonzero(~signed)  # (few: the ids ArduPilot sends unsigned)
        if u.size:
            allowed = np.isin(mid[u], np.fromiter(sg.allow_unsigned, dtype=np.int64, count=len(sg.allow_unsigned)))
            code[u[~allowed]] = UNSIGNED
    code[signed & ~good] = BAD_SIGNATURE
    g = np.flatnonzero(signed & good)
    if g.size == 0:
        return code
    sp = spaces[g] if isinstance(spaces, np.ndarray) else [spaces[i] for i in g.tolist()]
    stream, keys, m = _stream_ids(sp, link_id[g], src[g], comp[g])
    stored = np.fromiter(map(sg.streams.get, keys, repeat(-1)), dtype=np.int64, count=m)  # -1: a new stream
    t0 = sg.timestamp
    if stored.max() > t0:
        return None
    t = ts[g]
    ours = _ours_before(t, t0)
    o = np.argsort(stream, kind="stable")  # by stream, arrival order within
    so, to = stream[o], t[o]
    earlier = _prefix_max_in_groups(so, to)
    last = stored[so]
    new = last < 0
    young = to + NEW_STREAM_MAX_AGE >= ours[o]
    start = np.ones(so.size, dtype=bool)
    start[1:] = so[1:] != so[:-1]
    yn = young & new
    seen = np.cumsum(yn)
    base = np.maximum.accumulate(np.where(start, np.arange(so.size), 0))  # each frame's stream's first
    before = seen - yn - (seen[base] - yn[base])  # young frames of a new stream before this one
    ok = np.where(new, np.where(before == 0, young, to > earlier), to > np.maximum(last, earlier))
    v = np.where(ok, 0, np.where(new & (before == 0), OLD_TIMESTAMP, REPLAYED)).astype(np.int8)
    code[g[o]] = v
    acc = np.flatnonzero(ok)
    if acc.size:
        best = np.full(m, -1, dtype=np.int64)
        np.maximum.at(best, so[acc], to[acc])
        moved = np.flatnonzero(best >= 0)
        sg.streams.update(zip([keys[i] for i in moved.tolist()], best[moved].tolist()))
        top = int(best.max())
        if top > sg.timestamp:
            sg.timestamp = top
    return code


def frame_fields(key: bytes, buf: np.ndarray, starts: np.ndarray, ends: np.ndarray):
    """What :func:`verdicts` takes of the MAVLink 2 frames ``buf[starts[i]:ends[i]]``: (signed, good,
    ts, link_id, src, comp, mid), the signature fields 0 on unsigned frames."""
    h = buf[starts[:, None] + np.arange(10)].astype(np.int64)
    signed = (h[:, 2] & 1).astype(bool)
    good = np.zeros(starts.size, dtype=bool)
    ts = np.zeros(starts.size, dtype=np.int64)
    link_id = np.zeros(starts.size, dtype=np.int64)
    s = np.flatnonzero(signed)
    if s.size:
        e = ends[s]
        good[s] = good_signatures(key, buf, starts[s], e)
        ts[s] = buf[e[:, None] - 12 + np.arange(6)].astype(np.int64) @ _TS_BYTES
        link_id[s] = buf[e - 13]
    return signed, good, ts, link_id, h[:, 5], h[:, 6], h[:, 7] | h[:, 8] << 8 | h[:, 9] << 16


def _next_timestamps(t0: int, n: int) -> np.ndarray:
    """The timestamps of the next ``n`` frames signed from ``t0`` (``Signing.signature``: +1 each, 48 bits)."""
    return (t0 + np.arange(n, dtype=np.int64)) & _TS_MAX


def sign_rows(key: bytes, rows: np.ndarray, link_id, timestamps: np.ndarray) -> np.ndarray:
    """(N, L + 13) uint8: each frame of ``rows`` ((N, L) uint8, incompat_flags with IFLAG_SIGNED set)
    followed by its signature block, as ``Signing.signature`` makes it: ``link_id`` (one, or one per row),
    the 48-bit timestamp of the row (``timestamps``, masked to 48 bits), the first 6 bytes of
    SHA-256(key + frame + link id + timestamp) (:func:`signatures`, one call for all rows)."""
    n, length = rows.shape
    w = length + 7
    size = w + 6
    full = np.empty((n, size), dtype=np.uint8)  # frame | link_id | timestamp | signature
    full[:, :length] = rows
    full[:, length] = link_id
    ts = np.asarray(timestamps, dtype=np.int64) & _TS_MAX
    full[:, length + 1: w] = (ts[:, None] >> (8 * np.arange(6))).astype(np.uint8)
    full[:, w:] = signatures(key, full, np.arange(0, n * size, size), np.full(n, w))
    return full


def signed_frames(sg: Signing, rows: np.ndarray) -> Sequence[bytes]:
    """``[f + sg.signature(f) for f in frames]`` of the frames ``rows`` ((N, L) uint8, incompat_flags with
    IFLAG_SIGNED set), the same bytes and ``sg.timestamp`` advanced by N: the link ids, timestamps and
    signatures as one numpy block (:func:`sign_rows`), handed out as one ``FrameRun``."""
    n, length = rows.shape
    if n == 0:
        return []
    ts = _next_timestamps(sg.timestamp, n)
    sg.timestamp += n
    return FrameRun(sign_rows(sg.key, rows, sg.link_id, ts).tobytes(), length + 13)
