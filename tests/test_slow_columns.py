"""The slow streams as columns (protocols.codec.batch_slow -> SlowBlock -> gcs.fleet.slow_columns):
HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED and SYS_STATUS leading a sample or riding after its
GLOBAL_POSITION_INT give, batch by batch, the same fleet state, fleet and codec counters and sends
as the events path (Station.feed one by one), on random inboxes: several frames per sample, foreign
sysids, the GCS's own heartbeat, values the decoder refuses (NaN), truncated payloads, junk, cut
frames, bad CRCs, frames of other types after them, heartbeats before the position, rovers ACTIVE
or not (an ACTIVE rover's armed GUIDED heartbeat is applied as columns), signed or not. The decoded events match the
codec's (feed_many). A broken variant (the first report per rover winning) fails the same check."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.fleet.core import FleetParams, RoverSlot, fleet_from_scenario
from gcs.scenario import load_scenario
from gcs.station import Station
from protocols import profile as P
from protocols.codec import MavCodec, Signing
from protocols.codec.batch import feed_many
from protocols.frames import WorldFrame
from protocols.mavlink import fleet_v20 as _d

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "deploy/scenarios/paper.toml")
FRAME = WorldFrame(home_lat_deg=47.0, home_lon_deg=8.0)
KEY = bytes(range(32))


@pytest.fixture(autouse=True, scope="module")
def slow_path_for_small_batches():
    """The columns path from the first sample (production: batches of SLOW_MIN samples and more)."""
    import protocols.codec.batch as batch

    old, batch.SLOW_MIN = batch.SLOW_MIN, 1
    yield
    batch.SLOW_MIN = old


def station(signed: bool) -> Station:
    slots = [RoverSlot(n, s, f"mem://{s}") for n, s in zip(SC.names, (1, 2, 3))]
    sg = Signing(KEY, timestamp=1) if signed else None
    fleet = fleet_from_scenario(SC, slots, frame=FRAME, params=FleetParams(), controller="baseline")
    return Station(fleet, [True] * 3, signing=sg)


def slow_frame(draw, rover: MavCodec, steady: bool = False) -> bytes:
    kind = draw(st.integers(0, 4 if steady else 5))
    f = st.floats(-3, 3)
    if kind == 0:
        if steady:  # an ACTIVE rover's heartbeat, as nearly all are in a mission
            return rover.rover_heartbeat(mode=int(P.RoverMode.GUIDED), armed=True)
        return rover.rover_heartbeat(mode=int(draw(st.sampled_from([P.RoverMode.GUIDED, P.RoverMode.HOLD]))),
                                     armed=draw(st.booleans()))
    if kind == 1:  # yaw rate 0: a truncated payload (trailing zeros)
        bad = draw(st.integers(0, 9)) == 0
        return rover._pack_fast(_d.MAVLink_attitude_message, draw(st.integers(0, 5000)), 0.0, 0.0,
                                math.nan if bad else draw(f), 0.0, 0.0, draw(st.sampled_from([0.0, 0.1, -0.2])))
    if kind == 2:
        bad = draw(st.integers(0, 9)) == 0
        return rover._pack_fast(_d.MAVLink_local_position_ned_message, 100, draw(f), math.inf if bad else draw(f),
                                0.0, 0.0, draw(f), 0.0)
    if kind == 3:
        return rover.sys_status(voltage_v=draw(st.sampled_from([None, 12.6, 11.1])),
                                battery_remaining_pct=draw(st.sampled_from([None, 0, 55, 100])),
                                drop_rate_comm_pct=draw(st.sampled_from([0.0, 1.5])), errors_comm=draw(st.integers(0, 9)))
    if kind == 4:  # another type after them: the codec's path from there
        return rover.statustext(severity=6, text="hello")
    return rover.heartbeat(mav_type=P.MAV_TYPE_GCS, autopilot=8, base_mode=0, custom_mode=0, system_status=4)


@st.composite
def sample(draw, signed, steady=False):
    link = draw(st.integers(0, 2))
    sysid = link + 1 if steady or draw(st.integers(0, 9)) else draw(st.sampled_from([1, 2, 3, 7]))
    sg = Signing(KEY, timestamp=draw(st.integers(2, 2**30))) if signed and draw(st.integers(0, 7)) else None
    rover = MavCodec(system_id=sysid, component_id=P.AUTOPILOT_COMPONENT_ID, signing=sg)
    rover._packer.seq = draw(st.integers(0, 255))
    data = slow_frame(draw, rover, steady) if draw(st.integers(0, 3)) == 0 else b""  # before the position (as the sims send)
    if draw(st.integers(0, 4)):
        lat, lon, yaw = FRAME.world_to_global(draw(st.floats(-50, 50)), draw(st.floats(-50, 50)), draw(st.floats(-3, 3)))
        data = rover.global_position_int(time_boot_ms=1000, lat_deg=float(lat), lon_deg=float(lon), alt_m=0.0,
                                         relative_alt_m=0.0, vn_m_s=0.5, ve_m_s=0.5, vd_m_s=0.0,
                                         heading_rad=float(yaw) if draw(st.integers(0, 3)) else None)
    for _ in range(draw(st.integers(0, 4))):
        data += slow_frame(draw, rover, steady)
    damage = draw(st.integers(0, 12))
    if damage == 0 and data:
        data = data[: draw(st.integers(0, len(data) - 1))]  # cut
    elif damage == 1 and data:
        k = draw(st.integers(0, len(data) - 1))
        data = data[:k] + bytes([data[k] ^ 0x55]) + data[k + 1:]  # a bad CRC, or junk
    elif damage == 2:
        data += bytes(draw(st.binary(min_size=1, max_size=20)))
    return link, data or b"\x00", draw(st.floats(0, 0.05))


def state(s: Station, sends) -> list:
    f = s.fleet
    arrays = [f.x, f.y, f.th, f.v, f.omega, f.pose_s, f.have_pose, f.heading_boot_ms, f.gpi_heading, f.phase,
              f.last_heartbeat_s, f.mode, f.armed, f.have_attitude, f.local_ne, f.retry_due_s, f.attempts]
    arrays = [np.where(np.isnan(a), 1e300, a) if a.dtype.kind == "f" else a for a in map(np.asarray, arrays)]  # NaN == NaN
    return ([a.tolist() for a in arrays], list(f.sys_status), dict(f.counts), f.last_text,
            [c.counters for c in s.codecs], [(link, frames) for link, frames in sends.by_link().items()],
            {k: dict(sorted(v.items())) for k, v in f._heard.items()})


def run(batches, signed: bool, active=()):
    one, cols = station(signed), station(signed)
    for s in (one, cols):  # rovers ACTIVE already (their heartbeats: the steady ones as columns)
        from gcs.fleet.core import _CODE
        from gcs.fleet.bringup import Phase

        for i in active:
            s.fleet.phase[i] = _CODE[Phase.ACTIVE]
            s.fleet.retry_due_s[i] = 5.0
    for k, batch in enumerate(batches):
        now = [1.0 + k + dt for _, _, dt in batch]
        for (link, data, _), t in zip(batch, now):
            one.feed(link, data, t)
        cols.feed_batch([b[0] for b in batch], [b[1] for b in batch], now)
        assert state(cols, cols.flush()) == state(one, one.flush())


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_slow_streams_as_columns_match_the_events_one_by_one(data):
    signed, steady = data.draw(st.booleans()), data.draw(st.booleans())
    batches = data.draw(st.lists(st.lists(sample(signed, steady), min_size=16, max_size=40), min_size=1, max_size=3))
    run(batches, signed, data.draw(st.sets(st.integers(0, 2))))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batch=st.lists(sample(False), min_size=1, max_size=40))
def test_slow_stream_events_match_the_codec(batch):
    """feed_many (columns, then the events put back in place) == each codec's feed, counters included."""
    a = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=True) for _ in range(3)]
    b = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=True) for _ in range(3)]
    links, datas = [x[0] for x in batch], [x[1] for x in batch]
    assert feed_many(a, links, datas, min_batch=1) == [b[i].feed(d) for i, d in zip(links, datas)]
    assert [c.counters for c in a] == [c.counters for c in b]


def steady_batch():
    """20 rovers' worth of samples on 3 links: position + attitude + local position + sys status, the
    rover of link 0 reporting twice (its second report must win); the first three samples begin with a
    heartbeat (as the sims send it: HEARTBEAT, GLOBAL_POSITION_INT, then the slow streams)."""
    rovers = [MavCodec(system_id=i + 1, component_id=P.AUTOPILOT_COMPONENT_ID) for i in range(3)]
    out = []
    for k in range(20):
        i = k % 3
        r = rovers[i]
        data = r.rover_heartbeat(mode=int(P.RoverMode.GUIDED), armed=True) if k < 3 else b""  # before the position
        data += r.global_position_int(time_boot_ms=1000 + k, lat_deg=47.0, lon_deg=8.0, alt_m=0.0, relative_alt_m=0.0,
                                     vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, heading_rad=None)
        data += r.attitude(time_boot_ms=1000 + k, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.1 * k, roll_rate_rad_s=0.0,
                           pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.01 * k)
        data += r.local_position_ned(time_boot_ms=1000 + k, north_m=float(k), east_m=1.0, down_m=0.0, vn_m_s=0.0,
                                     ve_m_s=0.0, vd_m_s=0.0)
        data += r.sys_status(voltage_v=12.0 + k / 10, battery_remaining_pct=k)
        out.append((i, data, 0.0))
    return out


def test_a_steady_batch_reaches_the_fleet_as_columns():
    """The columns path is the one taken: one PositionBlock and one SlowBlock, no event objects."""
    from protocols.codec.batch import PositionBlock
    from protocols.codec.batch_slow import SlowBlock

    s = station(False)
    batch = steady_batch()
    assert s.feed_batch([b[0] for b in batch], [b[1] for b in batch], 1.0) == 83
    assert sorted(type(ev).__name__ for _, ev, _ in s._pending) == sorted([PositionBlock.__name__, SlowBlock.__name__])
    s.flush()
    assert s.fleet.have_attitude.all() and s.fleet.sys_status[0]["battery_remaining_pct"] == 18
    run([batch], False)


def test_the_check_fails_against_a_broken_variant(monkeypatch):
    """The same comparison with the first report per rover winning (a plausible bug) fails."""
    import gcs.fleet.slow_columns as sc

    monkeypatch.setattr(sc, "_last_per_link", lambda links, idx: idx[np.sort(np.unique(links[idx], return_index=True)[1])])
    with pytest.raises(AssertionError):
        run([steady_batch()], False)
