"""Rover-host samples (protocols.hostwire) queued during a stall and drained at once: every frame
reaches the parser of the rover whose record carried it, and no rover's frames land on another
rover's link (the "link zenoh://b18/49?host=b18 carries sysid 52" lines of the 5000-rover runs of
session 4, docs/host-backlog.md).

In memory, no I/O, fake clock: three sim rover hosts (sim.rover_endpoint.RoverFleet, their frames
joined per rover and packed by sim.rover's own ``_sender`` as HostVehicles packs them) and a ground
station (gcs.station.Station on a bring-up fleet) that takes its host samples through the receiver's
demultiplexer (fleetbase.zenoh_fleet._HostDemux) as ``gcs run`` does. The GCS stalls for 4 s (no
samples taken, nothing sent: the rovers time out, every one says so) while the sims stall for
1.5 s and then run with their own backlog of down samples; the backlog is drained in one batch,
records of the three hosts interleaved, some damaged (cut, a flipped byte) and some rovers absent
from some samples. Checks: no foreign sysid on any link, every rover heard after the drain, and the
fleet state equal to feeding the same records one by one; and the check fails against a receiver
that shifts a sample's records by one (the signature of those lines).
"""

from __future__ import annotations

import numpy as np
import pytest

from fleetbase.zenoh_fleet import _HostDemux
from gcs.fleet.core import Fleet, FleetParams, RoverSlot
from gcs.station import Station
from protocols import hostwire
from protocols.frames import WorldFrame
from sim.rover import _sender
from sim.rover_batch import receive_many
from sim.rover_endpoint import RoverFleet

FRAME = WorldFrame(home_lat_deg=47.0, home_lon_deg=8.0)
HOSTS, PER_HOST = 3, 40
TICK_S = 0.1


class _Up:
    """sim.rover's ``zlink`` for ``_sender``: HostVehicles.send_many's packing, into a queue."""

    def __init__(self, host: int, queue: list) -> None:
        self.host, self.queue = host, queue

    def send_many(self, sysids, payloads) -> None:
        if payloads:
            self.queue.append((self.host, hostwire.pack(sysids, payloads)))


def _world():
    slots = [RoverSlot(f"r{h}_{s}", s, f"zenoh://b{h}/{s}?host=b{h}", f"b{h}")
             for h in range(HOSTS) for s in range(1, PER_HOST + 1)]
    fleet = Fleet(slots, controller=None, path=None, ref_lead=0.0, v_d=1.0, limit=None, frame=FRAME,
                  params=FleetParams(lost_timeout_s=3.0, retry_s=1.0, stale_timeout_s=None))
    station = Station(fleet, [True] * len(slots))
    sims = [RoverFleet(list(range(1, PER_HOST + 1)), [(30.0 * k, 20.0 * h, 0.3) for k in range(PER_HOST)],
                       now_s=0.0, frame=FRAME) for h in range(HOSTS)]
    demux = _HostDemux({h: (f"b{h}", hostwire.slot_table({s: h * PER_HOST + s - 1 for s in range(1, PER_HOST + 1)}))
                        for h in range(HOSTS)})
    return station, sims, demux


def _down(station, out, inbox: list) -> None:
    """What the station sends, as one host sample per host (ZenohHostSender.flush)."""
    per: dict[int, tuple[list, list]] = {}
    for link, frames in out:
        h, s = divmod(link, PER_HOST)
        per.setdefault(h, ([], []))
        per[h][0].append(s + 1)
        per[h][1].append(b"".join(frames))
    for h, (ids, datas) in per.items():
        inbox[h].append(hostwire.pack(ids, datas))


def _damaged(payload: bytes, rng) -> bytes:
    """A host sample with one record cut or one byte of a record flipped (the table stays right)."""
    ids, datas = hostwire.unpack(payload)
    k = int(rng.integers(len(datas)))
    d = datas[k]
    datas[k] = d[: int(rng.integers(1, len(d)))] if rng.random() < 0.5 or len(d) < 2 else \
        d[:5] + bytes([d[5] ^ 0x40]) + d[6:]
    return hostwire.pack(ids.tolist(), datas)


def _run(seed: int = 7, split=None):
    """Ten seconds of bring-up traffic with the stalls; returns (station, drained batch as (links, datas))."""
    rng = np.random.default_rng(seed)
    station, sims, demux = _world()
    split = split or demux.split
    up: list = []  # (host, payload) in arrival order at the GCS
    downs: list[list[bytes]] = [[] for _ in range(HOSTS)]
    senders = [_sender(_Up(h, up), None) for h in range(HOSTS)]
    own = hostwire.slot_table({s: s for s in range(1, PER_HOST + 1)})
    drained = None
    for tick in range(100):
        now = tick * TICK_S
        gcs_stalled = 40 <= tick < 80
        for h, (sim, send) in enumerate(zip(sims, senders)):
            if 40 <= tick < 55:
                continue  # the sim host stalls too, then works off its own backlog
            if downs[h]:
                ids_datas = [hostwire.demux(p, own, hostwire.new_counts()) for p in downs[h]]  # HostVehicles.take
                vias = [v for ids, _ in ids_datas for v in ids]
                datas = [d for _, ds in ids_datas for d in ds]
                downs[h] = []
                send(receive_many(sim, vias, datas, now))
            send(sim.tick(now))
        if gcs_stalled:
            continue
        batch = up[:]
        up.clear()
        if tick == 80:  # the backlog: hosts interleaved, some records damaged, some rovers left out
            rng.shuffle(batch)
            for j in rng.choice(len(batch), size=max(1, len(batch) // 5), replace=False).tolist():
                batch[j] = (batch[j][0], _damaged(batch[j][1], rng))
        links, datas = split([h for h, _ in batch], [p for _, p in batch])
        if tick == 80:
            drained = (list(links), list(datas))
        if links:
            station.feed_batch(links, datas, now)
        _down(station, station.flush(), downs)
        _down(station, station._encode(station.fleet.supervise(now)), downs)
    return station, drained


def test_a_drained_backlog_of_host_samples_puts_no_frame_on_another_rovers_link():
    station, (links, datas) = _run()
    fleet = station.fleet
    assert len(datas) > 5 * HOSTS * PER_HOST  # the backlog was drained in one batch
    assert fleet.counts["foreign_sysid"] == 0
    assert (fleet.last_heard_s > 7.9).all()  # every rover heard after the stall
    # one by one (Station.feed per record, the events path): the same state
    one = Station(Fleet(fleet.slots, controller=None, path=None, ref_lead=0.0, v_d=1.0, limit=None, frame=FRAME,
                        params=FleetParams(lost_timeout_s=3.0, retry_s=1.0, stale_timeout_s=None)),
                  [True] * fleet.n)
    batch = Station(Fleet(fleet.slots, controller=None, path=None, ref_lead=0.0, v_d=1.0, limit=None, frame=FRAME,
                          params=FleetParams(lost_timeout_s=3.0, retry_s=1.0, stale_timeout_s=None)),
                    [True] * fleet.n)
    for link, data in zip(links, datas):
        one.feed(link, data, 8.0)
    one.flush()
    batch.feed_batch(links, datas, 8.0)
    batch.flush()
    for name in ("x", "y", "last_heard_s", "last_heartbeat_s", "mode", "armed"):
        np.testing.assert_array_equal(getattr(batch.fleet, name), getattr(one.fleet, name), err_msg=name)
    assert batch.counters() == one.counters() and batch.fleet.counts == one.fleet.counts
    assert batch.fleet.counts["foreign_sysid"] == 0


def test_the_check_fails_against_a_receiver_that_shifts_a_samples_records():
    """What the session-4 lines look like: a record carrying the frames of a rover further up the sample."""
    def shifted(fifo_slots, payloads):
        slots, datas = demux.split(fifo_slots, payloads)
        return slots, datas[1:] + datas[:1]

    _, _, demux = _world()
    station, _ = _run(split=shifted)
    with pytest.raises(AssertionError):
        assert station.fleet.counts["foreign_sysid"] == 0


def test_records_do_not_change_when_the_payload_buffer_is_reused():
    """A receive buffer refilled by a later sample (a zero-copy payload) must not change records taken."""
    buf = bytearray(hostwire.pack([1, 2, 3], [b"\xfd" + bytes([1]) * 20, b"\xfd" + bytes([2]) * 20,
                                              b"\xfd" + bytes([3]) * 20]))
    table = hostwire.slot_table({1: 0, 2: 1, 3: 2})
    slots, datas = hostwire.demux(memoryview(buf), table, hostwire.new_counts())
    before = [bytes(d) for d in datas]
    buf[:] = hostwire.pack([3, 2, 1], [b"\xfd" + bytes([9]) * 20] * 3)  # the next sample, same size
    assert slots == [0, 1, 2] and [bytes(d) for d in datas] == before


def _frames(sysid: int, kinds: str) -> bytes:
    from protocols import profile as P
    from protocols.codec import MavCodec

    r = MavCodec(system_id=sysid, component_id=P.AUTOPILOT_COMPONENT_ID)
    lat, lon, _ = FRAME.world_to_global(10.0 * sysid, 0.0, 0.0)
    out = b""
    for k in kinds:
        out += r.global_position_int(time_boot_ms=1000, lat_deg=float(lat), lon_deg=float(lon), alt_m=0.0,
                                     relative_alt_m=0.0, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0,
                                     heading_rad=1.0) if k == "p" else \
            r.attitude(time_boot_ms=1000, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.5, roll_rate_rad_s=0.0,
                       pitch_rate_rad_s=0.0, yaw_rate_rad_s=0.0)
    return out


def _spliced() -> bytes:
    """The session-4 signature: the record table of one host sample over the body of another of the same
    size (rover 1's record then holds whole frames of rovers 1, 2 and 3)."""
    a = hostwire.pack([1, 2, 3, 4], [_frames(1, "paa"), _frames(2, "p"), _frames(3, "p"), _frames(4, "p")])
    b = hostwire.pack([1, 2, 3, 4], [_frames(1, "p"), _frames(2, "p"), _frames(3, "paa"), _frames(4, "p")])
    assert len(a) == len(b)
    table = 3 + 3 * 4
    return a[:table] + b[table:]


def test_a_sample_whose_table_does_not_describe_its_body_is_dropped_whole(monkeypatch):
    """host-frames/2's CRC-32 drops the spliced sample (counted ``corrupted``): no frame on another rover's
    link. Without the check (host-frames/1 had none) the same bytes put rovers 2 and 3 on rover 1's link."""
    def feed(station, demux):
        links, datas = demux.split([0] * 3, [_spliced()] * 3)
        if links:
            station.feed_batch(links, datas, 1.0)
        station.flush()
        return station.fleet.counts["foreign_sysid"]

    station, _, demux = _world()
    assert feed(station, demux) == 0 and demux.counts["b0"]["corrupted"] == 3
    monkeypatch.setattr(hostwire.zlib, "crc32", lambda data: 0)  # no check: what host-frames/1 did
    station, _, demux = _world()
    assert feed(station, demux) > 0 and demux.counts["b0"]["corrupted"] == 0
