"""Station.feed_batch hands a batch's GLOBAL_POSITION_INT to the fleet as columns
(protocols.codec.batch.feed_columns -> PositionBlock -> Fleet.on_events, no event objects):
the fleet's state, counters and sends match feeding the same samples one by one
(Station.feed, the events path), on random batches of positions (own and foreign sysids,
no heading, jumps the position gate refuses, reboots), heartbeats, attitudes, junk,
cut frames and samples of two frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.fleet.core import FleetParams, RoverSlot, fleet_from_scenario
from gcs.scenario import load_scenario
from gcs.station import Station
from protocols import profile as P
from protocols.codec import MavCodec
from protocols.frames import WorldFrame

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(ROOT / "deploy/scenarios/paper.toml")
FRAME = WorldFrame(home_lat_deg=47.0, home_lon_deg=8.0)


def station() -> Station:
    slots = [RoverSlot(n, s, f"mem://{s}") for n, s in zip(SC.names, (1, 2, 3))]
    return Station(fleet_from_scenario(SC, slots, frame=FRAME, params=FleetParams(), controller="baseline"), [True] * 3)  # (no tick here: the cheap controller)


@st.composite
def sample(draw):
    link = draw(st.integers(0, 2))
    sysid = link + 1 if draw(st.integers(0, 9)) else draw(st.sampled_from([1, 2, 3, 7]))
    rover = MavCodec(system_id=sysid, component_id=P.AUTOPILOT_COMPONENT_ID)
    rover._packer.seq = draw(st.integers(0, 255))
    kind = draw(st.integers(0, 9))
    if kind == 0:
        data = rover.rover_heartbeat(mode=int(draw(st.sampled_from([P.RoverMode.GUIDED, P.RoverMode.HOLD]))),
                                     armed=draw(st.booleans()))
    elif kind == 1:
        data = rover.attitude(time_boot_ms=1, roll_rad=0.0, pitch_rad=0.0, yaw_rad=draw(st.floats(-3, 3)),
                              roll_rate_rad_s=0.0, pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.1)
    else:
        x, y, th = draw(st.floats(-50, 50)), draw(st.floats(-50, 50)), draw(st.floats(-3, 3))
        if draw(st.integers(0, 7)) == 0:
            x += 5000.0  # a jump no rover makes: the position gate refuses it
        lat, lon, yaw = FRAME.world_to_global(x, y, th)
        data = rover.global_position_int(
            time_boot_ms=draw(st.sampled_from([0, 100, 900, 1000, 1100, 5000, 2**32 - 1])), lat_deg=float(lat),
            lon_deg=float(lon), alt_m=0.0, relative_alt_m=0.0, vn_m_s=draw(st.floats(-3, 3)), ve_m_s=0.5,
            vd_m_s=0.0, heading_rad=float(yaw) if draw(st.integers(0, 4)) else None)
    damage = draw(st.integers(0, 15))
    if damage == 0:
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif damage == 1:
        k = draw(st.integers(0, len(data) - 1))
        data = data[:k] + bytes([data[k] ^ 0x55]) + data[k + 1:]
    elif damage in (2, 3):  # a sample of two frames: a heartbeat after it (or before it, below)
        data += rover.rover_heartbeat(mode=int(P.RoverMode.GUIDED), armed=True)
    elif damage == 4:
        data = rover.rover_heartbeat(mode=int(P.RoverMode.HOLD), armed=False) + data
    elif damage == 5:  # a second position of the same rover after it: decoded by the codec, it wins
        lat, lon, yaw = FRAME.world_to_global(draw(st.floats(-50, 50)), draw(st.floats(-50, 50)), 0.5)
        data += rover.global_position_int(time_boot_ms=1200, lat_deg=float(lat), lon_deg=float(lon), alt_m=0.0,
                                          relative_alt_m=0.0, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, heading_rad=0.5)
    return link, data, draw(st.floats(0, 0.05))


def state(s: Station, sends) -> list:
    f = s.fleet
    arrays = [f.x, f.y, f.th, f.v, f.omega, f.pose_s, f.have_pose, f.heading_boot_ms, f.gpi_heading, f.phase,
              f.last_heartbeat_s, f.mode, f.armed]
    return ([np.asarray(a).tolist() for a in arrays], dict(f.counts), [c.counters for c in s.codecs],
            [(link, frames) for link, frames in sends.by_link().items()])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(batches=st.lists(st.lists(sample(), min_size=16, max_size=40), min_size=1, max_size=3))
def test_positions_as_columns_match_the_events_one_by_one(batches):
    one, cols = station(), station()
    for k, batch in enumerate(batches):
        now = [1.0 + k + dt for _, _, dt in batch]
        for (link, data, _), t in zip(batch, now):
            one.feed(link, data, t)
        cols.feed_batch([b[0] for b in batch], [b[1] for b in batch], now)
        assert state(cols, cols.flush()) == state(one, one.flush())


def test_a_batch_of_positions_reaches_the_fleet_as_one_block():
    """The columns path is the one taken (no GlobalPosition objects) for a plain batch of positions."""
    from protocols.codec.batch import PositionBlock

    s = station()
    rovers = [MavCodec(system_id=i, component_id=P.AUTOPILOT_COMPONENT_ID) for i in (1, 2, 3)]
    datas = [rovers[i % 3].global_position_int(time_boot_ms=1000, lat_deg=47.0, lon_deg=8.0 + 1e-5 * i, alt_m=0.0,
                                               relative_alt_m=0.0, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, heading_rad=0.1)
             for i in range(18)]
    assert s.feed_batch([i % 3 for i in range(18)], datas, 1.0) == 18
    assert [type(ev) for _, ev, _ in s._pending] == [PositionBlock]
    s.flush()
    assert s.fleet.counts["events"] == 18 and s.fleet.have_pose.all()


def test_a_position_decoded_after_the_block_row_of_its_sample_wins():
    """One sample carries two positions of a rover: the first goes into the block, the second is
    decoded by the codec; the second arrived last and wins (Station.feed_batch merges in order)."""
    s = station()
    rover = MavCodec(system_id=1, component_id=P.AUTOPILOT_COMPONENT_ID)

    def pos(x):
        lat, lon, _ = FRAME.world_to_global(x, 0.0, 0.0)
        return rover.global_position_int(time_boot_ms=1000, lat_deg=float(lat), lon_deg=float(lon), alt_m=0.0,
                                         relative_alt_m=0.0, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, heading_rad=0.1)

    datas = [pos(1.0)] * 16 + [pos(2.0) + pos(3.0)]
    s.feed_batch([0] * 17, datas, 1.0)
    s.flush()
    np.testing.assert_allclose(s.fleet.x[0], 3.0, atol=0.02)
