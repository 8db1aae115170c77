"""MAVLink 2 signing (protocols.codec.signing) against pymavlink: the bytes we
sign (fast path and pymavlink path) are pymavlink's, and our verdict on every
frame of a random signed / unsigned / wrong-key / replayed sequence is
pymavlink's, fast path and pymavlink path alike. Plus what we do on purpose
unlike pymavlink (a forged frame never moves a stream's timestamp, as in the
MAVLink C library ArduPilot runs)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocols import profile as P
from protocols.codec import MavCodec, Signing
from protocols.codec.fastpath import FAST_TYPES, pack_fast
from protocols.codec.signing import parse_key_hex, timestamp_at
from protocols.mavlink import fleet_v20 as _d

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
T0 = timestamp_at(1_765_000_000.0)  # a receiver clock in 2025 (10 us units since 2015)

u8 = st.integers(0, 255)
u32 = st.integers(0, 2**32 - 1)
i16 = st.integers(-(2**15), 2**15 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
keys_ = st.binary(min_size=32, max_size=32).filter(lambda k: any(k))

heartbeat = st.builds(_d.MAVLink_heartbeat_message, u8, u8, u8, u32, u8, u8)
global_pos = st.builds(_d.MAVLink_global_position_int_message, u32, st.integers(-900_000_000, 900_000_000),
                       st.integers(-1_800_000_000, 1_800_000_000), i32, i32, i16, i16, i16, st.integers(0, 35999))
setpoint = st.builds(_d.MAVLink_set_position_target_local_ned_message, u32, st.just(0), u8, st.just(8),
                     st.just(P.SPEED_TURN_RATE_TYPE_MASK), f32, f32, f32, st.floats(-5, 5, width=32),
                     f32, f32, f32, f32, f32, f32, st.floats(-1, 1, width=32))
attitude = st.builds(_d.MAVLink_attitude_message, u32, f32, f32, f32, f32, f32, f32)
local_pos = st.builds(_d.MAVLink_local_position_ned_message, u32, f32, f32, f32, f32, f32, f32)
u16 = st.integers(0, 65535)
sys_status = st.builds(_d.MAVLink_sys_status_message, u32, u32, u32, u16, u16, i16, st.integers(-128, 127), u16, u16,
                       u16, u16, u16, u16)
messages = st.one_of(heartbeat, global_pos, setpoint, attitude)


def _signer(key, sysid, compid, link_id, ts, seq=0):
    mav = _d.MAVLink(None, sysid, compid)
    mav.seq = seq
    mav.signing.secret_key, mav.signing.link_id, mav.signing.timestamp = key, link_id, ts
    mav.signing.sign_outgoing = True
    return mav


def _wire_values(msg):
    return [getattr(msg, f) for f in msg.ordered_fieldnames]


@settings(max_examples=150, deadline=None)
@given(msg=st.one_of(heartbeat, global_pos, setpoint, attitude, local_pos, sys_status), key=keys_, link_id=u8, ts=st.integers(0, 2**48 - 2),
       sysid=u8, compid=u8, seq=u8)
def test_fast_path_signs_exactly_as_pymavlink(msg, key, link_id, ts, sysid, compid, seq):
    ref = _signer(key, sysid, compid, link_id, ts, seq)
    want = bytes(msg.pack(ref))
    mav = _d.MAVLink(None, sysid, compid)
    mav.seq = seq
    sg = Signing(key, link_id=link_id, timestamp=ts)
    got = pack_fast(mav, type(msg), _wire_values(msg), sg)
    assert got == want
    assert sg.timestamp == ref.signing.timestamp == ts + 1 and mav.seq == (seq + 1) % 256


@settings(max_examples=30, deadline=None)
@given(key=keys_, link_id=u8, ts=st.integers(0, 2**40), n=st.integers(1, 6), fast=st.booleans())
def test_codec_encoders_sign_as_pymavlink_in_sequence(key, link_id, ts, n, fast):
    """Successive frames of a codec (setpoints by the fast path, COMMAND_LONG by pymavlink)
    take successive timestamps from the one Signing, as one pymavlink MAVLink would."""
    sg = Signing(key, link_id=link_id, timestamp=ts)
    codec = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg, fast_path=fast)
    ref = _signer(key, P.GCS_SYSTEM_ID, P.GCS_COMPONENT_ID, link_id, ts)
    for k in range(n):
        if k % 2:
            got = codec.arm(target_system=2)
            want = _d.MAVLink_command_long_message(2, P.AUTOPILOT_COMPONENT_ID, P.MAV_CMD_COMPONENT_ARM_DISARM,
                                                   0, 1.0, 0, 0, 0, 0, 0, 0).pack(ref)
        else:
            got = codec.setpoint(target_system=2, forward_m_s=1.5, yaw_rate_rad_s=-0.25, time_boot_ms=k)
            want = _d.MAVLink_set_position_target_local_ned_message(
                k, 2, P.AUTOPILOT_COMPONENT_ID, P.MAV_FRAME_BODY_NED, P.SPEED_TURN_RATE_TYPE_MASK,
                0, 0, 0, 1.5, 0, 0, 0, 0, 0, 0, -0.25).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        assert got == bytes(want)
    assert sg.timestamp == ts + n


@st.composite
def frames(draw):
    """A frame as a peer might send it: signed with our key (a timestamp near the
    receiver's clock, sometimes a minute or more behind), unsigned, or signed with
    another key (timestamp 0: pymavlink's bookkeeping then stays as ours), now and
    then an exact copy of an earlier frame (a replay)."""
    msg = draw(messages)
    sysid, compid, link_id = draw(st.sampled_from([1, 2, 3])), draw(st.sampled_from([1, 190])), draw(st.sampled_from([0, 7]))
    kind = draw(st.sampled_from(["good", "good", "good", "unsigned", "wrong_key"]))
    if kind == "unsigned":
        mav = _d.MAVLink(None, sysid, compid)
    else:
        ts = 0 if kind == "wrong_key" else T0 + draw(st.integers(-8_000_000, 2_000_000))
        mav = _signer(KEY if kind == "good" else OTHER_KEY, sysid, compid, link_id, ts)
    return bytes(msg.pack(mav))


@st.composite
def sequences(draw):
    out = draw(st.lists(frames(), min_size=1, max_size=14))
    for _ in range(draw(st.integers(0, 3))):  # replays of earlier frames
        out.insert(draw(st.integers(0, len(out))), out[draw(st.integers(0, len(out) - 1))])
    return out


def _pymavlink_verdicts(seq):
    mav = _d.MAVLink(None, P.GCS_SYSTEM_ID, P.GCS_COMPONENT_ID)
    mav.robust_parsing = True
    mav.signing.secret_key, mav.signing.timestamp = KEY, T0
    out = []
    for data in seq:
        msgs = mav.parse_buffer(data) or []
        out.append(any(m.get_type() != "BAD_DATA" for m in msgs))
    return out


def _our_verdicts(seq, fast):
    codec = MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=True, fast_path=fast,
                     signing=Signing(KEY, timestamp=T0), accept_targets=range(256))
    out, events = [], []

    def refused():
        c = codec.counters
        return c.unsigned + c.bad_signature + c.replayed + c.old_timestamp

    for data in seq:
        before = refused()
        events.append([repr(e) for e in codec.feed(data)])
        out.append(refused() == before)
    return out, events, codec.counters


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=sequences())
def test_verdicts_match_pymavlink_fast_and_slow(seq):
    fast, slow = _our_verdicts(seq, True), _our_verdicts(seq, False)
    assert fast == slow
    assert fast[0] == _pymavlink_verdicts(seq)


def _good(ts, sysid=2, key=KEY):
    return bytes(_d.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3).pack(_signer(key, sysid, 1, 0, ts)))


@pytest.mark.parametrize("fast", [True, False])
def test_each_drop_reason_is_counted(fast):
    codec = MavCodec(system_id=255, component_id=190, datagrams=True, fast_path=fast,
                     signing=Signing(KEY, timestamp=T0))
    assert len(codec.feed(_good(T0 + 5))) == 1
    assert codec.feed(_good(T0 + 5)) == []  # the same frame again
    assert codec.feed(_good(T0 + 9, key=OTHER_KEY)) == []
    unsigned = bytes(_d.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3).pack(_d.MAVLink(None, 2, 1)))
    assert codec.feed(unsigned) == []
    assert codec.feed(_good(T0 - 61 * 100_000, sysid=3)) == []  # a new stream over a minute old
    assert len(codec.feed(_good(T0 + 6))) == 1
    c = codec.counters
    assert (c.replayed, c.bad_signature, c.unsigned, c.old_timestamp, c.events) == (1, 1, 1, 1, 2)
    assert codec.counters_dict()["dropped"] == c.dropped == 4


def test_a_forged_frame_never_silences_a_stream_unlike_pymavlink():
    """A wrong-key frame with a far-future timestamp: pymavlink records its timestamp before it
    checks the signature and then refuses the real sender's frames; we (and the C library) do not."""
    forged, real = _good(T0 + 10**9, key=OTHER_KEY), _good(T0 + 1)
    codec = MavCodec(system_id=255, component_id=190, datagrams=True, signing=Signing(KEY, timestamp=T0))
    codec.feed(_good(T0))
    assert codec.feed(forged) == [] and len(codec.feed(real)) == 1
    mav = _d.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    mav.signing.secret_key, mav.signing.timestamp = KEY, T0
    mav.parse_buffer(_good(T0))
    mav.parse_buffer(forged)
    assert [m.get_type() for m in mav.parse_buffer(real)] == ["BAD_DATA"]


@pytest.mark.parametrize("seq", [0, 1])
def test_a_mavlink_1_frame_is_unsigned_whatever_its_sequence_byte(seq):
    mav = _d.MAVLink(None, 2, 1)
    mav.seq = seq  # byte 2 of a MAVLink 1 frame: not incompat_flags
    v1 = bytes(_d.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3).pack(mav, force_mavlink1=True))
    codec = MavCodec(system_id=255, component_id=190, datagrams=True, signing=Signing(KEY, timestamp=T0))
    assert codec.feed(v1) == [] and codec.counters.unsigned == 1
    assert _pymavlink_verdicts([v1]) == [False]


def test_unsigned_frames_pass_when_not_required_but_bad_signatures_never():
    codec = MavCodec(system_id=255, component_id=190, datagrams=True, signing=Signing(KEY, require=False))
    unsigned = bytes(_d.MAVLink_heartbeat_message(10, 3, 0, 0, 4, 3).pack(_d.MAVLink(None, 2, 1)))
    assert len(codec.feed(unsigned)) == 1
    assert codec.feed(_good(5, key=OTHER_KEY)) == [] and codec.counters.bad_signature == 1


def test_timestamps_follow_the_wall_clock_and_never_go_back():
    sg = Signing(KEY)
    sg.advance(1_765_000_000.0)
    t = sg.timestamp
    assert t == (1_765_000_000 - 1_420_070_400) * 100_000
    sg.signature(b"x")
    sg.advance(1_700_000_000.0)  # the clock stepped back: our timestamp does not
    assert sg.timestamp == t + 1


def test_key_text_and_bad_keys():
    assert parse_key_hex(" " + "ab" * 32 + "\n") == bytes([0xAB]) * 32
    for bad in ("ab" * 31, "zz" * 32, "ab" * 33):
        with pytest.raises(ValueError):
            parse_key_hex(bad)
    with pytest.raises(ValueError, match="all-zero"):
        Signing(bytes(32))


def test_fast_types_are_covered():
    assert {t.id for t in FAST_TYPES} == {0, 33, 84, 30, 32, 1}  # each in test_fast_path_signs_exactly_as_pymavlink


def test_rover_1_of_two_sysid_spaces_is_two_streams_when_the_codecs_say_so():
    """One Signing shared by two links (a ground station with rover 1 of Zenoh fleet a and rover 1
    of fleet b): their interleaved timestamps are no replays; the shared space would call them so."""
    for spaces, dropped in (((0, 1), 0), ((None, None), 1)):
        sg = Signing(KEY, timestamp=T0)
        a, b = (MavCodec(system_id=255, component_id=190, datagrams=True, signing=sg, signing_space=s)
                for s in spaces)
        a.feed(_good(T0 + 10, sysid=1))
        b.feed(_good(T0 + 5, sysid=1))
        assert b.counters.replayed == dropped


def test_a_restarted_sender_is_not_a_replay_because_timestamps_follow_the_wall_clock():
    """A GCS that restarts half a second later: its timestamps start at the wall clock, above all it
    sent before (100 frames in the first run), so the rover takes them. A counter from 0 would not."""
    rover = MavCodec(system_id=2, component_id=1, datagrams=True, signing=Signing(KEY))
    rover.signing.advance(WALL := 1_765_000_000.0)

    def gcs(start_wall_s):
        sg = Signing(KEY)
        if start_wall_s is not None:
            sg.advance(start_wall_s)
        return MavCodec(system_id=255, component_id=190, signing=sg)

    first = gcs(WALL)
    for k in range(100):
        assert len(rover.feed(first.arm(target_system=2))) == 1
    assert len(rover.feed(gcs(WALL + 0.5).arm(target_system=2))) == 1
    assert rover.feed(gcs(None).arm(target_system=2)) == [] and rover.counters.replayed == 1
