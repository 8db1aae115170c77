"""The ground-station service: wires links, codecs, the fleet core, the clock,
the tlog and the status publisher together. The one place that does so.

Threads: each link delivers bytes from its own thread (reader or Zenoh
callback) into one queue; everything else (parsers, fleet state, encoding,
sending) runs on the loop thread. The loop is deadline-based: tick k is due at
t0 + k * period (wall), late ticks are skipped, never bursted; between ticks it
waits on the queue, so telemetry is applied as it arrives.

Fleet clock: ``now_s = t0 + time_factor * (monotonic - t0)``. All fleet timings
(tick rate, lost timeout, retries, mission time) are in fleet-clock seconds,
which is what simulated rovers run by with the same --time-factor. Setpoints
are stamped with ``int(time.monotonic() * 1000)`` (wall, see protocols/README.md).
"""

from __future__ import annotations

import gc
import logging
import queue
import threading
import time
from dataclasses import dataclass

from fleetbase.links import LinkError, open_link
from fleetbase.urls import ZenohUrl
from fleetbase.zenoh_fleet import ZenohFleetReceiver
from fleetbase.zenoh_session import open_zenoh
from protocols import keys
from protocols import profile as P
from protocols.codec import MavCodec
from protocols.frames import WorldFrame

from .config import RunConfig
from .stats import LoopStats
from .tlog import FrameSplitter, TlogWriter

log = logging.getLogger("gcs.service")

POLL_S = 0.002  # with Zenoh rovers: how often the loop looks at the Zenoh FIFOs while it waits
ABSENT = object()  # inbox marker: a link reports its rover gone (Zenoh liveliness)


@dataclass
class RunResult:
    fleet: object
    scenario: object
    ticks: int
    late_ticks: int
    interrupted: bool


def build_fleet(cfg: RunConfig):
    from gcs.control.gains import load_gains
    from gcs.fleet.core import FleetParams, RoverSlot, fleet_from_scenario
    from gcs.scenario import load_scenario

    sc = load_scenario(cfg.scenario)
    by_role = {r.role: r for r in cfg.rovers}
    missing = [n for n in sc.names if n not in by_role]
    extra = [r for r in by_role if r not in sc.names]
    if missing or extra:
        from gcs.io.config import ConfigError

        raise ConfigError(f"{cfg.source}: [[rovers]] roles must be the scenario's robots {sc.names}; "
                          f"missing {missing}, unknown {extra}")
    entries = [by_role[n] for n in sc.names]
    slots = [RoverSlot(e.role, e.sysid, str(e.url), e.network) for e in entries]
    # the telemetry plan (protocols.profile): GLOBAL_POSITION_INT at telemetry_interval_s, the rest at
    # slow_telemetry_interval_s (status only)
    intervals = {mid: (cfg.telemetry_interval_s if mid in P.GCS_TICK_RATE_STREAMS else cfg.slow_telemetry_interval_s)
                 for mid in P.GCS_REQUESTED_INTERVALS_S}
    # lost_timeout_s and retry_s are wall-clock seconds (properties of the link), the core runs on the
    # fleet clock: convert. Tick rate and mission duration are fleet-clock quantities already.
    params = FleetParams(lost_timeout_s=cfg.lost_timeout_s * cfg.time_factor, retry_s=cfg.retry_s * cfg.time_factor, telemetry_intervals_s=intervals,
                         predict=cfg.predict, duration_s=cfg.duration_s, nominal_dt_s=1.0 / cfg.tick_rate_hz)
    frame = WorldFrame(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m, cfg.metres_per_unit)
    gains = load_gains(cfg.gains) if cfg.gains else None
    return fleet_from_scenario(sc, slots, frame=frame, params=params, gains=gains), sc, entries


def run_service(cfg: RunConfig, stop: threading.Event, on_stop=None) -> RunResult:
    from gcs.fleet.wire import encode_send, iter_setpoints

    fleet, sc, entries = build_fleet(cfg)
    sysids = [e.sysid for e in entries]
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    t0 = time.monotonic()
    factor = cfg.time_factor

    def fleet_now(mono: float) -> float:
        return t0 + factor * (mono - t0)

    session = None
    links: list = []
    receivers: list[ZenohFleetReceiver] = []
    tlog = TlogWriter(cfg.tlog) if cfg.tlog else None
    codecs = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, datagrams=e.url.datagrams)
              for e in entries]
    splitters = [FrameSplitter(stream=not e.url.datagrams) for e in entries]
    status_pub = mapsvc = None  # mapsvc: the map inside gcs run ([map], gcs.io.mapservice)
    interrupted = False
    ticks = late_total = 0
    stats = LoopStats()
    clock = time.perf_counter

    def send(i: int, frames: list[bytes]) -> None:
        if not frames:
            return
        links[i].send(b"".join(frames))
        if tlog is not None:
            tlog.write(frames, time.time())

    def do_sends(sends) -> None:
        for s in sends:
            send(s.slot, encode_send(codecs[s.slot], sysids[s.slot], s.action, fleet.params.telemetry_intervals_s))

    def counters():
        # plain dicts straight from the codecs' counts (no CodecCounters snapshot per link)
        return {i: codec.counters_dict() for i, codec in enumerate(codecs)}

    def publish_status(now_mono: float) -> None:
        if status_pub is None:
            return
        # The status of a big fleet is tens of thousands of short-lived dicts, lists and floats, all freed
        # by reference counting right after encoding, so the cyclic collector is paused while it is built:
        # otherwise the build sets off collections, now and then a full one over the whole heap (offline,
        # 1000 rovers, 400k-object heap, 30 builds: max 68 ms with the collector on, 10 ms paused; live
        # at 1000 rovers it costs ~14 ms CPU per status with the collector paused).
        was_enabled = gc.isenabled()
        gc.disable()
        try:
            st = fleet.status(fleet_now(now_mono), counters(),
                              {i: getattr(l, "state", "") for i, l in enumerate(links)})
            st["fleet"] = cfg.fleet
            st["time_factor"] = factor
            st["tick"] = {"rate_hz": cfg.tick_rate_hz, "ticks": ticks, "late": late_total,
                          "last_ms": stats.last_ms()}
            if mapsvc is not None:
                st["map"] = mapsvc.status()
            payload = keys.encode_status(st)
            del st
        finally:
            if was_enabled:
                gc.enable()
        status_pub.put(payload)

    pending: list[tuple] = []  # (slot, event, fleet time) decoded, applied by flush() at the end of a batch

    def handle(i: int, data, rx: float) -> int:
        """One inbox item: bytes from link i (or a presence change); returns the number of events."""
        if data is None:
            return 0
        if data is ABSENT:
            flush()
            do_sends(fleet.on_link_down(i, fleet_now(rx), "liveliness token gone"))
            return 0
        if tlog is not None:
            tlog.write(splitters[i].split(data), time.time() - (time.monotonic() - rx))
        t_rx = fleet_now(rx)
        evs = codecs[i].feed(data)
        for ev in evs:
            pending.append((i, ev, t_rx))
            if mapsvc is not None:
                mapsvc.on_event(i, ev)
        return len(evs)

    def flush() -> None:
        """Apply the events of the batch handled so far (fleet.on_events: positions vectorised)."""
        if pending:
            do_sends(fleet.on_events(pending))
            pending.clear()

    try:
        if cfg.zenoh is not None:
            z = cfg.zenoh
            session = open_zenoh(z.mode, z.connect, z.listen, z.open_timeout_s, stop)
            status_pub = session.declare_publisher(keys.status(cfg.fleet))
        if cfg.map is not None:
            from .mapservice import MapService
            mapsvc = MapService(cfg, sc, fleet)
        by_fleet: dict[str, dict[int, int]] = {}
        for i, e in enumerate(entries):
            if isinstance(e.url, ZenohUrl):
                by_fleet.setdefault(e.url.fleet, {})[e.sysid] = i
        for fleet_name, slot_of in by_fleet.items():
            receivers.append(ZenohFleetReceiver(session, fleet_name, slot_of))
        for i, e in enumerate(entries):
            link = open_link(e.url, session)
            links.append(link)
            if hasattr(link, "on_presence"):  # Zenoh: the rover's liveliness token vanished -> lost at once
                link.on_presence = lambda present, rx, _i=i: inbox.put((_i, None if present else ABSENT, rx))
            if isinstance(e.url, ZenohUrl):
                link.start(None)  # received by the fleet's receiver
            else:
                link.start(lambda data, rx, _i=i: inbox.put((_i, data, rx)))
        log.info("fleet %r: %d rovers %s; tick %.1f Hz, time factor %.2f, lost after %.1f s",
                 cfg.fleet, len(entries), ", ".join(f"{e.role}={e.url}" for e in entries[:20])
                 + (f", ... ({len(entries) - 20} more)" if len(entries) > 20 else ""), cfg.tick_rate_hz,
                 factor, cfg.lost_timeout_s)
        period = 1.0 / (cfg.tick_rate_hz * factor)
        hb_period = 1.0  # GCS HEARTBEAT, wall seconds (ArduPilot's GCS failsafe counts these)
        status_period = 1.0 / cfg.status_rate_hz
        next_hb = next_status = t0
        # The status is published half a period after the tick that found it due, not right after the
        # setpoints: the rovers' side (on this machine the sims, which share the cores) handles those
        # setpoints in the first part of the period, and the status build must not take the CPU then.
        status_at = None  # monotonic time the pending status is published at (None: none pending)
        status_s = 0.0  # time spent publishing since the previous tick (counted in the next tick's "status")
        drained = t0  # monotonic time up to which every frame that arrived has been handled
        k = 0
        while not stop.is_set():
            due = t0 + k * period
            now = time.monotonic()
            if now < due:
                if status_at is not None and now >= status_at:
                    c0 = clock()
                    publish_status(now)
                    status_at = None
                    status_s += clock() - c0
                    continue
                # everything that has arrived, in one batch (bounded by the tick deadline)
                c0 = clock()
                n_ev0 = fleet.counts["events"]
                n_items = 0
                pass_start = time.monotonic()
                backlog = False
                for rc in receivers:
                    got = rc.poll(handle, 4096)
                    n_items += got
                    backlog |= got >= 4096
                while True:
                    if n_items >= 8192:
                        backlog = True
                        break
                    try:
                        item = inbox.get_nowait()
                    except queue.Empty:
                        break
                    handle(*item)
                    n_items += 1
                flush()
                if not backlog:  # everything that arrived before this pass is handled
                    drained = pass_start
                if n_items:
                    stats.add_inputs(clock() - c0, fleet.counts["events"] - n_ev0)
                    continue
                try:
                    item = inbox.get(timeout=min(due - now, POLL_S if receivers else 0.05))
                except queue.Empty:
                    if not receivers:
                        drained = time.monotonic()
                    continue
                c0 = clock()
                n_ev = handle(*item)
                flush()
                stats.add_inputs(clock() - c0, n_ev)
                continue
            c0 = clock()
            out = fleet.tick(fleet_now(now), fleet_now(drained))
            if mapsvc is not None:
                out = mapsvc.avoid(out, now)  # [map] avoid: repulsion from the live map
            ticks += 1
            c1 = clock()
            do_sends(out.sends)
            stamp = int(time.monotonic() * 1000)
            # encode and send rover by rover, so the first setpoints are on their way while the rest
            # are encoded (the two parts are still timed apart)
            t_e = clock()
            enc_s, send_s, n_set = t_e - c1, 0.0, 0
            for i, frame in iter_setpoints(codecs, sysids, out, stamp):
                t_s = clock()
                enc_s += t_s - t_e
                send(i, [frame])
                t_e = clock()
                send_s += t_e - t_s
                n_set += 1
            if now >= next_hb:
                next_hb = now + hb_period
                hb_frames = [codecs[i].gcs_heartbeat() for i in range(len(links))]
                t_s = clock()
                enc_s += t_s - t_e
                for i, frame in enumerate(hb_frames):
                    send(i, [frame])
                t_e = clock()
                send_s += t_e - t_s
            c3 = clock()
            if status_at is not None:  # still pending (no idle time in the last period): publish now
                publish_status(now)
                status_at = None
            if now >= next_status:
                status_at = now + period / 2
                next_status = now + status_period
            if mapsvc is not None:
                mapsvc.poll(now, fleet_now(now))
            c4 = clock()
            stats.tick(now, c1 - c0, enc_s, send_s, c4 - c3 + status_s, n_set, fleet.mission_start_s is not None)
            status_s = 0.0
            late = int((now - due) / period)
            late_total += late
            stats.late += late if fleet.mission_start_s is not None else 0
            k += 1 + late
            if out.done:
                log.info("mission over after %.1f s (fleet clock)", fleet.mission_time_s)
                break
        interrupted = stop.is_set()
        if interrupted and on_stop is not None:
            on_stop()
        return RunResult(fleet, sc, ticks, late_total, interrupted)
    finally:
        # rovers to HOLD first (twice: datagrams may be lost), then close everything
        try:
            if links:
                sends = fleet.stop(fleet_now(time.monotonic()))
                for _ in range(2):
                    do_sends(sends)
                log.info("sent HOLD to %d rover(s)", len({s.slot for s in sends}))
                publish_status(time.monotonic())
        except Exception:  # never let shutdown reporting skip the closing below
            log.exception("while sending HOLD")
        for rc in receivers:
            rc.close()
        for link in links:
            link.close()
        if mapsvc is not None:
            try:
                mapsvc.close()  # last save + publish
            except Exception:
                log.exception("while closing the map")
        if session is not None:
            if status_pub is not None:
                status_pub.undeclare()
            session.close()
        if tlog is not None:
            tlog.close()
            log.info("wrote %d frames to %s", tlog.frames, tlog.path)
        stats.close(time.monotonic())
        if cfg.stats is not None:
            stats.write(cfg.stats, {"rovers": len(entries), "tick_rate_hz": cfg.tick_rate_hz})
            log.info("wrote loop timings to %s", cfg.stats)
        log.info("ticks %d, late (skipped) %d; link counters %s", ticks, late_total,
                 counters() if len(codecs) <= 20 else f"({len(codecs)} links; see fleet status)")
