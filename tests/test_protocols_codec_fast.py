"""The codec's fast path (struct + pymavlink's CRC for HEARTBEAT,
GLOBAL_POSITION_INT, SET_POSITION_TARGET_LOCAL_NED, ATTITUDE, LOCAL_POSITION_NED,
SYS_STATUS; the whole tick's setpoints from one array) against the pymavlink
parser: random valid frames of those types (and others, signed ones, truncated
payloads) interleaved with junk, fed as datagrams and as a byte stream, must
give identical events and identical counters."""

from __future__ import annotations

import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import profile as P
from protocols.codec import GlobalPosition, Heartbeat, MavCodec, PositionTargetLocalNed
from protocols.mavlink import fleet_v20 as _d

u8 = st.integers(0, 255)
u16 = st.integers(0, 65535)
u32 = st.integers(0, 2**32 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
# float32-representable values, NaN/inf included (pymavlink packs them as is)
f32 = st.one_of(st.floats(width=32, allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1.0, -2.5]))
small = st.sampled_from([0, 1, 2, 7, 255])  # sysids/targets that hit the accepted set sometimes

heartbeat = st.builds(_d.MAVLink_heartbeat_message, u8, u8, u8, u32, u8, u8)
global_pos = st.builds(_d.MAVLink_global_position_int_message, u32, i32, i32, i32, i32, i16, i16, i16,
                       st.one_of(u16, st.sampled_from([0, 35999, 36000, 65535])))
setpoint = st.builds(
    _d.MAVLink_set_position_target_local_ned_message, u32, small, u8, u8,
    st.one_of(u16, st.just(P.SPEED_TURN_RATE_TYPE_MASK)), f32, f32, f32, f32, f32, f32, f32, f32, f32, f32, f32)
attitude = st.builds(_d.MAVLink_attitude_message, u32, f32, f32, f32, f32, f32, f32)
local_pos = st.builds(_d.MAVLink_local_position_ned_message, u32, f32, f32, f32, f32, f32, f32)
sys_status = st.builds(_d.MAVLink_sys_status_message, u32, u32, u32, u16, u16, i16, st.integers(-128, 127), u16, u16,
                       u16, u16, u16, u16, st.one_of(st.just(0), u32), st.one_of(st.just(0), u32),
                       st.one_of(st.just(0), u32))
others = st.one_of(
    attitude, local_pos, sys_status,
    st.builds(_d.MAVLink_command_long_message, small, u8, u16, u8, f32, f32, f32, f32, f32, f32, f32),
    st.builds(_d.MAVLink_param_request_list_message, small, u8),
)


@st.composite
def frame(draw):
    msg = draw(st.one_of(heartbeat, global_pos, setpoint, others))
    mav = _d.MAVLink(None, draw(small), draw(u8))
    mav.seq = draw(u8)
    if draw(st.integers(0, 15)) == 0:  # now and then a signed frame (the fast path leaves those to pymavlink)
        mav.signing.secret_key = bytes(32)
        mav.signing.link_id = 0
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = 1
    data = bytes(msg.pack(mav))
    kind = draw(st.integers(0, 9))
    if kind == 0:  # a flipped byte somewhere (bad CRC, bad length, bad magic...)
        k = draw(st.integers(0, len(data) - 1))
        data = data[:k] + bytes([data[k] ^ draw(st.integers(1, 255))]) + data[k + 1:]
    elif kind == 1:  # cut off
        data = data[: draw(st.integers(0, len(data) - 1))]
    return data


junk = st.one_of(st.binary(max_size=20), st.sampled_from([b"\xfd", b"\xfe", b"\xfd\x09\x00", b"\x00" * 5]))
streams = st.lists(st.one_of(frame(), frame(), frame(), junk), max_size=12)


def _run(chunks, *, datagrams: bool, fast: bool):
    kw = dict(component_id=P.GCS_COMPONENT_ID, accept_targets={1, 2, 255}, datagrams=datagrams, fast_path=fast)
    c = MavCodec(system_id=P.GCS_SYSTEM_ID, **kw)
    events = []
    for ch in chunks:
        events.append([repr(e) for e in c.feed(ch)])  # repr: NaN fields compare equal
    assert c.dropped == c.counters.dropped
    return events, c.counters, c.ignored_types, c.pending_bytes


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(parts=streams, group=st.integers(1, 4))
def test_fast_path_matches_pymavlink_datagrams(parts, group):
    chunks = [b"".join(parts[k:k + group]) for k in range(0, len(parts), group)]
    assert _run(chunks, datagrams=True, fast=True) == _run(chunks, datagrams=True, fast=False)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(parts=streams, cuts=st.lists(st.integers(0, 400), max_size=6))
def test_fast_path_matches_pymavlink_stream(parts, cuts):
    data = b"".join(parts)
    idx = sorted({min(c, len(data)) for c in cuts} | {0, len(data)})
    chunks = [data[a:b] for a, b in zip(idx, idx[1:])]
    assert _run(chunks, datagrams=False, fast=True) == _run(chunks, datagrams=False, fast=False)


def test_fast_path_is_taken_for_hot_frames_and_decodes_them():
    rover = MavCodec(system_id=1, component_id=P.AUTOPILOT_COMPONENT_ID)
    data = (rover.rover_heartbeat(mode=P.RoverMode.GUIDED, armed=True)
            + rover.global_position_int(time_boot_ms=5, lat_deg=1e-4, lon_deg=-2e-4, alt_m=3, relative_alt_m=0,
                                        vn_m_s=1.0, ve_m_s=-0.5, vd_m_s=0, heading_rad=None))
    g = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=True)
    g._parse = None  # the pymavlink path would fail: the fast path must handle all of it
    hb, gp = g.feed(data)
    assert isinstance(hb, Heartbeat) and hb.armed and hb.custom_mode == P.RoverMode.GUIDED
    assert isinstance(gp, GlobalPosition) and gp.heading_rad is None and gp.vn_m_s == 1.0
    sp = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID).setpoint(
        target_system=1, forward_m_s=2.0, yaw_rate_rad_s=-0.25, time_boot_ms=9)
    (ev,) = rover.feed(sp)
    assert isinstance(ev, PositionTargetLocalNed) and ev.forward_m_s == 2.0 and ev.yaw_rate_rad_s == -0.25


def test_truncated_payload_is_zero_filled():
    # MAVLink 2 drops trailing zero bytes of the payload; a zero heading and zero
    # velocities at the end must come back as zeros, not as a short frame.
    rover = MavCodec(system_id=1, component_id=1)
    data = rover.global_position_int(time_boot_ms=1, lat_deg=1e-4, lon_deg=1e-4, alt_m=0, relative_alt_m=0,
                                     vn_m_s=0, ve_m_s=0, vd_m_s=0, heading_rad=0.0)
    assert data[1] < struct.calcsize("<IiiiihhhH")
    for fast in (True, False):
        (gp,) = MavCodec(system_id=255, component_id=190, fast_path=fast).feed(data)
        assert gp.heading_rad == 0.0 and gp.vn_m_s == 0.0


finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(n=st.integers(1, 3), sysid=st.integers(1, 255), ms=st.integers(0, 2**40), fwd=st.floats(-50, 50),
       yr=st.floats(-12.5, 12.5), lat=st.floats(-90, 90), lon=st.floats(-180, 180), alt=st.floats(-1e3, 1e4),
       v=st.tuples(finite, finite, finite), hdg=st.one_of(st.none(), st.floats(-10, 10)),
       mode=st.sampled_from(list(P.RoverMode)), armed=st.booleans())
def test_fast_encoding_is_byte_identical_to_pymavlink(n, sysid, ms, fwd, yr, lat, lon, alt, v, hdg, mode, armed):
    def frames(fast):
        g = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, fast_path=fast)
        r = MavCodec(system_id=sysid, component_id=P.AUTOPILOT_COMPONENT_ID, fast_path=fast)
        out = []
        for _ in range(n):  # the sequence number advances alike
            out.append(g.setpoint(target_system=sysid, forward_m_s=fwd, yaw_rate_rad_s=yr, time_boot_ms=ms))
            out.append(g.gcs_heartbeat())
            out.append(r.rover_heartbeat(mode=mode, armed=armed))
            out.append(r.global_position_int(time_boot_ms=ms, lat_deg=lat, lon_deg=lon, alt_m=alt, relative_alt_m=0.0,
                                             vn_m_s=v[0], ve_m_s=v[1], vd_m_s=v[2], heading_rad=hdg))
            out.append(r.attitude(time_boot_ms=ms, roll_rad=v[0], pitch_rad=0.0, yaw_rad=v[1], roll_rate_rad_s=0.0,
                                  pitch_rate_rad_s=v[2], yaw_rate_rad_s=yr))
            out.append(r.local_position_ned(time_boot_ms=ms, north_m=v[0], east_m=v[1], down_m=0.0, vn_m_s=v[2],
                                            ve_m_s=0.0, vd_m_s=fwd))
            out.append(r.sys_status(voltage_v=abs(alt) % 60, battery_remaining_pct=int(abs(fwd)) % 101,
                                    errors_comm=sysid * n))
        return out

    assert frames(True) == frames(False)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 40), seed=st.integers(0, 2**32 - 1), ms=st.integers(0, 2**40), signed=st.booleans(),
       link_id=u8)
def test_batch_setpoints_are_the_codecs_frames(n, seed, ms, signed, link_id):
    """The whole tick's setpoints from one array (protocols.codec.batch) are, byte for byte and in
    sequence, what each codec's setpoint() makes (signed with one shared Signing or not)."""
    import numpy as np

    from protocols.codec import Signing
    from protocols.codec.batch import pack_setpoints

    rng = np.random.default_rng(seed)
    seqs = rng.integers(0, 256, n).tolist()
    fwd = rng.uniform(-P.SETPOINT_MAX_SPEED_M_S, P.SETPOINT_MAX_SPEED_M_S, n)
    fwd[rng.random(n) < 0.2] = 0.0
    yr = rng.uniform(-P.SETPOINT_MAX_YAW_RATE_RAD_S, P.SETPOINT_MAX_YAW_RATE_RAD_S, n)
    targets = rng.integers(0, 256, n).tolist()

    def station():
        sg = Signing(bytes(range(32)), link_id=link_id, timestamp=ms) if signed else None
        codecs = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=True, signing=sg)
                  for _ in range(n)]
        for c, s in zip(codecs, seqs):
            c._packer.seq = s
        return codecs, sg

    ref, sg_ref = station()
    want = [c.setpoint(target_system=t, forward_m_s=float(f), yaw_rate_rad_s=float(y), time_boot_ms=ms)
            for c, t, f, y in zip(ref, targets, fwd, yr)]
    got_codecs, sg_got = station()
    assert pack_setpoints(got_codecs, targets, fwd, yr, ms) == want
    assert [c._packer.seq for c in got_codecs] == [c._packer.seq for c in ref]
    if signed:
        assert sg_got.timestamp == sg_ref.timestamp


def test_batch_setpoints_refuse_what_the_codec_refuses():
    import numpy as np
    import pytest

    from protocols.codec.batch import pack_setpoints

    codecs = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID) for _ in range(3)]
    for bad in ([0.0, np.nan, 0.0], [0.0, P.SETPOINT_MAX_SPEED_M_S + 1, 0.0]):
        with pytest.raises(ValueError):
            pack_setpoints(codecs, [1, 2, 3], np.array(bad), np.zeros(3), 0)
    assert [c._packer.seq for c in codecs] == [0, 0, 0]  # nothing advanced


KEY = bytes(range(1, 33))


@st.composite
def position_sample(draw):
    """Mostly one GLOBAL_POSITION_INT frame per sample (what a big fleet sends), plain or signed
    (with the receiver's key or another), now and then corrupted, cut, joined to another frame,
    or any other sample of the equivalence streams above."""
    if draw(st.integers(0, 5)) == 0:
        return b"".join(draw(st.lists(st.one_of(frame(), junk), min_size=1, max_size=3)))
    msg = draw(global_pos)
    mav = _d.MAVLink(None, draw(small), draw(u8))
    mav.seq = draw(u8)
    if draw(st.booleans()):
        mav.signing.secret_key = KEY if draw(st.integers(0, 4)) else bytes(32)
        mav.signing.link_id = draw(st.integers(0, 1))
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = draw(st.integers(1, 2**40))
    data = bytes(msg.pack(mav))
    kind = draw(st.integers(0, 11))
    if kind == 0:
        k = draw(st.integers(0, len(data) - 1))
        data = data[:k] + bytes([data[k] ^ draw(st.integers(1, 255))]) + data[k + 1:]
    elif kind == 1:
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif kind == 2:
        data += draw(frame())
    return data


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(samples=st.lists(st.tuples(st.integers(0, 2), position_sample()), max_size=16), signing=st.booleans(),
       require=st.booleans())
def test_feed_many_matches_the_codecs_one_by_one(samples, signing, require):
    """A whole inbox at once (protocols.codec.batch.feed_many, the positions decoded with numpy)
    gives the events and counters of feeding each sample to its codec in turn, with the fast
    path and through pymavlink, signed links included."""
    from protocols.codec import Signing
    from protocols.codec.batch import feed_many

    def codecs(fast):
        sg = Signing(KEY, timestamp=1, require=require) if signing else None
        return [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, accept_targets={1, 2, 255},
                         datagrams=True, fast_path=fast, signing=sg, signing_space=i) for i in range(3)]

    links, datas = [s[0] for s in samples], [s[1] for s in samples]
    results = []
    for fast, batch in ((False, False), (True, False), (True, True)):
        cs = codecs(fast)
        evs = feed_many(cs, links, datas, min_batch=1) if batch else [cs[i].feed(d) for i, d in zip(links, datas)]
        results.append(([[repr(e) for e in x] for x in evs], [c.counters for c in cs],
                        [c.ignored_types for c in cs]))
    assert results[2] == results[0] == results[1]
