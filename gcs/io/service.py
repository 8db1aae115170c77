"""The ground-station service: a thin loop around the sans-I/O station
(gcs.station.Station: codecs, fleet, map, avoidance). It wires links, the
clock, the tlog, the map's files and publisher, the status publisher and the
loop timings to it. The one place that does so.

Threads: each link delivers bytes from its own thread (reader or Zenoh
callback) into one queue; everything else (parsers, fleet state, encoding,
sending) runs on the loop thread. The loop is deadline-based: tick k is due at
t0 + k * period (wall), late ticks are skipped, never bursted; between ticks it
waits on the queue, so telemetry is applied as it arrives.

Faults: the optional parts (map I/O and updates, tlog, status) run behind one boundary
(gcs.io.guard: logged once per kind, counted, an alarm in status ``faults``, retried with
backoff); they never end the loop. Shutdown sends HOLD to every rover first, each send on its
own, confirms it from the heartbeats, then closes the rest (docs/faults.md). Queues and buffers
are bounded by [limits] (gcs.io.limits; status ``bounds``).

Fleet clock: ``now_s = t0 + time_factor * (monotonic - t0)``. All fleet timings
(tick rate, lost timeout, retries, mission time) are in fleet-clock seconds,
which is what simulated rovers run by with the same --time-factor. Setpoints
are stamped with ``int(time.monotonic() * 1000)`` (wall, see protocols/README.md).
"""

from __future__ import annotations

import gc
import json
import logging
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np

from fleetbase.links import open_link
from fleetbase.presence import Presences
from fleetbase.urls import ZenohUrl
from fleetbase.zenoh_fleet import ZenohFleetReceiver, ground_wiring
from fleetbase.zenoh_session import open_zenoh
from protocols import keys
from protocols import profile as P
from protocols.codec.signing_batch import SHA256_BATCH
from protocols.frames import WorldFrame
from protocols.records import Records

from fleetbase.queues import BoundedQueue

from .config import ConfigError, RunConfig, zenoh_security
from .guard import Guard
from .limits import MIB, recording_ticks
from .stats import LoopStats
from .send_batch import LinkSender
from .tlog import FrameSplitter, TlogWriter
from .status_gate import StatusGate
from .zenoh_routes import RouteKeys

log = logging.getLogger("gcs.service")

POLL_S = 0.002  # with Zenoh rovers: how often the loop looks at the Zenoh FIFOs while it waits
#: the same for fleets that apply their inputs once per tick ([limits] inputs_per_tick_rovers): the tick takes what
#: waits in the FIFOs itself, so a longer poll adds no lag, and saves ~40 idle wake-ups per tick (45 ms: two
#: looks between two 10 Hz ticks; 0.91x the GCS CPU of 10 ms at 1000 rovers, docs/scale.md session 5)
POLL_PER_TICK_S = 0.045
ABSENT = object()  # inbox marker: a link reports its rover gone (Zenoh liveliness)
ROUTER_UP, ROUTER_DOWN = object(), object()  # inbox markers: the Zenoh session's router (gcs.io.router_watch)
HB_PERIOD_S = 1.0  # GCS HEARTBEAT, wall seconds (ArduPilot's GCS failsafe counts these)
ZENOH_POLL_MAX = 4096  # items taken from one Zenoh receiver per input pass
INBOX_PASS_MAX = 8192  # items per input pass; more: a backlog (the drained time is not advanced)
#: inputs are applied (Station.flush) at most this often between ticks, and always before a tick: a
#: batch costs a fixed ~1 ms of numpy passes (decode, position gate) plus its per-event part, and the
#: loop's passes come every few ms (up to ~50 per tick; offline, 20-sample batches cost ~7x per
#: event what one 1000-sample batch does)
FLUSH_S = 0.01
#: fleets this big publish the compact status (fleet-status/2: rovers column-wise, protocols.status_columns)
COMPACT_STATUS_ROVERS = 50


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
    from gcs.scenario import load_scenario, with_path

    from .operator import authority_params

    sc = load_scenario(cfg.scenario)
    if cfg.mission.path is not None:  # [mission.path]: the formation's path instead of the scenario's
        sc = with_path(sc, cfg.mission.path, cfg.source, home=(cfg.home_lat_deg, cfg.home_lon_deg),
                       metres_per_unit=cfg.metres_per_unit)
    by_role = {r.role: r for r in cfg.rovers}
    missing = [n for n in sc.names if n not in by_role]
    extra = [r for r in by_role if r not in sc.names]
    if missing or extra:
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
                         predict=cfg.predict, duration_s=cfg.duration_s, nominal_dt_s=1.0 / cfg.tick_rate_hz,
                         stale_timeout_s=cfg.stale_timeout_s * cfg.time_factor, alarm_grace_s=0.5 * cfg.time_factor,
                         record_ticks=recording_ticks(cfg.limits, len(entries)), param_policy=cfg.mission.param_policy,
                         pacing=cfg.pacing,  # [fleet.pacing]
                         **authority_params(cfg, sc))
    frame = WorldFrame(cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m, cfg.metres_per_unit)
    gains = load_gains(default_gains_path(cfg))  # [fleet] gains, else the bundled default (gcs.data)
    fleet = fleet_from_scenario(sc, slots, frame=frame, params=params, gains=gains,
                                plausibility=plausibility_params(cfg, sc), controller=cfg.controller)
    from .operator import attach_operations
    attach_operations(cfg, sc, fleet)  # mission commands; kind "none": a service with no mission yet
    if cfg.mission.kind == "explore":
        # exploration keeps its own default (DEFAULT_GAINS, what gcs.lab.explore and its tests use)
        fleet.mission = explore_mission(cfg, sc, load_gains(cfg.gains) if cfg.gains else None, params)
    return fleet, sc, entries


def default_gains_path(cfg: RunConfig):
    """The gains file the fleet runs: ``[fleet] gains``, else the bundled DEFAULT_GAINS_NAME (the same
    default as `gcs simulate`; logged once)."""
    from gcs.data import DEFAULT_GAINS_NAME, gains_path

    if cfg.gains:
        return cfg.gains
    path = gains_path(DEFAULT_GAINS_NAME)
    log.info("gains: %s (the default; Table III: [fleet] gains = \"gains/paper50.toml\")", path)
    return path


def plausibility_params(cfg: RunConfig, sc):
    """[telemetry] (wall seconds -> fleet clock) with the scenario's max speed and the map's sensor reach."""
    from gcs.fleet.plausibility import PlausibilityParams

    t, k = cfg.telemetry, cfg.time_factor
    ranges = {} if cfg.map is None else {"detector_range_m": cfg.map.max_detector_radius_m,
                                         "fan_range_m": cfg.map.max_range_m}
    return PlausibilityParams(max_speed_m_s=sc.actuator.max_speed * cfg.metres_per_unit, speed_factor=t.speed_factor,
                              gps_noise_m=t.gps_noise_m, latency_s=t.latency_s * k, anchor_s=t.anchor_s * k,
                              report_margin_m=t.report_margin_m, enabled=t.plausibility, **ranges)


def explore_mission(cfg: RunConfig, sc, gains, params):
    """[mission] kind = "explore": the ExploreMission of the scenario's [world.explore] / [world.sensors]
    (its live map is attached by build_station)."""
    from dataclasses import replace

    from gcs.control.explore_config import default_area, explore_settings
    from gcs.control.follower import RejoinParams
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import DEFAULT_GAINS
    from gcs.fleet.explore import ExploreMission
    from gcs.scenario import ScenarioError

    world = sc.world or {}
    size = world.get("size")
    if not isinstance(size, (int, float)) or isinstance(size, bool):
        raise ScenarioError(f"{sc.source}: key 'world.size' missing: {cfg.source} has [mission] kind = \"explore\", "
                            f"which needs the scenario's [world] (size, explore, sensors)")
    ex = explore_settings(world, source=str(sc.source), error=ScenarioError)
    rejoin = RejoinParams(spare_speed=False)  # as gcs.lab.explore: close at v_d
    if ex.rejoin_out_m > 0:
        rejoin = replace(rejoin, radius_out=ex.rejoin_out_m, radius_in=ex.rejoin_in_m)
    ctl = FuzzyFormationController(sc.formation(), gains or DEFAULT_GAINS, surface=True, rejoin=rejoin)
    return ExploreMission(controller=ctl, cfg=ex, area=default_area(ex, float(size)), duration_s=params.duration_s,
                          nominal_dt_s=params.nominal_dt_s, metres_per_unit=cfg.metres_per_unit)


def build_station(cfg: RunConfig, fleet, entries, mapsvc=None, guard=None):
    """The station of ``cfg``: one codec per link, the fleet, the map of ``mapsvc`` and,
    with ``[map] avoid`` (formation missions), avoidance as a stage of the tick; a mission
    that sweeps the map (kind explore) gets the live map."""
    from gcs.station import Station

    avoid = rebuild_s = None
    mission = fleet.mission
    if hasattr(mission, "use_map"):  # a mission that sweeps the live map (kind explore: [map] is required)
        if mapsvc is None:
            raise ValueError(f"a {mission.kind} mission needs the live map ([map])")
        mission.use_map(mapsvc.live.map)
    # an explore mission has its own avoidance stage: [map] avoid is not applied on top of it
    if cfg.map is not None and cfg.map.avoid and mission.kind in ("formation", "none"):  # none: for `start`
        from gcs.control.avoidance import AvoidanceParams

        avoid = AvoidanceParams()
        rebuild_s = cfg.map.avoid_rebuild_s * cfg.time_factor  # wall seconds in the config; the station: fleet clock
    return Station(fleet, [e.url.datagrams for e in entries], live_map=None if mapsvc is None else mapsvc.live,
                   avoid=avoid, signing=station_signing(cfg), guard=guard,
                   **({} if rebuild_s is None else {"avoid_rebuild_s": rebuild_s}))


def station_signing(cfg: RunConfig):
    """The one Signing of ``cfg``'s [signing] (shared by every link), its clock set to now; None without."""
    if cfg.signing is None:
        return None
    from protocols.codec import Signing

    s = cfg.signing
    sg = Signing(s.key, link_id=s.link_id, require=s.require)
    sg.advance(time.time())
    return sg


def run_service(cfg: RunConfig, stop: threading.Event, on_stop=None) -> RunResult:
    shell = _Shell(cfg, stop)
    try:
        shell.open()
        shell.loop()
        interrupted = stop.is_set()
        if interrupted and on_stop is not None:
            on_stop()
        return RunResult(shell.fleet, shell.sc, shell.ticks, shell.late_total, interrupted)
    finally:
        shell.close()


class _Shell:
    """The I/O around one Station: links, inbox, clock, tlog, map I/O, status, loop stats."""

    #: fleets of [limits] inputs_per_tick_rovers (256) or more apply what they took once per tick, just before
    #: control (Shell.tick), not every FLUSH_S: a batch's fixed cost (~1-2 ms: the columnar walk, the position
    #: gate, the slow columns) is then paid once per tick, not once per rover-host sample (bench/gcs_hotpath.py
    #: --batches; docs/scale.md)
    flush_per_tick = False

    def __init__(self, cfg: RunConfig, stop: threading.Event) -> None:
        self.cfg, self.stop = cfg, stop
        self.fleet, self.sc, self.entries = build_fleet(cfg)
        self.flush_per_tick = self.fleet.n >= cfg.limits.inputs_per_tick_rovers
        if self.flush_per_tick:
            log.info("inputs applied once per tick (%d rovers; [limits] inputs_per_tick_rovers = %d)", self.fleet.n,
                     cfg.limits.inputs_per_tick_rovers)
        lim = cfg.limits
        # the boundary the optional parts (map, tlog, status) run behind (gcs.io.guard)
        self.guard = Guard(retry_min_s=lim.retry_min_s, retry_max_s=lim.retry_max_s)
        self.inbox = BoundedQueue(lim.inbox_max)
        self.t0 = time.monotonic()
        self.factor = cfg.time_factor
        self.session = self.status_pub = self.mapsvc = self.station = self.router_watch = self.operator = None
        self.status_gate = None  # whether the status is worth building (gcs.io.status_gate)
        self.route_keys = None  # the Zenoh rovers' up keys declared in the session (gcs.io.zenoh_routes)
        self.presences: Presences | None = None  # the rovers' liveliness, one subscriber per fleet
        self.standby = None  # [standby]: gcs.io.standby.Standby (None: always active)
        self.links: list = []
        self.sender: LinkSender | None = None  # gcs.io.send_batch (after the links are open)
        self.receivers: list[ZenohFleetReceiver] = []  # and ZenohHostReceiver (rover hosts)
        self.host_out: dict = {}  # slot -> its rover host's ZenohHostSender (zenoh://F/N?host=H)
        self.host_senders: list = []
        self.tlog = open_tlog(cfg, self.guard) if cfg.tlog else None
        self.splitters = [FrameSplitter(stream=not e.url.datagrams) for e in self.entries]
        self.ticks = self.late_total = 0
        self.stats = LoopStats(max_samples=lim.stats_samples)
        self.period = 1.0 / (cfg.tick_rate_hz * self.factor)  # wall seconds per tick
        self.next_hb = self.next_status = self.t0
        # The status is published half a period after the tick that found it due, not right after the
        # setpoints: the rovers' side (on this machine the sims, which share the cores) handles those
        # setpoints in the first part of the period, and the status build must not take the CPU then.
        self.status_at = None  # monotonic time the pending status is published at (None: none pending)
        self.status_s = 0.0  # time spent publishing since the previous tick (counted in the next tick's "status")
        self.gc_frozen = False  # the heap built by the start-up and bring-up moved out of the collector's scans
        self.drained = self.t0  # monotonic time up to which every frame that arrived has been handled
        # Zenoh samples taken but not decoded yet (feed_taken), with their fleet receive times
        self.taken_links: list[int] = []
        self.taken_datas = Records()  # (the rover hosts' datagrams left in their samples: protocols.records)
        self.taken_now: list[float] = []
        self.next_flush = self.t0  # monotonic time the next coalesced flush is due at

    def fleet_now(self, mono: float) -> float:
        return self.t0 + self.factor * (mono - self.t0)

    # ------------------------------------------------------------ wiring

    def open(self) -> None:
        cfg, entries = self.cfg, self.entries
        if cfg.map is not None:  # first: a bad map state or an unwritable map directory is refused before the network
            from .mapservice import MapService
            self.mapsvc = MapService(cfg, self.sc, self.fleet, guard=self.guard)
        if cfg.zenoh is not None:
            z = cfg.zenoh
            self.session = open_zenoh(z.mode, z.connect, z.listen, z.open_timeout_s, self.stop,
                                      security=zenoh_security(cfg))
            self.status_pub = self.session.declare_publisher(keys.status(cfg.fleet))
            self.status_gate = StatusGate(self.status_pub)
            from .router_watch import RouterWatch

            self.router_watch = RouterWatch(self.session, lambda up, rx: self.inbox.put(
                (0, ROUTER_UP if up else ROUTER_DOWN, rx), essential=True))
        self.station = build_station(cfg, self.fleet, entries, self.mapsvc, guard=self.guard)
        log.info("security: Zenoh %s; MAVLink signing %s", "none" if cfg.zenoh is None else
                 "INSECURE (plain tcp, no auth, no ACL)" if cfg.security.insecure else
                 f"TLS + mTLS + user/password as role {cfg.security.role!r}",
                 "off" if cfg.signing is None else
                 "on (" + ("unsigned frames dropped" if cfg.signing.require else "unsigned frames accepted")
                 + f"; batches hashed by {SHA256_BATCH})")
        if self.session is not None and cfg.standby is None:  # operator commands on fleet/<name>/cmd (gcs.io.operator)
            self.on_role(True)
        zrovers = [(i, e.url, e.sysid) for i, e in enumerate(entries) if isinstance(e.url, ZenohUrl)]
        if zrovers:  # per fleet a receiver of the rovers' own up keys and / or of its rover hosts' up keys
            self.receivers, self.host_out = ground_wiring(self.session, zrovers, cfg.limits.zenoh_fifo)
            self.host_senders = list({id(s): s for s in self.host_out.values()}.values())
            # their samples routed from Zenoh's cache, not matched against every key (gcs.io.zenoh_routes)
            self.route_keys = RouteKeys(self.session, [(u.fleet, s) for _, u, s in zrovers if u.host is None],
                                        hosts=sorted({(u.fleet, u.host) for _, u, _ in zrovers if u.host is not None}))
        inbox = self.inbox
        presences = self.presences = Presences(self.session)  # one liveliness subscriber per fleet
        # a udpin link locks to the first peer with the rover's sysid (and our signature when required)
        key = cfg.signing.key if cfg.signing is not None and cfg.signing.require else None
        for i, e in enumerate(entries):
            link = open_link(e.url, self.session, expect_sysid=e.sysid, signing_key=key)
            self.links.append(link)
            if hasattr(link, "on_presence"):  # Zenoh: the rover's liveliness token vanished -> lost at once
                link.on_presence = lambda present, rx, _i=i: inbox.put((_i, None if present else ABSENT, rx),
                                                                       essential=True)
            if isinstance(e.url, ZenohUrl):
                link.host_out = self.host_out.get(i)  # ?host=H: sent in the host's sample (flush_hosts)
                link.presence = presences.of(e.url.fleet)
                link.start(None)  # received by the fleet's receiver
            else:
                link.start(lambda data, rx, _i=i: inbox.put((_i, data, rx)))
        presences.start()
        self.sender = LinkSender(self.links)  # a tick's setpoints handed to each rover host in one call
        log.info("fleet %r: %d rovers %s; tick %.1f Hz, time factor %.2f, lost after %.1f s",
                 cfg.fleet, len(entries), ", ".join(f"{e.role}={e.url}" for e in entries[:20])
                 + (f", ... ({len(entries) - 20} more)" if len(entries) > 20 else ""), cfg.tick_rate_hz,
                 self.factor, cfg.lost_timeout_s)
        if cfg.standby is not None:  # hot standby: active or following (gcs.io.standby)
            from .standby import Standby
            self.standby = Standby(self.session, cfg, self)

        ctl = getattr(getattr(self.fleet, "mission", None), "controller", None)
        if ctl is not None and hasattr(ctl, "engine_name"):  # what the formation controller evaluates
            log.info("controller: fuzzy, %s (follower map mirror-symmetric), length scale ratio %.4g; follower: %s",
                     ctl.engine_name, ctl.formation.length_ratio, ctl.formation.frames_name)

    def on_role(self, active: bool) -> None:
        """Active: serve operator commands; standby: not (gcs.io.standby calls this on a change)."""
        if active and self.operator is None:
            from .operator import OperatorCommands, audit_path
            self.operator = OperatorCommands(self.session, self.cfg.fleet, audit_path(self.cfg))
        elif not active and self.operator is not None:
            self.guard.call("close", self.operator.close, always=True)
            self.operator = None

    def send(self, i: int, frames: list[bytes]) -> None:
        if not frames:
            return
        self.links[i].send(b"".join(frames))
        if self.tlog is not None:
            self.tlog.write(frames, time.time())

    def send_all(self, out) -> None:
        if self.standby is not None and not self.standby.active:
            return  # a standby says nothing to the rovers
        for i, frames in out:
            self.send(i, frames)
        self.flush_hosts()

    def flush_hosts(self) -> None:
        """What was sent to rover-host rovers since the last flush: one sample per host."""
        for sender in self.host_senders:
            sender.flush()

    # ------------------------------------------------------------ inputs

    def handle(self, i: int, data, rx: float) -> int:
        """One inbox item: bytes from link i (or a presence change); returns the number of events."""
        if data is None:
            return 0
        if data is ABSENT:
            self.send_all(self.station.link_down(i, self.fleet_now(rx), "liveliness token gone"))
            return 0
        if data is ROUTER_UP or data is ROUTER_DOWN:
            client = self.cfg.zenoh is not None and self.cfg.zenoh.mode == "client"  # reaches rovers via the router only
            self.send_all(self.station.router_state(data is ROUTER_UP, self.fleet_now(rx), lose_rovers=client))
            return 0
        if self.tlog is not None:
            self.tlog.write(self.splitters[i].split(data), time.time() - (time.monotonic() - rx))
        return self.station.feed(i, data, self.fleet_now(rx))

    def take_zenoh(self, rc: ZenohFleetReceiver) -> int:
        """What waits in one fleet's Zenoh FIFO, stamped with one receive time, into the
        accumulated batch (decoded by ``feed_taken``); returns the number of samples."""
        links, datas = rc.take(ZENOH_POLL_MAX)
        if not links:
            return 0
        rx = time.monotonic()
        if self.tlog is not None:
            wall = time.time()
            for i, data in zip(links, datas):
                self.tlog.write(self.splitters[i].split(data), wall)
        now_s = self.fleet_now(rx)
        self.taken_links += links
        self.taken_datas += datas
        self.taken_now += [now_s] * len(links)
        return len(links)

    def feed_taken(self) -> None:
        """Decode the Zenoh samples taken so far as one batch (Station.feed_batch: positions together)."""
        if self.taken_links:
            self.station.feed_batch(self.taken_links, self.taken_datas, self.taken_now)
            self.taken_links, self.taken_datas, self.taken_now = [], Records(), []

    def flush(self) -> None:
        """Apply the batch handled so far (positions vectorised) and send what it calls for."""
        self.feed_taken()
        self.send_all(self.station.flush())
        self.next_flush = time.monotonic() + FLUSH_S

    def inputs(self, now: float, due: float) -> None:
        """Between ticks: everything that has arrived, in one batch (bounded); if nothing
        had, wait for the next item until the tick is due."""
        clock, counts = time.perf_counter, self.fleet.counts
        c0 = clock()
        n_ev0 = counts["events"]
        n_items = 0
        pass_start = time.monotonic()
        backlog = False
        for rc in self.receivers:
            got = self.take_zenoh(rc)
            n_items += got
            backlog |= got >= ZENOH_POLL_MAX
        while True:
            if n_items >= INBOX_PASS_MAX:
                backlog = True
                break
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                break
            self.feed_taken()  # in arrival order: the Zenoh samples taken before this item first
            self.handle(*item)
            n_items += 1
        waiting = n_items or self.taken_links or self.station.has_pending
        command = self.operator is not None and not self.operator.queries.empty()
        due_now = pass_start >= self.next_flush or due - pass_start <= FLUSH_S
        flushed = bool(waiting and (command or (due_now and not self.flush_per_tick)))
        if flushed:
            self.flush()  # coalesced: each batch has a fixed cost (numpy passes), applied at most every FLUSH_S
        if command:  # commands are applied on this thread, between two batches
            self.operator.serve(self.station, self.fleet_now(time.monotonic()), self.send_all)
        if not backlog:  # everything that arrived before this pass is handled
            self.drained = pass_start
        if n_items or flushed:  # (a flush of what earlier passes took is inputs time too, and its events)
            self.stats.add_inputs(clock() - c0, counts["events"] - n_ev0)
        if n_items:
            return
        try:
            poll_s = (POLL_PER_TICK_S if self.flush_per_tick else POLL_S) if self.receivers else 0.05
            item = self.inbox.get(timeout=min(due - now, poll_s))
        except queue.Empty:
            if not self.receivers:
                self.drained = time.monotonic()
            return
        c0 = clock()
        self.feed_taken()
        n_ev = self.handle(*item)
        self.flush()
        self.stats.add_inputs(clock() - c0, n_ev)

    # ------------------------------------------------------------ the loop

    def loop(self) -> None:
        """Tick k is due at t0 + k * period (wall); late ticks are skipped, never bursted;
        between ticks: inputs, and the pending status when its time has come."""
        k = 0
        clock = time.perf_counter
        while not self.stop.is_set():
            due = self.t0 + k * self.period
            now = time.monotonic()
            if now < due:
                if self.status_at is not None and now >= self.status_at:
                    c0 = clock()
                    self.publish_status(now)
                    self.status_at = None
                    self.status_s += clock() - c0
                    continue
                self.inputs(now, due)
                continue
            done, late = self.tick(now, due)
            k += 1 + late
            if done and self.fleet.operations.service:  # a service stays up: rovers held, disarmed
                log.info("mission over after %.1f s (fleet clock); idle", self.fleet.mission_time_s)
                self.send_all(self.station.mission_over(self.fleet_now(now)))
                continue
            if done:
                log.info("mission over after %.1f s (fleet clock)", self.fleet.mission_time_s)
                if self.cfg.mission.disarm_at_end:  # [mission] disarm_at_end: HOLD, then disarm
                    self.send_all(self.station.mission_over(self.fleet_now(now)))
                break

    def _freeze_heap(self) -> None:
        """Once, when the mission starts: what the start-up and the bring-up built (links, codecs,
        the fleet's tables) lives as long as the process; ``gc.freeze`` takes it out of the cyclic
        collector's scans (each full collection walked it; ~1-2 us per rover-tick at 1000 rovers,
        bench/gcs_hotpath.py). Garbage made later is collected as before."""
        gc.collect()
        gc.freeze()
        self.gc_frozen = True
        log.info("mission started: %d long-lived objects frozen out of the garbage collector's scans",
                 gc.get_freeze_count())

    def tick(self, now: float, due: float) -> tuple[bool, int]:
        """One tick at wall time ``now``: control, setpoints, heartbeats (1 Hz wall), status
        scheduling, map I/O, timings. Returns (mission over, ticks skipped as late)."""
        if self.standby is not None and not self.standby.poll(now):
            if self.flush_per_tick and (self.taken_links or self.station.has_pending):
                self.flush()  # a standby's telemetry is applied once per tick too
            return False, int((now - due) / self.period)  # standby: telemetry only, no tick
        clock = time.perf_counter
        c_in = clock()
        if self.flush_per_tick:  # what waits in the Zenoh FIFOs now is this tick's too
            for rc in self.receivers:
                self.take_zenoh(rc)
        if self.taken_links or self.station.has_pending:  # what arrived is applied before control
            n_ev0 = self.fleet.counts["events"]
            self.flush()
            self.stats.add_inputs(clock() - c_in, self.fleet.counts["events"] - n_ev0)
        c0 = clock()
        hb = now >= self.next_hb
        if hb:
            self.next_hb = now + HB_PERIOD_S
        if self.station.signing is not None:  # signing timestamps follow the wall clock (restarts are not replays)
            self.station.signing.advance(time.time())
        out = self.station.tick(self.fleet_now(now), drained_s=self.fleet_now(self.drained), heartbeat=hb)
        self.ticks += 1
        c1 = clock()
        out.stamp_ms = int(time.monotonic() * 1000)
        # encoded and sent rover by rover, so the first setpoints are on their way while the rest are
        # encoded (the two parts are still timed apart)
        enc_s = send_s = 0.0
        t_e = c1
        if self.tlog is None:  # per chunk: the tick's setpoints go to each rover host in one call
            for idx, datas in out.chunks():
                t_s = clock()
                enc_s += t_s - t_e
                self.sender.send(idx, datas)
                t_e = clock()
                send_s += t_e - t_s
        else:  # link by link, each send written to the tlog
            for i, frames in out:
                t_s = clock()
                enc_s += t_s - t_e
                self.send(i, frames)
                t_e = clock()
                send_s += t_e - t_s
        if self.host_senders:  # the tick's frames for rover hosts: one put per host
            self.flush_hosts()
            send_s += clock() - t_e
        c3 = clock()
        if self.status_at is not None:  # still pending (no idle time in the last period): publish now
            self.publish_status(now)
            self.status_at = None
        if now >= self.next_status:
            if self.router_watch is not None:
                self.router_watch.poll()  # the watch without transport events; a missed loss with them
            self.status_at = now + self.period / 2
            self.next_status = now + 1.0 / self.cfg.status_rate_hz
        if self.mapsvc is not None:
            self.guard.call("map", self.mapsvc.poll, now, self.fleet_now(now))
        if self.standby is not None:
            self.guard.call("standby", self.standby.after_tick, now)
        c4 = clock()
        in_mission = self.fleet.mission_start_s is not None
        if in_mission and not self.gc_frozen:
            self._freeze_heap()
        self.stats.tick(now, c1 - c0, enc_s, send_s, c4 - c3 + self.status_s,
                        int(np.count_nonzero(out.setpoints.send_mask)), in_mission)
        self.status_s = 0.0
        late = int((now - due) / self.period)
        self.late_total += late
        self.stats.late += late if in_mission else 0
        return out.done, late

    def publish_status(self, now_mono: float, always: bool = False) -> None:
        if self.status_pub is not None and (self.standby is None or self.standby.active):
            if always or self.status_gate.due(now_mono):  # built only while someone subscribes (gcs.io.status_gate)
                self.guard.call("status", self._publish_status, now_mono)

    def _publish_status(self, now_mono: float) -> None:
        # The status of a big fleet is tens of thousands of short-lived dicts, lists and floats, all freed
        # by reference counting right after encoding, so the cyclic collector is paused while it is built:
        # otherwise the build sets off collections, now and then a full one over the whole heap (offline,
        # 1000 rovers, 400k-object heap, 30 builds: max 68 ms with the collector on, 10 ms paused; live
        # at 1000 rovers it costs ~14 ms CPU per status with the collector paused).
        was_enabled = gc.isenabled()
        gc.disable()
        try:
            compact = len(self.links) >= COMPACT_STATUS_ROVERS
            st = self.station.status(self.fleet_now(now_mono),
                                     {i: getattr(link, "state", "") for i, link in enumerate(self.links)}, compact)
            map_st = st.pop("map", None)
            wall0 = time.time() - (self.fleet_now(now_mono) - self.t0) / self.factor  # wall time at fleet time t0
            for a in st.get("alarms", ()):
                a["since_wall"] = _iso(wall0 + (a["since_s"] - self.t0) / self.factor)
            st["fleet"] = self.cfg.fleet
            st["time_factor"] = self.factor
            st["tick"] = {"rate_hz": self.cfg.tick_rate_hz, "ticks": self.ticks, "late": self.late_total,
                          "last_ms": self.stats.last_ms()}
            if map_st is not None:
                st["map"] = map_st | self.mapsvc.io_status()
            if self.operator is not None:
                st["commands"] = dict(self.operator.counts)
            st["faults"] = self.guard.status()
            st["bounds"] = self.bounds()
            if self.standby is not None:
                st["standby"] = self.standby.status()
            payload = keys.encode_status(st, compact)
            del st
        finally:
            if was_enabled:
                gc.enable()
        self.status_pub.put(payload)

    def bounds(self) -> dict:
        """The bounded queues and buffers: sizes, high water marks, what each dropped."""
        b = {"inbox": self.inbox.status(), "recording": self.fleet.recording.status()}
        if self.mapsvc is not None and self.mapsvc.pub is not None:
            b["map_queries"] = self.mapsvc.pub.queries_status()
        if self.tlog is not None:
            b["tlog"] = self.tlog.status()
        return b

    # ------------------------------------------------------------ shutdown

    def close(self) -> None:
        """Rovers to HOLD first: each send on its own, before anything that can fail (disk, map,
        status); confirmed from their heartbeats (up to [limits] hold_confirm_s); then the rest is
        closed, each step behind the fault boundary."""
        standby = self.standby is not None and not self.standby.active
        hold = {} if standby else self._send_hold()  # a standby never steered the rovers
        self._confirm_hold(hold)
        g = self.guard
        if self.standby is not None:
            g.call("close", self.standby.close, always=True)
        if hold:
            if self.tlog is not None:
                g.call("tlog", self._tlog_frames, hold)
            self.publish_status(time.monotonic(), always=True)
        for rc in self.receivers:
            if hasattr(rc, "counts"):  # rover hosts: samples and records taken, dropped by reason
                log.info("rover hosts of fleet %r: %s", rc.fleet, rc.counts)
            g.call("close", rc.close, always=True)
        if self.route_keys is not None:
            g.call("close", self.route_keys.close, always=True)
        if self.router_watch is not None:
            g.call("close", self.router_watch.close, always=True)
        if self.operator is not None:
            g.call("close", self.operator.close, always=True)
        if self.presences is not None:
            g.call("close", self.presences.close, always=True)
        for link in self.links:
            g.call("close", link.close, always=True)
        for sender in self.host_senders:
            g.call("close", sender.close, always=True)
        if self.mapsvc is not None:
            g.call("map", self.mapsvc.close, always=True)  # last save + publish
        if self.session is not None:
            if self.status_pub is not None:
                g.call("close", self.status_pub.undeclare, always=True)
            g.call("close", self.session.close, always=True)
        if self.tlog is not None:
            g.call("tlog", self.tlog.close, always=True)
            st = self.tlog.status()
            log.info("wrote %d frames to %s (%d rotations; %d lost in %d gaps)", st["frames"], self.tlog.path,
                     st["rotations"], st["frames_lost"], st["gaps_total"] + (1 if st["paused"] else 0))
        self.stats.close(time.monotonic())
        cfg = self.cfg
        if cfg.stats is not None and g.call("stats", self.stats.write, cfg.stats,
                                            {"rovers": len(self.entries), "tick_rate_hz": cfg.tick_rate_hz},
                                            default=False, always=True) is not False:
            log.info("wrote loop timings to %s", cfg.stats)
        if self.station is not None:
            n = len(self.station.codecs)
            log.info("ticks %d, late (skipped) %d; link counters %s", self.ticks, self.late_total,
                     self.station.counters() if n <= 20 else f"({n} links; see fleet status)")
            if n <= 20:
                log.info("links: %s", {i: getattr(link, "state", "") for i, link in enumerate(self.links)})
        if g.outages_total or g.alarms():
            log.warning("faults in this run: %s", json.dumps(g.status()))

    def _send_hold(self) -> dict[int, list[list[bytes]]]:
        """HOLD (two copies) to every rover we may have armed or steered; each send guarded on its own."""
        if not self.links or self.station is None:
            return {}
        try:
            out = self.station.stop(self.fleet_now(time.monotonic()))
        except Exception:  # a bug; never let it skip the closing
            log.exception("while building the HOLD commands")
            return {}
        hold: dict[int, list[list[bytes]]] = {}
        failed = 0
        for i, frames in out.control:
            if hold and i == out.control[0][0]:  # the next copy (station.stop): in its own host samples
                self.guard.call("hold", self.flush_hosts)
            hold.setdefault(i, []).append(frames)
            try:
                self.links[i].send(b"".join(frames))
            except Exception as exc:  # noqa: BLE001 - one rover's link must not keep HOLD from the others
                failed += 1
                self.guard.failed("hold", exc)
        self.guard.call("hold", self.flush_hosts)
        log.info("sent HOLD to %d rover(s)%s", len(hold), f" ({failed} sends failed)" if failed else "")
        return hold

    def _confirm_hold(self, hold: dict) -> None:
        """Read telemetry until every rover sent HOLD reports mode HOLD in its heartbeat, or
        hold_confirm_s passes; half-way, HOLD again to those that have not."""
        wait_s = self.cfg.limits.hold_confirm_s
        if not hold or wait_s <= 0:
            return
        try:
            fleet, slots = self.fleet, np.array(sorted(hold))
            t0 = time.monotonic()
            start = fleet.last_heartbeat_s[slots].copy()
            resent = False
            while True:
                now = time.monotonic()
                fresh = fleet.last_heartbeat_s[slots] > start
                ok = fresh & (fleet.mode[slots] == int(P.RoverMode.HOLD))
                if ok.all() or now - t0 >= wait_s:
                    break
                if not resent and now - t0 >= wait_s / 2:
                    resent = True
                    for i in slots[~ok].tolist():
                        self.guard.call("hold", self.links[i].send, b"".join(hold[i][0]))
                    self.guard.call("hold", self.flush_hosts)
                self._drain_inputs(min(t0 + wait_s, now + 0.02))
            missing = [self.fleet.slots[i].name for i in slots[~ok].tolist()]
            log.info("HOLD confirmed by %d of %d rover(s) from their heartbeats in %.2f s%s", int(ok.sum()),
                     len(slots), time.monotonic() - t0, f"; not confirmed: {', '.join(missing[:20])}" if missing else "")
        except Exception:  # noqa: BLE001 - confirming is a report; closing must go on
            log.exception("while confirming HOLD")

    def _drain_inputs(self, until: float) -> None:
        """What arrived (the fleet is STOPPED: it only updates its telemetry), until ``until`` at most."""
        self.feed_taken()
        for rc in self.receivers:
            rc.poll(self.handle, ZENOH_POLL_MAX)
        try:
            item = self.inbox.get(timeout=max(0.0, min(until - time.monotonic(), POLL_S if self.receivers else 0.02)))
        except queue.Empty:
            pass
        else:
            self.handle(*item)
        self.flush()

    def _tlog_frames(self, hold: dict) -> None:
        t = time.time()
        for copies in hold.values():
            for frames in copies:
                self.tlog.write(frames, t)


def open_tlog(cfg: RunConfig, guard: Guard) -> TlogWriter:
    """The .tlog of ``cfg`` (rotating, capped; its faults raise the ``tlog`` alarm); a tlog that cannot
    be opened at start is a ConfigError (one line, exit 2): an operator is there to fix it."""
    lim = cfg.limits

    def fault(exc):
        guard.failed("tlog", exc)

    try:
        return TlogWriter(cfg.tlog, segment_bytes=int(lim.tlog_segment_mib * MIB), total_bytes=int(lim.tlog_total_mib * MIB),
                          retry_s=lim.retry_min_s, retry_max_s=lim.retry_max_s, on_fault=fault,
                          on_resume=lambda: guard.recovered("tlog"))
    except OSError as exc:
        raise ConfigError(f"{cfg.tlog}: cannot write the tlog ({exc.strerror or exc}); make {cfg.tlog.parent} "
                          f"writable or set another [fleet] tlog in {cfg.source}") from None


def _iso(wall_s: float) -> str:
    """UTC wall time, ISO 8601 with milliseconds."""
    from datetime import datetime, timezone

    return datetime.fromtimestamp(wall_s, timezone.utc).isoformat(timespec="milliseconds")
