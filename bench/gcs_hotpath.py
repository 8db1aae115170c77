"""The GCS's per-tick work at fleet scale, offline: `gcs run`'s own Station (built by
gcs.io.service from bench/fleet_scale.py's config and scenario) in closed loop with
in-process sims (sim.rover_endpoint.RoverFleet, 250 rovers per Zenoh fleet), no network,
no Zenoh: the loop stages timed in CPU time (process_time), per rover and tick.

    python bench/gcs_hotpath.py                       # 1000 rovers, 60 mission ticks
    python bench/gcs_hotpath.py --rovers 1000 --profile /tmp/gcs.prof
    python bench/gcs_hotpath.py --batches 4 --no-walk   # 4 batches a tick (one per rover host of 250), no walk
    python bench/gcs_hotpath.py --secure              # MAVLink 2 signing on both sides, as `fleet_scale.py --secure`

Stages as `gcs run --stats` names them: inputs (Station.feed_batch + flush of one tick's
telemetry), control (Station.tick), encode (the setpoint frames, ``Outgoing.chunks`` as `gcs run` takes them), status (one fleet status
per 5 ticks, compact as the service builds it at this size). Zenoh's own costs (try_recv,
to_bytes, put) are not in here: bench/fleet_scale.py measures the whole process. ``--secure``: the
GCS's [signing] section as fleet_scale.py's secure run writes it (one key, unsigned frames dropped) and
the sims signing with the same key, both clocked by the wall clock as `gcs run` and sim.rover are (TLS
and the router's auth are Zenoh's: not in here).
Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import cProfile
import gc
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import fleet_scale as fs  # noqa: E402  (the same scenario and config as the wire bench)

from gcs.io.config import load_config  # noqa: E402
from gcs.io.service import build_fleet, build_station  # noqa: E402
from protocols import keys  # noqa: E402
from sim.rover_endpoint import RoverFleet  # noqa: E402

DT_S = 0.1


def setup(n: int, work: Path, secure: bool = False):
    slots = fs.formation(n)
    (work / "scenario.toml").write_text(fs.scenario_toml(slots))
    toml = fs.gcs_toml(n, 7447, work / "scenario.toml", 3600.0, work / "stats.json")
    key = None
    if secure:  # fleet_scale's secure [signing] (its Zenoh TLS and auth have no place offline)
        key = bytes(range(1, 33))
        (work / "signing.key").write_text(key.hex() + "\n")
        toml += f'\n[signing]\nkey_file = "{work / "signing.key"}"\n'
    (work / "fleet.toml").write_text(toml)
    cfg = load_config(work / "fleet.toml")
    fleet, sc, entries = build_fleet(cfg)
    station = build_station(cfg, fleet, entries)
    sims, where, k = {}, [], 0
    for name, count in fs.fleets(n):
        starts = [(x, y, 0.0) for _, (x, y) in slots[k:k + count]]
        k += count
        sims[name] = RoverFleet(list(range(1, count + 1)), starts, now_s=0.0, frame=fleet.frame, signing_key=key)
    link_of = {}
    for i, e in enumerate(entries):  # link i <-> (sim fleet, sysid)
        where.append((e.network, e.sysid))
        link_of[(e.network, e.sysid)] = i
    return cfg, station, sims, where, link_of


class _Pub:
    """A Zenoh publisher stand-in: what was put."""

    def __init__(self) -> None:
        self.puts: list[bytes] = []

    def put(self, payload, attachment=None) -> None:
        self.puts.append(payload)

    def undeclare(self) -> None:
        pass


class HostWire:
    """``--host-wire``: the rover-host samples of `gcs run` (protocols.hostwire), without Zenoh: per sim
    fleet one up sample a tick (packed as sim.rover packs it, not timed), taken apart by the GCS's
    demux (fleetbase.zenoh_fleet, timed as inputs) into the shell's taken batch; the tick's frames
    handed to each host's ZenohHostSender through gcs.io.send_batch.LinkSender and put (timed as
    send), then taken apart on the sim side (not timed). Works on trees before session 8 too."""

    def __init__(self, where) -> None:
        from types import SimpleNamespace

        from fleetbase import zenoh_fleet as zf
        from fleetbase.links import ZenohRoverLink
        from fleetbase.urls import ZenohUrl
        from gcs.io.send_batch import LinkSender
        from protocols import hostwire

        self.hw, self.where = hostwire, where
        nets = sorted({net for net, _ in where})
        self.k_of = {net: k for k, net in enumerate(nets)}
        slot_of = {net: {s: i for i, (nt, s) in enumerate(where) if nt == net} for net in nets}
        tables = {k: (net, hostwire.slot_table(slot_of[net])) for net, k in self.k_of.items()}
        try:
            self.demux = zf._HostDemux(tables, records=True)
        except TypeError:  # (before session 8: a list of bytes)
            self.demux = zf._HostDemux(tables)
        session = SimpleNamespace(declare_publisher=lambda key, congestion_control=None: _Pub())
        self.senders = {net: zf.ZenohHostSender(session, "bench", net) for net in nets}
        links = []
        for net, s in where:  # (the links `gcs run` makes for zenoh://F/N?host=F, not started)
            link = ZenohRoverLink(ZenohUrl(net, s, net), None)
            link.host_out = self.senders[net]
            links.append(link)
        self.sender = LinkSender(links)
        try:
            from protocols.records import Records
        except ImportError:
            Records = list
        self.batch = Records

    def up(self, per_net: dict) -> list:
        """The sims' samples of a tick: per fleet one host payload."""
        return [(self.k_of[net], self.hw.pack(sysids, datas)) for net, (sysids, datas) in per_net.items() if datas]

    def take(self, samples) -> tuple[list[int], object]:
        links, datas = [], self.batch()
        for k, payload in samples:
            s, d = self.demux.split([k], [payload])
            links += s
            datas += d
        return links, datas

    def send(self, chunks) -> None:
        for idx, datas in chunks:
            self.sender.send(idx, datas)
        for h in self.senders.values():
            h.flush()

    def down(self) -> list:
        """What the hosts put, as (net, sysid, datagram) records."""
        out = []
        for net, h in self.senders.items():
            for payload in h._pub.puts:
                ids, datas = self.hw.unpack(payload)
                out += [(net, int(s), d) for s, d in zip(ids.tolist(), datas)]
            h._pub.puts.clear()
        return out


def run(n: int, ticks: int, profile: str | None, batches: int = 1, host_wire: bool = False,
        secure: bool = False) -> dict:
    from gcs.station import Outgoing

    with tempfile.TemporaryDirectory() as tmp:
        cfg, station, sims, where, link_of = setup(n, Path(tmp), secure)
    if secure and station.signing is None:
        raise RuntimeError("--secure: the station has no signing")
    fleet = station.fleet
    now = 0.0
    t = {"inputs": 0.0, "control": 0.0, "encode": 0.0, "status": 0.0} | ({"send": 0.0} if host_wire else {})
    wire = HostWire(where) if host_wire else None
    measured = 0
    prof = cProfile.Profile() if profile else None
    events = 0

    def to_sims(out, now_s):
        for link, frames in out:
            net, sysid = where[link]
            r = sims[net].receive(b"".join(frames), now_s, via=sysid)
            for s, fr in r:
                pending.append((link_of[(net, s)], fr))

    pending: list = []
    k = 0
    frozen = False
    while measured < ticks and k < 3000:
        k += 1
        now += DT_S
        if secure:  # as the service and sim.rover do each tick
            wall = time.time()
            station.signing.advance(wall)
            for sim in sims.values():
                sim.advance_signing(wall)
        links, datas = [p[0] for p in pending], [p[1] for p in pending]
        n_pending, datas_p = len(pending), datas
        pending = []
        per_net = {}
        for net, sim in sims.items():
            joined: dict[int, list[bytes]] = {}
            for s, fr in sim.tick(now):  # one sample per rover and tick, its frames joined, as sim.rover sends
                joined.setdefault(link_of[(net, s)], []).append(fr)
            links += joined
            datas += [b"".join(f) for f in joined.values()]
            per_net[net] = ([where[i][1] for i in joined], [b"".join(f) for f in joined.values()])
        samples = wire.up(per_net) if wire is not None else None
        in_mission = fleet.mission_start_s is not None
        if in_mission and not frozen:  # as `gcs run` at mission start (gcs.io.service Service._freeze_heap)
            gc.collect()
            gc.freeze()
            frozen = True
        if in_mission and prof is not None:
            prof.enable()
        c0 = time.process_time()
        ev0 = fleet.counts["events"]
        if wire is not None:  # the telemetry from the host samples (the replies to the last sends: datagrams)
            links_w, datas_w = wire.take(samples)
            links, datas = links[:n_pending] + links_w, wire.batch()
            datas += datas_p[:n_pending]
            datas += datas_w
        control_out = Outgoing()
        step = -(-len(links) // batches) if links else 1
        for a in range(0, max(len(links), 1), step):  # as the service coalesces: one batch per FLUSH_S
            station.feed_batch(links[a:a + step], datas[a:a + step], now)
            control_out.control += station.flush().control
        c1 = time.process_time()
        out = station.tick(now, drained_s=now, heartbeat=(k % 10 == 0))
        c2 = time.process_time()
        out.stamp_ms = int(now * 1000)
        chunks = list(out.chunks())  # as `gcs run` takes them (the tick's setpoints as one chunk)
        c3 = time.process_time()
        if wire is not None:
            wire.send(chunks)
            c_send = time.process_time() - c3
            frames = [(link_of[(net, s)], [d]) for net, s, d in wire.down()]
        else:
            frames = [(i, [d]) for idx, datas in chunks for i, d in zip(idx, datas)]
        cs = 0.0
        if in_mission and k % 5 == 0:
            was = gc.isenabled()
            gc.disable()
            c4 = time.process_time()
            st = station.status(now, {i: "up" for i in range(n)}, True)
            keys.encode_status(st, True)
            cs = time.process_time() - c4
            if was:
                gc.enable()
        if prof is not None:
            prof.disable()
        if in_mission:
            measured += 1
            events += fleet.counts["events"] - ev0
            for name, v in (("inputs", c1 - c0), ("control", c2 - c1), ("encode", c3 - c2), ("status", cs)):
                t[name] += v
            if wire is not None:
                t["send"] += c_send
        to_sims(control_out, now)
        to_sims(frames, now)
    if prof is not None:
        prof.dump_stats(profile)
    if not measured:
        raise RuntimeError(f"{n} rovers: the mission did not start in {k} ticks")
    us = {name: round(1e6 * v / (measured * n), 2) for name, v in t.items()}
    us["total"] = round(sum(us.values()), 2)
    return {"bench": "gcs_hotpath", "rovers": n, "ticks": measured, "events_per_tick": round(events / measured, 1),
            "us_per_rover_tick": us, "bringup_ticks": k - measured, "secure": secure,
            "dropped": {r: sum(c._n[r] for c in station.codecs) for r in ("unsigned", "bad_signature", "replayed",
                                                                         "old_timestamp")}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rovers", type=int, default=1000)
    p.add_argument("--ticks", type=int, default=60)
    p.add_argument("--profile", help="write a cProfile of the mission ticks here")
    p.add_argument("--batches", type=int, default=1, help="apply each tick's telemetry in this many batches")
    p.add_argument("--host-wire", action="store_true",
                   help="rover-host samples both ways as `gcs run` (demux timed as inputs, host senders as send)")
    p.add_argument("--no-walk", action="store_true",
                   help="decode without the columnar walk (protocols.codec.batch_walk.WALK off: the path before it)")
    p.add_argument("--secure", action="store_true", help="MAVLink 2 signing on (GCS and sims, one key)")
    a = p.parse_args(argv)
    if a.no_walk:
        import protocols.codec.batch_walk as bw

        bw.WALK = False
    print(json.dumps(run(a.rovers, a.ticks, a.profile, a.batches, a.host_wire, a.secure)
                     | {"batches": a.batches, "walk": not a.no_walk, "host_wire": a.host_wire, "secure": a.secure}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
