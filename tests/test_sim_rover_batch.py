"""The sims' batched receive path (sim/rover_batch.py: a whole inbox of down samples, the
canonical setpoints decoded with numpy and applied column-wise) against feeding the same
samples one by one to ``RoverFleet.receive``: same state, counters, receipts and replies, on
random inboxes of setpoints of every shape, mode and arm commands between them (order
matters), junk, cut and corrupted frames, frames for other rovers, signed or not."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import profile as P
from protocols.codec import MavCodec, Signing
from sim.rover_batch import receive_many
from sim.rover_endpoint import RoverFleet

KEY = bytes(range(1, 33))
SYSIDS = (1, 2, 3)
f32ish = st.one_of(st.floats(-60, 60, width=32), st.sampled_from([0.0, -0.0, 50.0, -50.0, 13.0, float("nan")]),
                   st.floats(width=32))


@st.composite
def sample(draw):
    """(via, make(gcs, target) -> bytes, signer, damage): mostly one canonical setpoint on a
    rover's own link, else commands, other shapes, cut or corrupted frames, replays."""
    via = draw(st.sampled_from(SYSIDS))
    kind = draw(st.integers(0, 15))
    target = via if draw(st.integers(0, 6)) else draw(st.sampled_from([0, 1, 2, 3, 9]))
    if kind == 0:
        mode = draw(st.sampled_from([P.RoverMode.GUIDED, P.RoverMode.HOLD]))
        make = lambda g: g.do_set_mode(target_system=target, mode=mode)  # noqa: E731
    elif kind == 1:
        arm = draw(st.booleans())
        make = lambda g: g.arm(target_system=target, arm=arm)  # noqa: E731
    elif kind == 2:  # any shape: other masks, frames, vy, NaN, beyond the bounds
        fields = dict(
            target_system=target, type_mask=draw(st.sampled_from([P.SPEED_TURN_RATE_TYPE_MASK, 0x5C0, 0xFFF, 0])),
            coordinate_frame=draw(st.sampled_from([P.MAV_FRAME_BODY_NED, 1, 0, 3])), vx=draw(f32ish),
            vy=draw(st.sampled_from([0.0, 1.0])), vz=draw(st.sampled_from([0.0, -1.0])), yaw_rate=draw(f32ish),
            time_boot_ms=draw(st.integers(0, 2**32 - 1)))
        make = lambda g: g.position_target_raw(**fields)  # noqa: E731
    else:
        fwd, yr, ms = draw(st.floats(-50, 50)), draw(st.floats(-3, 3)), draw(st.integers(0, 2**32 - 1))
        make = lambda g: g.setpoint(target_system=target, forward_m_s=fwd, yaw_rate_rad_s=yr, time_boot_ms=ms)  # noqa: E731
    # the link's own kind of frame mostly (plain, or signed with the fleet's key), else the other kind or another key
    signer = draw(st.sampled_from(["own"] * 6 + ["plain", "key", "other_key", "replay"]))
    damage = draw(st.integers(0, 11))
    return via, make, signer, damage, draw(st.integers(0, 255)), draw(st.integers(1, 255))


def build(batch, signing: bool) -> tuple[list[int], list[bytes]]:
    """The samples' bytes from three ground stations: plain, signed with the fleet's key, another key."""
    gcs = {name: MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg)
           for name, sg in (("plain", None), ("key", Signing(KEY, timestamp=1000)),
                            ("other_key", Signing(bytes(range(2, 34)), timestamp=1000)))}
    vias, datas, sent = [], [], []
    for via, make, signer, damage, pos, flip in batch:
        if signer == "replay" and sent:
            data = sent[pos % len(sent)]
        else:
            name = ("key" if signing else "plain") if signer in ("own", "replay") else signer
            data = make(gcs[name])
            sent.append(data)
        if damage == 0:  # a flipped byte
            k = pos % len(data)
            data = data[:k] + bytes([data[k] ^ flip]) + data[k + 1:]
        elif damage == 1:
            data = data[: pos % len(data)]
        elif damage == 2:
            data += data
        vias.append(via)
        datas.append(data)
    return vias, datas


def fleet(signing: bool) -> RoverFleet:
    f = RoverFleet(SYSIDS, [(0, 0, 0), (5, 0, 0), (10, 0, 0)], now_s=0.0, signing_key=KEY if signing else None)
    f.mode[:] = [int(P.RoverMode.GUIDED), int(P.RoverMode.HOLD), int(P.RoverMode.GUIDED)]
    f.armed[:] = [True, False, True]
    return f


def state(f: RoverFleet, out) -> tuple:
    arrays = [f.mode, f.armed, f.has_target, f.target_v, f.target_omega, f.last_setpoint_s, f.last_setpoint_stamp_ms,
              f.x, f.y, f.theta, f.v]
    return ([a.tolist() for a in arrays], dict(+f.stats), f.link_counters(), f.drain_receipts().tolist(),
            f.drain_timeouts(), out)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batches=st.lists(st.lists(sample(), max_size=12), min_size=1, max_size=3), signing=st.booleans(),
       gaps=st.lists(st.sampled_from([1.0, 2.5, 4.0]), min_size=3, max_size=3))
def test_receive_many_matches_receive_one_by_one(batches, signing, gaps):
    """Gaps of 4 s between batches (no tick between them): a rover's setpoint timeout passes before a
    batch's setpoint, and takes effect at its deadline first, in both paths."""
    one, many = fleet(signing), fleet(signing)
    now_s = 0.0
    for k, batch in enumerate(batches):
        now_s += gaps[k]
        vias, datas = build(batch, signing)
        out_one = [o for via, data in zip(vias, datas) for o in one.receive(data, now_s, via=via)]
        out_many = receive_many(many, vias, datas, now_s, min_batch=1)
        assert state(many, out_many) == state(one, out_one)


def test_the_fast_path_takes_a_tick_of_setpoints():
    """The canonical setpoints of a tick are applied by the batch path (not handed one by one
    to the codec's own path): the codec's fast decoder is never called, and the values hold."""
    f = fleet(False)
    gcs = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID)
    datas = [gcs.setpoint(target_system=s, forward_m_s=2.0 * s, yaw_rate_rad_s=-0.1 * s, time_boot_ms=7) for s in SYSIDS]
    for s in SYSIDS:
        f._link(s).feed = None  # any call to the one-by-one path would fail
    receive_many(f, list(SYSIDS) * 6, datas * 6, 2.0, min_batch=1)
    np.testing.assert_array_equal(f.has_target, [True, False, True])  # rover 2 is in HOLD, disarmed
    np.testing.assert_allclose(f.target_v[[0, 2]], [2.0, 6.0])
    np.testing.assert_allclose(f.target_omega[[0, 2]], [0.1, 0.3], rtol=1e-6)
    assert f.stats["setpoint_taken"] == 12 and f.stats["setpoint_ignored"] == 6
    assert len(f.drain_receipts()) == 18


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(16, 40), signed=st.booleans())
def test_telemetry_positions_packed_at_once_are_the_frames_one_by_one(seed, n, signed):
    """GLOBAL_POSITION_INT of the rovers due, packed from the arrays (sim.rover_batch.position_frames):
    the same bytes (sequence numbers included, HEARTBEAT first when due) as packing them one by one,
    headings near north (a shorter frame, packed one by one) and moving rovers included; ``signed``:
    every rover signing (the signature blocks, their timestamps after the HEARTBEAT's, and each rover's
    signing timestamp afterwards the same as one by one)."""
    import sim.rover_endpoint as ep

    rng = np.random.default_rng(seed)
    starts = np.c_[rng.uniform(-100, 100, n), rng.uniform(-100, 100, n), rng.choice([0.0, 0.01, -0.01, 1.0, 3.0], n)]
    key = bytes(range(32)) if signed else None
    fleets = [RoverFleet(list(range(1, n + 1)), starts, now_s=0.0, intervals_s={P.MSG_ID_GLOBAL_POSITION_INT: 0.1},
                         signing_key=key) for _ in range(2)]
    v, w = rng.uniform(-2, 5, n), rng.uniform(-0.3, 0.3, n)
    for f in fleets:
        f.mode[:], f.armed[:], f.has_target[:] = int(P.RoverMode.GUIDED), True, True
        f.target_v[:], f.target_omega[:], f.last_setpoint_s[:] = v, w, 1e9
    real = ep.position_frames
    outs = []
    try:
        for k, f in enumerate(fleets):
            ep.position_frames = real if k == 0 else (lambda *a, **kw: {})
            outs.append([f.tick(0.05 * j) for j in range(1, 40)])
    finally:
        ep.position_frames = real
    assert outs[0] == outs[1]
    assert sum(len(o) for o in outs[0]) > 20 * n  # positions at 10 Hz (and the other streams) were sent
    if signed:
        assert [sg.timestamp for sg in fleets[0].signing] == [sg.timestamp for sg in fleets[1].signing]
        assert all(f[2] & 1 for o in outs[0] for _, f in o)  # every frame sent is signed
