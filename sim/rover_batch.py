"""The rovers' receive path for a whole inbox at once (issue 15, item 2).

At 1000 rovers a sim process gets one setpoint per rover and tick, each its own
Zenoh sample on the rover's down key. One by one (``RoverFleet.receive``) each
costs a codec ``feed``, an event object, the mode table and a dozen numpy scalar
writes. Here the samples that are exactly one canonical speed + turn-rate setpoint
on a rover's own link (``protocols.codec.batch.setpoint_frames``: numpy over the
joined bytes, CRC column-wise) are applied to the fleet's arrays in one go; every
other sample (commands, signing setup, junk, other shapes) goes through
``RoverFleet.receive`` in arrival order, and the setpoints before it are applied
first. Same state, same counters, same receipts as feeding the samples one by one
(tests/test_sim_rover_batch.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from protocols import profile as P
from protocols.codec.batch import setpoint_frames
from sim.rover_modes import Action, Input, transition

#: fewer samples than this: one by one (the numpy pass costs about as much as ~10 setpoints)
BATCH_MIN = 16
_SP_ID = P.MSG_ID_SET_POSITION_TARGET_LOCAL_NED


def _setpoint_table() -> None:
    """The vectorised apply relies on two facts of the mode table: a setpoint never changes
    a rover's (mode, armed), and it is taken exactly in GUIDED while armed."""
    for mode in P.RoverMode:
        for armed in (False, True):
            _, state, action = transition((mode, armed), Input.SETPOINT)
            assert state == (mode, armed), (mode, armed, state)
            assert (action is Action.TAKE_SETPOINT) == (mode is P.RoverMode.GUIDED and armed), (mode, armed)


_setpoint_table()


def receive_many(fleet, vias: Sequence[int], datas: Sequence[bytes], now_s: float, min_batch: int = BATCH_MIN) -> list:
    """``[out for via, data in zip(vias, datas) for out in fleet.receive(data, now_s, via=via)]``
    for samples on the rovers' own links (``via`` = sysid), with the canonical setpoints
    applied column-wise. Faults on, or fewer than ``min_batch`` samples: one by one."""
    out: list = []
    if fleet.faults.any or len(datas) < min_batch:
        for via, data in zip(vias, datas):
            out += fleet.receive(data, now_s, via=via)
        return out
    mask, signed, cols = setpoint_frames(datas)
    if cols is None:
        for via, data in zip(vias, datas):
            out += fleet._process(data, now_s, via)
        return out
    src, comp, target, stamp, vx, yr = (c.tolist() for c in cols)
    index, link = fleet._index, fleet._link
    pend_i: list[int] = []  # rover index, row in cols: the fast setpoints not applied yet
    pend_k: list[int] = []
    k = -1
    for via, data, fast, sig in zip(vias, datas, mask.tolist(), signed.tolist()):
        if fast:
            k += 1
            i = index.get(via)
            codec = None if i is None or target[k] != via else link(via)
            # a datagram link's codec holds no bytes between feeds; signed on a link that signs, plain on one that does not
            if codec is not None and codec.datagrams and codec.fast_path and (codec.signing is not None) == sig:
                if sig and codec._signature_drop(data, src[k], comp[k], _SP_ID):
                    continue  # refused, counted by the codec
                n = codec._n
                n["frames"] += 1
                n["events"] += 1
                if fleet.has_target[i] and now_s - fleet.last_setpoint_s[i] > P.SETPOINT_TIMEOUT_S:
                    # as RoverFleet._on_setpoint: a timeout that passed since the last tick takes effect at
                    # its deadline before this setpoint (the ones before it in the batch applied first)
                    if pend_i:
                        _apply_setpoints(fleet, pend_i, pend_k, stamp, vx, yr, now_s)
                        pend_i, pend_k = [], []
                    fleet._advance(now_s, out)
                pend_i.append(i)
                pend_k.append(k)
                continue
        if pend_i:
            _apply_setpoints(fleet, pend_i, pend_k, stamp, vx, yr, now_s)
            pend_i, pend_k = [], []
        out += fleet._process(data, now_s, via)
    if pend_i:
        _apply_setpoints(fleet, pend_i, pend_k, stamp, vx, yr, now_s)
    return out


def _apply_setpoints(fleet, rover: list[int], rows: list[int], stamp: list[int], vx: list[float], yr: list[float],
                     now_s: float) -> None:
    """What ``RoverFleet._on_setpoint`` does for each (rover, decoded row) in order, at once:
    receipts for all, the target taken (last one wins) where the rover is GUIDED and armed."""
    room = fleet._max_receipts - len(fleet._receipts)
    if room > 0:
        sysids = fleet.sysids
        fleet._receipts.extend((int(sysids[i]), stamp[k], now_s) for i, k in zip(rover[:room], rows[:room]))
    ri = np.array(rover, dtype=np.int64)
    take = (fleet.mode[ri] == int(P.RoverMode.GUIDED)) & fleet.armed[ri]
    n_take = int(np.count_nonzero(take))
    fleet.stats["in_SETPOINT"] += len(rover)
    if n_take < len(rover):
        fleet.stats["setpoint_ignored"] += len(rover) - n_take
    if not n_take:
        return
    rk = np.array(rows, dtype=np.int64)[take]
    ri = ri[take]
    # the last setpoint of a rover in the batch wins, as one by one
    last = len(ri) - 1 - np.unique(ri[::-1], return_index=True)[1]
    ri, rk = ri[last], rk[last]
    fwd = np.asarray(vx)[rk]
    mpu = fleet.frame.metres_per_unit
    smax = fleet.limits.max_speed * mpu
    speed = np.abs(fwd)  # forward_m_s: |(vx, vy)| with the sign of vx (vy = 0 here)
    fwd = np.where(fwd < 0, -speed, speed)
    fleet.target_v[ri] = np.maximum(-smax, np.minimum(smax, fwd)) / mpu
    fleet.target_omega[ri] = -np.asarray(yr)[rk]
    fleet.has_target[ri] = True
    fleet.last_setpoint_s[ri] = now_s
    fleet.last_setpoint_stamp_ms[ri] = np.asarray(stamp, dtype=np.int64)[rk]
    fleet.stats["setpoint_taken"] += n_take


def position_frames(fleet, sel: np.ndarray, tb: int, lat, lon, vn, ve, yaw, min_batch: int = BATCH_MIN,
                    next_ts: dict | None = None) -> dict:
    """The GLOBAL_POSITION_INT frames due (``sel``: the (N, streams) mask ``_telemetry`` sends), packed
    from the arrays at once (protocols.codec.batch.pack_positions): rover index -> frame, the bytes and
    sequence numbers its encoder would give in ``_telemetry``'s order (its HEARTBEAT, if due, first).
    The caller advances the encoder's sequence when it sends one. Rovers that sign (every rover of the
    fleet with its own ``Signing``, one key): the frames signed in one block (signing_batch.sign_rows)
    with the timestamp each rover's ``Signing.signature`` would give them after its HEARTBEAT;
    ``next_ts`` (rover index -> the rover's timestamp after the frame) gets what the caller sets when it
    sends one. Rows the batch packer leaves out (headings under 2.56 deg, bad values), a fleet with
    some rovers signing and others not or with several keys, fewer than ``min_batch``: not here."""
    from protocols.codec.batch import pack_positions

    ri = np.flatnonzero(sel[:, 1])
    if ri.size < min_batch:
        return {}
    sgs = fleet.signing
    signing = [sg for sg in sgs if sg is not None and sg.sign_outgoing]
    if signing and (next_ts is None or len(signing) != len(sgs) or len({sg.key for sg in signing}) != 1
                    or len(set(map(id, signing))) != len(signing)):
        return {}
    encs = fleet._encoders
    if not all(encs[i].fast_path for i in ri.tolist()):
        return {}
    seqs = np.array([encs[i]._packer.seq for i in ri.tolist()], dtype=np.int64) + sel[ri, 0]
    ok, rows = pack_positions(fleet.sysids[ri], P.AUTOPILOT_COMPONENT_ID, seqs, tb, lat[ri], lon[ri],
                              fleet.frame.home_alt_m, vn[ri], ve[ri], yaw[ri], signed=bool(signing))
    kept = ri[ok].tolist()
    if not kept:
        return {}
    if signing:
        from protocols.codec.signing_batch import sign_rows

        rs = [sgs[i] for i in kept]
        ts = np.fromiter((sg.timestamp for sg in rs), dtype=np.int64, count=len(rs)) + sel[ri[ok], 0]
        link = np.fromiter((sg.link_id for sg in rs), dtype=np.int64, count=len(rs))
        rows = sign_rows(rs[0].key, rows, link, ts)
        next_ts.update(zip(kept, (ts + 1).tolist()))
    buf, size = rows.tobytes(), rows.shape[1]
    return dict(zip(kept, [buf[j: j + size] for j in range(0, len(kept) * size, size)]))
