"""A whole inbox of plain datagrams decoded column-wise in one walk: every sample's leading run
of GLOBAL_POSITION_INT, HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED and SYS_STATUS frames, wherever
they sit in the sample (a heartbeat before the position, the slow streams after it), found frame
position by frame position over the concatenated bytes, the X.25 CRC checked per (type, payload
length) group with one table lookup per two bytes over the group, the fields read through
structured views. No Python per frame: the work per batch is O(frame positions x groups) numpy calls.

``walk(codecs, links, datas)`` returns what ``protocols.codec.batch.feed_streams`` returns
(per-sample event lists, a PositionBlock, a SlowBlock) with the same events in the same order and
the same codec counters as each codec's own ``feed`` (tests/test_batch_walk.py checks it against
the codecs and pymavlink on random inboxes). A sample's walk stops at the first frame it does not
take: another type (COMMAND_ACK, PARAM_VALUE, STATUSTEXT, ...), a second position, a signed or
cut frame, a bad CRC, a position the decoder refuses, junk. From there the sample's codec takes
over (``MavCodec.feed`` of the rest, which starts with its own fast path exactly where the walk
stopped), so whatever is not the common case is decoded and counted by the per-frame codec for
that sample only. Only for plain datagram codecs (no signing, no bytes held between feeds); the
caller (``feed_streams``) checks that.
"""

from __future__ import annotations

import operator

import numpy as np

from protocols.mavlink import fleet_v20 as _d
from protocols.records import joined_of

from . import batch_slow as bs
from .batch import _EMPTY, _GP_ROW, BATCH_MIN, PositionBlock, _slow_into, feed_streams, position_columns
from . import signing_batch as sgb
from .crc_rows import crc16_rows
from .row_gather import rows_at, windows
from .signing import DROP_REASONS

_GP = _d.MAVLink_global_position_int_message
POSITION = 4  # the kind of a GLOBAL_POSITION_INT row (after batch_slow's four)
_MIDS = [*bs._MIDS.tolist(), _GP.id]
_SIZES = np.array([*bs._SIZES.tolist(), _GP.unpacker.size, 0], dtype=np.int64)  # [-1]: not a kind taken
_EXTRA = [*bs._EXTRA, _GP.crc_extra]
_KIND_OF = np.full(256, -1, dtype=np.int64)  # msgid (< 256, high bytes 0) -> kind
for _k, _m in enumerate(_MIDS):
    assert _m < 256
    _KIND_OF[_m] = _k
_HDR = np.arange(10)
MAX_FRAMES = bs.MAX_FRAMES
#: [kind + 1, payload length]: a length the kind's decoder takes (1..its size; kind -1, not taken: none)
_LEN_OK = np.zeros((len(_MIDS) + 1, 256), dtype=bool)
for _k in range(len(_MIDS)):
    _LEN_OK[_k + 1, 1: _SIZES[_k] + 1] = True
#: plain datagram codecs: the whole batch in one columnar walk (False: ``feed_streams``, the positions
#: and the slow streams around them; kept for the comparison benches)
WALK = True
#: fewer samples than this: ``feed_streams`` (one by one below its own BATCH_MIN)
WALK_MIN = BATCH_MIN
#: signed walks: fewer frames than this between two samples' rests are checked one by one by their codecs
SIGNED_BATCH_MIN = 16
_SPACE = operator.attrgetter("signing_space")


def feed_inbox(codecs, links, datas, plain: bool | None = None, signed: bool = False, tally=None):
    """``feed_streams(codecs, links, datas)`` (same result form, same events and counters), as one
    columnar walk when every link of the batch has a plain datagram codec (``plain``: the caller
    knows that every codec of ``codecs`` is one, or is not; None: checked per batch), or (``signed``,
    the caller knows) every codec is a datagram codec that checks signatures with one shared Signing.
    ``tally``: a ``protocols.codec.tally.LinkTally`` of ``codecs`` (the walk's frames and events counted
    in it, read through the codecs' counters as before)."""
    if WALK and len(datas) >= WALK_MIN:
        if signed:
            return walk(codecs, links, datas, signed=True, tally=tally)
        if _all_plain(codecs, links) if plain is None else plain:
            return walk(codecs, links, datas, tally=tally)
    return feed_streams(codecs, links, datas)


def feed_many(codecs, links, datas, signed: bool = False) -> list[list]:
    """``[codecs[link].feed(data) for link, data in zip(links, datas)]`` through :func:`feed_inbox`:
    the events put back in their places (for the equivalence tests)."""
    out, block, slow = feed_inbox(codecs, links, datas, signed=signed)
    out = [list(evs) if evs is _EMPTY else evs for evs in out]
    if slow is not None:
        _slow_into(out, slow, block)
    elif block is not None:
        for k, ev in zip(block.order.tolist(), block.events()):
            out[k] = [ev, *out[k]]
    return out


def _all_plain(codecs, links) -> bool:
    """Every link of the batch has a plain datagram codec (no signing, the fast path). (A datagram
    codec never holds bytes between two feeds: ``Receiver.feed`` drops a cut frame's rest.)"""
    get = codecs.__getitem__
    return all(c.signing is None and c.datagrams and c.fast_path for c in map(get, set(links)))


def _frames(buf: np.ndarray, starts: np.ndarray, lens: np.ndarray, max_flags: int = 0):
    """The walk: frame headers position by position (cheap), then the CRC of every frame found, one
    group per (type, payload length) over all positions, then each sample cut at its first frame that
    fails. Returns (groups, cur): groups of ``(kind, samples, positions, frame starts, payload length,
    lead, frame lengths)`` (``lead``: before the sample's position; None for positions), ``cur[k]`` the
    bytes of sample k taken. ``max_flags`` 1: signed frames too (their signature is the caller's)."""
    n = len(lens)
    cur = np.zeros(n, dtype=np.int64)
    live = lens >= 12
    has_pos = np.zeros(n, dtype=bool)
    heads = windows(buf, 10)  # (a live sample has >= 12 bytes left: its header lies inside buf)
    found: list[tuple] = []  # per position: (samples, starts, kind, plen, before)
    for pos in range(MAX_FRAMES):
        idx = np.flatnonzero(live)
        if idx.size == 0:
            break
        c = cur[idx]
        p = starts[idx] + c
        rem = lens[idx] - c
        h = heads[p]  # (uint8 header rows)
        plen = h[:, 1].astype(np.int64)
        kind = np.where((h[:, 8] | h[:, 9]) == 0, _KIND_OF[h[:, 7]], -1)
        hp = has_pos[idx]
        kind[(kind == POSITION) & hp] = -1  # a second position: the codec's
        flen = 12 + plen + 13 * (h[:, 2] == 1)
        ok = (h[:, 0] == 0xFD) & (h[:, 2] <= max_flags) & _LEN_OK[kind + 1, plen] & (rem >= flen)
        before = ~hp
        if not ok.all():
            live[idx[~ok]] = False
            idx, p, plen, kind, before, flen, c, rem = (idx[ok], p[ok], plen[ok], kind[ok], before[ok], flen[ok],
                                                        c[ok], rem[ok])
        found.append((idx, p, kind, plen, before, np.full(idx.size, pos, dtype=np.int64), flen))
        has_pos[idx[kind == POSITION]] = True
        cur[idx] = c + flen
        live[idx] = rem - flen >= 12
    if not found:
        return [], np.zeros(n, dtype=np.int64)
    smp, ps, kind, plen, before, fpos, flen = (np.concatenate(c) for c in zip(*found))
    fine = np.zeros(smp.size, dtype=bool)
    code = kind * 256 + plen
    sels = []
    for c in np.flatnonzero(np.bincount(code)).tolist():  # the (kind, length) groups
        k, length = divmod(c, 256)
        sel = np.flatnonzero(code == c)
        rows = rows_at(buf, ps[sel] + 1, 11 + length)  # header bytes 1..9, payload, CRC (inside the frame)
        got = rows[:, 9 + length].astype(np.uint16) | (rows[:, 10 + length].astype(np.uint16) << 8)
        f = crc16_rows(rows[:, : 9 + length], _EXTRA[k]) == got
        if k == POSITION:
            f &= _in_range(rows[:, 9: 9 + length], length)
        fine[sel] = f
        sels.append((k, length, sel))
    if not fine.all():  # cut each sample at its first refused frame: the rest is its codec's
        stop = np.full(n, MAX_FRAMES, dtype=np.int64)
        np.minimum.at(stop, smp[~fine], fpos[~fine])
        first = ~fine & (fpos == stop[smp])
        cur[smp[first]] = ps[first] - starts[smp[first]]
        keep = fpos < stop[smp]
    else:
        keep = fine
    groups = []
    for k, length, sel in sels:
        sel = sel[keep[sel]]
        if sel.size:
            groups.append((k, smp[sel], fpos[sel], ps[sel], length, None if k == POSITION else before[sel], flen[sel]))
    return groups, cur


def _payload(rows: np.ndarray, length: int, size: int) -> np.ndarray:
    """Payload bytes (N, length) padded with zeros to ``size`` (MAVLink 2 trailing-zero truncation)."""
    if length == size:
        return np.ascontiguousarray(rows)
    out = np.zeros((len(rows), size), dtype=np.uint8)
    out[:, :length] = rows[:, :size]
    return out


def _in_range(payload: np.ndarray, length: int) -> np.ndarray:
    """Positions the decoder accepts (lat, lon in range), as ``decode._global_position``."""
    v = _payload(payload, length, _GP_ROW.itemsize).view(_GP_ROW).reshape(-1)
    return ((v["lat"] >= -900_000_000) & (v["lat"] <= 900_000_000)
            & (v["lon"] >= -1_800_000_000) & (v["lon"] <= 1_800_000_000))


def _position_block(buf, groups, link_a):
    order, starts, pays = [], [], []
    for _, samples, _, ps, length, *_ in groups:
        order.append(samples)
        starts.append(ps)
        pays.append(_payload(rows_at(buf, ps + 10, length), length, _GP_ROW.itemsize))
    order, s, pay = np.concatenate(order), np.concatenate(starts), np.concatenate(pays)
    rank = np.argsort(order, kind="stable")
    order, s, pay = order[rank], s[rank], pay[rank]
    cols = position_columns(buf, s, pay.view(_GP_ROW).reshape(-1))
    return PositionBlock(order, link_a[order], *cols)


def _slow_block(buf, groups, link_a):
    """The slow rows as one SlowBlock (arrival order; ``lead``: before the sample's position), decoded
    one group per type (payload lengths per row)."""
    by_kind: dict[int, list] = {}
    for g in groups:
        by_kind.setdefault(g[0], []).append(g)
    gs = []
    for k, kg in by_kind.items():
        cols = [np.concatenate(c) for c in zip(*[(g[1], g[2], g[3], np.full(len(g[3]), g[4], dtype=np.int64), g[5])
                                                   for g in kg])]  # (samples, positions, starts, lengths, lead)
        gs.append((k, cols[0], cols[1], cols[2], cols[3], buf, cols[4]))
    return bs.decode_groups(gs, np.arange(len(link_a), dtype=np.int64), link_a)


def _count(codecs, taken: np.ndarray, invalid: np.ndarray | None) -> None:
    """Each link's codec counters of the frames taken (links ``taken``, one per frame), as ``_deliver``
    counts them: frames, and events or (links ``invalid``) invalid_value."""
    if taken.size == 0:
        return
    frames = np.bincount(taken)
    links = np.flatnonzero(frames)
    got = frames[links]
    if invalid is None or invalid.size == 0:
        get = codecs.__getitem__
        for codec, c in zip(map(get, links.tolist()), got.tolist()):
            n = codec._n
            n["frames"] += c
            n["events"] += c
        return
    bad = np.bincount(invalid, minlength=frames.size)[links]
    for link, c, b in zip(links.tolist(), got.tolist(), bad.tolist()):
        n = codecs[link]._n
        n["frames"] += c
        n["events"] += c - b
        if b:
            n["invalid_value"] += b


def walk(codecs, links, datas, signed: bool = False, tally=None):
    """``feed_streams`` of a batch of plain datagram codecs (see the module docstring): (per-sample
    event lists of what the codecs decoded after the walk, PositionBlock or None, SlowBlock or None).
    ``signed``: the codecs check signatures (one shared ``Signing``): signed and plain frames are
    walked alike, then each frame's signature is checked by its codec in arrival order, between the
    samples' own codec feeds (the replay windows and our timestamp are order dependent). ``tally``: see
    :func:`feed_inbox`."""
    n = len(datas)
    joined, starts, lens = joined_of(datas)  # (datagrams left in their host samples: those buffers, no copy)
    buf = np.frombuffer(joined, dtype=np.uint8)
    link_a = np.asarray(links, dtype=np.int64)
    groups, cur = _frames(buf, starts, lens, int(signed)) if buf.size else ([], np.zeros(n, dtype=np.int64))
    out: list = [_EMPTY] * n  # no events past the walk (one shared empty tuple)
    rest = np.flatnonzero(cur < lens).tolist()
    if signed:
        groups = _signatures(codecs, links, datas, joined, buf, groups, cur, rest, out,
                             tally.spaces if tally is not None and tally.codecs is codecs else False)
    else:
        for k in rest:
            c = int(cur[k])
            out[k] = codecs[links[k]].feed(datas[k][c:] if c else datas[k])
    pos_g = [g for g in groups if g[0] == POSITION]
    slow_g = [g for g in groups if g[0] != POSITION]
    block = _position_block(buf, pos_g, link_a) if pos_g else None
    slow = _slow_block(buf, slow_g, link_a) if slow_g else None
    taken = [b.links for b in (block, slow) if b is not None]
    if taken:
        invalid = None if slow is None or slow.valid.all() else slow.links[~slow.valid]
        if tally is not None and tally.codecs is codecs:
            tally.add(np.concatenate(taken), invalid)
        else:
            _count(codecs, np.concatenate(taken), invalid)
    return out, block, slow


def _signatures(codecs, links, datas, joined: bytes, buf, groups, cur, rest, out, spaces=False) -> list:
    """Every walked frame's signature checked in arrival order (refused frames counted by their codec as
    ``_signature_drop`` counts them), each sample's codec feed of its rest (``rest``: samples, into
    ``out``) after its walked frames; returns the groups without the refused frames. The frames between
    two rests are checked together (``signing_batch``: the verdicts of the checks one by one), or one by
    one by their codec when fewer than SIGNED_BATCH_MIN. ``spaces``: the codecs' ``int_spaces`` when the
    caller has them (a LinkTally's), False: made here."""
    if not groups:
        for k in rest:
            out[k] = codecs[links[k]].feed(datas[k][int(cur[k]):])
        return groups
    smp = np.concatenate([g[1] for g in groups])
    fpos = np.concatenate([g[2] for g in groups])
    ps = np.concatenate([g[3] for g in groups])
    fl = np.concatenate([g[6] for g in groups])
    mid = np.concatenate([np.full(len(g[1]), _MIDS[g[0]], dtype=np.int64) for g in groups])
    order = np.lexsort((fpos, smp))
    drop = np.zeros(smp.size, dtype=bool)
    so = smp[order]
    cuts = np.searchsorted(so, rest, side="right").tolist()  # a sample's rest after its own frames
    sg = codecs[links[0]].signing
    fields = sgb.frame_fields(sg.key, buf, ps[order], (ps + fl)[order]) if so.size >= SIGNED_BATCH_MIN else None
    lo = np.asarray(links, dtype=np.int64)[so]
    a = 0
    for r, c in zip([*rest, None], [*cuts, so.size]):
        if c > a:
            drop[order[a:c]] = _checked(codecs, links, joined, fields, order[a:c], so[a:c], lo[a:c], ps, fl, mid, a, sg,
                                        spaces)
            a = c
        if r is not None:
            out[r] = codecs[links[r]].feed(datas[r][int(cur[r]):])
    if not drop.any():
        return groups
    kept, at = [], 0
    for g in groups:
        keep = ~drop[at: at + len(g[1])]
        at += len(g[1])
        if keep.any():
            kept.append((g[0], g[1][keep], g[2][keep], g[3][keep], g[4], None if g[5] is None else g[5][keep],
                         g[6][keep]))
    return kept


def _checked(codecs, links, joined: bytes, fields, sel, samples, lk, ps, fl, mid, at: int, sg,
             by_link=False) -> np.ndarray:
    """Refused (bool per frame) of the walked frames ``sel`` (arrival order; ``samples``, ``lk``: theirs and
    their links; ``fields``:
    ``signing_batch.frame_fields`` of all the walked frames in arrival order, from ``at`` on for these),
    counted by their codecs. ``by_link``: the codecs' ``int_spaces`` (False: made here)."""
    code = None
    if fields is not None and sel.size >= SIGNED_BATCH_MIN:
        if by_link is False:
            by_link = sgb.int_spaces(list(map(_SPACE, codecs))) if isinstance(codecs, list) else None  # a station's
        spaces = list(map(_SPACE, map(codecs.__getitem__, lk.tolist()))) if by_link is None else by_link[lk]
        code = sgb.verdicts(sg, *(f[at: at + sel.size] for f in fields), spaces)
    if code is None:  # one by one, by the codecs
        return np.fromiter((codecs[links[k]]._signature_drop(joined[a:e], joined[a + 5], joined[a + 6], m)
                            for k, a, e, m in zip(samples.tolist(), ps[sel].tolist(), (ps + fl)[sel].tolist(),
                                                  mid[sel].tolist())), dtype=bool, count=sel.size)
    refused = code > 0
    if refused.any():
        for i in np.flatnonzero(refused).tolist():
            n = codecs[int(lk[i])]._n
            n["frames"] += 1
            n[DROP_REASONS[code[i] - 1]] += 1
    return refused
