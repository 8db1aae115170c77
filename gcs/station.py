"""The ground station without I/O: bytes in, bytes out, time always a parameter.

A :class:`Station` owns what `gcs run` keeps between two inputs: one
``protocols.codec.MavCodec`` per link, the fleet core (``gcs.fleet.core.Fleet``)
with the mission its tick steps (``fleet.mission``: a ``FormationMission``; the
seam for other mission kinds and operator commands), the live map
(``gcs.mapping.live.LiveMap``, optional) and the avoidance stage of the tick
(:class:`MapAvoidance`, installed as ``fleet.avoid``). The shell (``gcs.io.service``)
owns sockets, Zenoh, files and the clock, and calls::

    feed(link, data, now_s) -> events      decode, buffer (any number of times)
    feed_batch(links, datas, now_s)        feed many datagrams, positions decoded together
    flush() -> Outgoing                    apply the buffered batch
    receive(link, data, now_s) -> Outgoing feed + flush (a batch of one)
    receive_batch(items) -> Outgoing       feed each (link, data, now_s) + flush
    link_down(link, now_s, why) -> Outgoing   the transport says the rover is gone
    tick(now_s, ...) -> Outgoing           supervisor, control, avoidance, setpoints
    stop(now_s) -> Outgoing                HOLD to every rover (shutdown)
    command(payload, now_s) -> (Reply, Outgoing)   an operator command (protocols.command)
    mission_over(now_s) -> Outgoing        a service's mission ended (gcs.fleet.operations)
    status(now_s, link_state) -> dict      fleet-status/1 (without the shell's fields)
    export_mission(now_s, epoch) -> dict   the mission state (gcs.fleet.mission_state)
    import_mission(state, now_s, advance_s) resume that mission at the same progress

A batch is applied as the fleet applies it in production (``Fleet.on_events``):
positions of the whole batch vectorised, the last per rover winning; sensor
reports go into the map with the rover's pose when they arrived, taken from the
same converted positions (one conversion per GLOBAL_POSITION_INT); a mission with
``observe_fan`` (gcs.fleet.explore.ExploreMission) also gets each OBSTACLE_DISTANCE
of its rover, with the fleet time of that rover's latest position.

:class:`Outgoing` is what to send: per link, lists of frames (each list goes out
as one write / datagram, as the codec packed it). Setpoints and heartbeats are
encoded when iteration reaches them (the whole tick's setpoints in one batch, then
its heartbeats): iterate an Outgoing once, before the next call to the station. Map deltas are not in it: the live map queues them and the
shell makes them durable, then visible (``LiveMap.take_pending``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs.fleet.core import Fleet, Send, TickOutput
from gcs.fleet.wire import SetpointCache, encode_send, setpoint_frames
from gcs.mapping.live import LiveMap
from gcs.mapping.mavlink_adapter import Pose
from protocols import profile as P
from protocols.codec import GlobalPosition, MavCodec, ObstacleDistance, Signing
from protocols.codec.batch import _slow_into, feed_columns, gcs_heartbeats
from protocols.codec.batch_walk import feed_inbox
from protocols.codec.batch_slow import with_events
from protocols.codec.tally import LinkTally
from protocols.codec.events import Attitude, Heartbeat, LocalPosition, SysStatus

__all__ = ["Station", "Outgoing", "MapAvoidance"]


@dataclass
class Outgoing:
    """Frames for the links: ``control`` (bring-up / shutdown commands, encoded),
    then the setpoints of ``setpoints`` and the heartbeats (encoded while iterated).

    Iterating yields ``(link, frames)``: send ``b"".join(frames)`` on ``link``; it is derived from
    :meth:`chunks` (one representation: ``_chunks``, the lazily encoded part)."""

    control: list[tuple[int, list[bytes]]] = field(default_factory=list)
    setpoints: TickOutput | None = None
    done: bool = False  # the mission is over
    #: the setpoints' time_boot_ms; read when iteration reaches them (the shell may stamp late)
    stamp_ms: int = 0
    _chunks: Callable[[Outgoing], Iterator[tuple[list[int], list[bytes]]]] | None = None

    def __iter__(self) -> Iterator[tuple[int, list[bytes]]]:
        yield from self.control
        if self._chunks is not None:
            for links, datas in self._chunks(self):
                for link, data in zip(links, datas):
                    yield link, [data]  # (a setpoint or a heartbeat: one frame each)

    def chunks(self) -> Iterator[tuple[list[int], list[bytes]]]:
        """What iterating yields, grouped: ``(links, datas)`` with ``datas[k]`` the joined
        frames for ``links[k]``, in the same order (the whole tick's setpoints, then its
        heartbeats, as one chunk each: the shell hands them to a rover host in one call)."""
        for link, frames in self.control:
            yield [link], [b"".join(frames)]
        if self._chunks is not None:
            yield from self._chunks(self)

    def by_link(self) -> dict[int, list[bytes]]:
        """Everything, encoded now: link -> its frames in sending order."""
        out: dict[int, list[bytes]] = {}
        for link, frames in self:
            out.setdefault(link, []).extend(frames)
        return out


class MapAvoidance:
    """The avoidance stage of the tick: repulsion from the live map (rocks, mines,
    border, swept; rover-rover) blended into the commands of the masked rovers that
    drive forward, in world units (``gcs.control.avoidance``, vectorised).

    The repulsion field is rebuilt only when the map changed, at most every
    ``rebuild_s`` (fleet-clock seconds)."""

    def __init__(self, live: LiveMap, params, rebuild_s: float) -> None:
        self.live, self.params, self.rebuild_s = live, params, float(rebuild_s)
        self.field = None
        self.field_builds = 0
        self._field_seq = -1
        self._next_field_s = -math.inf

    def _refresh(self, now_s: float) -> None:
        from gcs.control.avoidance import build_field

        m = self.live.map
        if m.seq != self._field_seq and now_s >= self._next_field_s:
            g = m.grid
            self.field = build_field(m.rock, m.mine, m.swept, g.cell_size_m, (g.origin_x_m, g.origin_y_m),
                                     g.area_size_m)
            self._field_seq, self._next_field_s = m.seq, now_s + self.rebuild_s
            self.field_builds += 1

    def __call__(self, x, y, th, v, w, mask, now_s: float, rover_mask=None):
        """(v, w) world units (units/s, rad/s CCW) with the repulsion blended in where ``mask & (v > 0)``."""
        from gcs.control.avoidance import blend, repulsion

        self._refresh(now_s)
        if self.field is None or not np.any(mask):
            return v, w
        rep = repulsion(self.field, x, y, th, self.params, rover_mask=rover_mask)
        vb, wb = blend(v, w, th, rep, self.params)
        use = mask & (v > 0)
        return np.where(use, vb, v), np.where(use, wb, w)


SLOW_EVENTS = frozenset({Attitude, Heartbeat, LocalPosition, SysStatus})  # the event kinds of a SlowBlock


def _slow_lead(evs) -> int:
    """How many events lead ``evs`` that are positions or of a SlowBlock's kinds."""
    for j, ev in enumerate(evs):
        cls = ev.__class__
        if cls is not GlobalPosition and cls not in SLOW_EVENTS:
            return j
    return len(evs)


def _pending_slow(pending: list, slow, times, start: int, k: int) -> int:
    """The SlowBlock rows from ``start`` of the samples up to ``k`` (inclusive) into ``pending`` as one
    item ``(None, rows, their times)``; returns where the next rows start."""
    cut = int(np.searchsorted(slow.order, k, side="right"))
    if cut > start:
        rows = slow.rows(start, cut)
        pending.append((None, rows, times[rows.order]))
    return max(cut, start)


class Station:
    """Codecs, fleet, map and avoidance of one ground station; no I/O, no clock.

    ``datagrams[i]``: link i carries datagrams (UDP, Zenoh) rather than a byte
    stream (TCP, serial). ``live_map``: the map sensor reports go into (None: no
    map). ``avoid``: ``gcs.control.avoidance.AvoidanceParams`` to make avoidance
    a stage of the tick (needs ``live_map``), its field rebuilt at most every
    ``avoid_rebuild_s`` fleet-clock seconds. ``signing``: a
    ``protocols.codec.Signing`` shared by every link's codec (every frame sent is
    signed, frames from the rovers checked; see the codec counters). ``guard``: the shell's fault boundary
    (``gcs.io.guard.Guard``): map updates run behind it as part ``map.update``, so a
    failing map never ends fleet control (None: they raise).
    """

    def __init__(self, fleet: Fleet, datagrams: Sequence[bool], *, live_map: LiveMap | None = None,
                 avoid=None, avoid_rebuild_s: float = 0.5, system_id: int = P.GCS_SYSTEM_ID,
                 component_id: int = P.GCS_COMPONENT_ID, signing: Signing | None = None, guard=None) -> None:
        if len(datagrams) != fleet.n:
            raise ValueError(f"one link per rover: {len(datagrams)} links for {fleet.n} rovers")
        if avoid is not None and live_map is None:
            raise ValueError("avoidance from the map needs a map (live_map)")
        self.fleet = fleet
        self.sysids = [s.sysid for s in fleet.slots]
        #: MAVLink 2 signing shared by every link (None: off); the shell advances its clock
        self.signing = signing
        # one stream space per link: rover N of two Zenoh fleets are two rovers; a rover on two links is
        # heard on both (the duplicate check); all we send shares one timestamp order
        self.codecs = [MavCodec(system_id=system_id, component_id=component_id, datagrams=bool(d), signing=signing,
                                signing_space=i) for i, d in enumerate(datagrams)]
        self.map = live_map
        self.guard = guard
        self.avoidance = None
        if avoid is not None:
            self.avoidance = MapAvoidance(live_map, avoid, avoid_rebuild_s)
            fleet.avoid = self._avoid_stage
        #: every link a plain datagram codec (no signing, the fast path; fixed at construction)
        self._plain = signing is None and all(c.datagrams and c.fast_path for c in self.codecs)
        self._signed_walk = signing is not None and all(c.datagrams and c.fast_path for c in self.codecs)
        self._pending: list[tuple] = []  # (link, event, now_s) decoded, applied by flush()
        self._passed: list[tuple] = []  # scratch: events the fleet passes on (sensor reports)
        self._setpoints = SetpointCache()  # the tick's selection and setpoint rows, kept between ticks
        self._tally = LinkTally(self.codecs)  # the walk's frames / events per link (read through the codecs)

    @property
    def mission(self):
        """The mission the tick steps (``fleet.mission``)."""
        return self.fleet.mission

    # ---------------------------------------------------------------- inputs

    def feed(self, link: int, data: bytes, now_s: float) -> int:
        """Decode bytes that arrived on ``link`` at ``now_s``; buffer the events
        for :meth:`flush`. Returns the number of events."""
        evs = self.codecs[link].feed(data)
        if evs:
            self._pending.extend((link, ev, now_s) for ev in evs)
        return len(evs)

    def feed_batch(self, links: Sequence[int], datas: Sequence[bytes], now_s: float | Sequence[float]) -> int:
        """:meth:`feed` for many datagrams in arrival order, that arrived at ``now_s`` (one
        time for all, or one per datagram): the GLOBAL_POSITION_INT samples decoded together
        (``protocols.codec.batch.feed_many``: same events, same counters). Returns the number of events."""
        pending, n = self._pending, 0
        times = [now_s] * len(links) if isinstance(now_s, (int, float)) else now_s
        if self.map is not None:  # sensor reports to place: every position and slow stream as an event
            outs, block = feed_columns(self.codecs, links, datas)
            if block is not None:
                for k, ev in zip(block.order.tolist(), block.events()):
                    outs[k] = [ev, *outs[k]]
                block = None
            slow = None
        else:  # the slow streams as columns too (gcs.fleet.slow_columns applies them)
            outs, block, slow = feed_inbox(self.codecs, links, datas, self._plain, self._signed_walk,
                                           self._tally)  # one columnar walk when plain
        if block is None and slow is not None:
            _slow_into(outs, slow)
            slow = None
        if block is None:
            for link, evs, t in zip(links, outs, times):
                if evs:
                    n += len(evs)
                    pending.extend((link, ev, t) for ev in evs)
            return n
        some = [k for k, evs in enumerate(outs) if evs]  # the samples with events past the columns (few)
        # The fleet applies a batch's positions after its other events, in arrival order (Fleet.on_events):
        # the block's and those decoded one by one (in samples of several frames) are merged in sample order.
        deferred = []  # (sample index, item): positions the codec decoded
        times_a = np.asarray(times, dtype=float)
        slow_at = 0  # the slow rows before each sample's own events (arrival order), the rest at the end
        if slow is not None:
            n += int(np.count_nonzero(slow.valid))
            # the slow streams the codecs decoded (e.g. after a heartbeat that came before the position) join
            # the block in their places: the block is cut only where another kind of event arrived
            # (those before any other kind of event in their sample)
            extra = [(k, links[k], ev) for k in some for ev in outs[k][:_slow_lead(outs[k])]
                     if ev.__class__ in SLOW_EVENTS]
            if extra:
                slow = with_events(slow, extra)
        for k in some:
            link, evs, t = links[k], outs[k], times[k]
            if evs:
                n += len(evs)
                lead = 0 if slow is None else _slow_lead(evs)
                for j, ev in enumerate(evs):
                    cls = ev.__class__
                    if cls is GlobalPosition:
                        deferred.append((k, (link, ev, t)))
                    elif slow is None:
                        pending.append((link, ev, t))
                    elif j >= lead:  # after the slow rows of the samples up to this one
                        slow_at = _pending_slow(pending, slow, times_a, slow_at, k)
                        pending.append((link, ev, t))
        if slow is not None:
            _pending_slow(pending, slow, times_a, slow_at, len(links))
        block_t = times_a[block.order]
        n += len(block)
        prev = 0
        for k, item in deferred:
            cut = int(np.searchsorted(block.order, k, side="right"))  # the block's rows of samples up to k
            if cut > prev:
                pending.append((None, block.rows(prev, cut), block_t[prev:cut]))
                prev = cut
            pending.append(item)
        if prev < len(block):
            pending.append((None, block.rows(prev, len(block)), block_t[prev:]))
        return n

    @property
    def has_pending(self) -> bool:
        """Events fed but not applied yet (see :meth:`flush`)."""
        return bool(self._pending)

    def flush(self) -> Outgoing:
        """Apply the buffered batch: fleet state (positions vectorised), then the
        sensor reports into the map. Returns the commands it calls for."""
        if not self._pending:
            return Outgoing()
        passed = self._passed
        sends = self.fleet.on_events(self._pending, passed if self.map is not None else None)
        self._pending = []
        if passed:
            live, sysids = self.map, self.sysids
            fan = getattr(self.fleet.mission, "observe_fan", None)  # a mission that uses the live fans
            guard = self.guard
            for link, ev, pose in passed:
                if guard is None:
                    live.apply(ev, sysids[link], None if pose is None else Pose(*pose))
                else:
                    guard.call("map.update", live.apply, ev, sysids[link], None if pose is None else Pose(*pose))
                if fan is not None and ev.__class__ is ObstacleDistance and ev.sysid == sysids[link]:
                    fan(link, ev, float(self.fleet.pose_s[link]))
            passed.clear()
        return Outgoing(self._encode(sends))

    def receive(self, link: int, data: bytes, now_s: float) -> Outgoing:
        """A batch of one: :meth:`feed` then :meth:`flush`."""
        self.feed(link, data, now_s)
        return self.flush()

    def receive_batch(self, items: Iterable[tuple[int, bytes, float]]) -> Outgoing:
        """``(link, data, now_s)`` items in arrival order, applied as one batch."""
        for link, data, now_s in items:
            self.feed(link, data, now_s)
        return self.flush()

    def link_down(self, link: int, now_s: float, why: str = "link down") -> Outgoing:
        """The transport reports the rover of ``link`` gone (e.g. Zenoh liveliness):
        the batch so far is applied first, then the rover is lost at once."""
        out = self.flush()
        out.control += self._encode(self.fleet.on_link_down(link, now_s, why))
        return out

    def router_state(self, up: bool, now_s: float, detail: str = "", lose_rovers: bool = True) -> Outgoing:
        """The Zenoh session reports its router gone (``up`` False: one alarm,
        gcs.fleet.alarms; with ``lose_rovers``, a client session, every Zenoh rover
        LOST at once) or back (the alarm clears; the rovers come back by HEARTBEAT)."""
        out = self.flush()
        if up:
            self.fleet.checks.router_back(now_s)
        else:
            out.control += self._encode(self.fleet.checks.router_lost(now_s, detail or "router transport closed",
                                                                       lose_rovers))
        return out

    # ---------------------------------------------------------------- outputs

    def tick(self, now_s: float, *, drained_s: float | None = None, stamp_ms: int = 0,
             heartbeat: bool = False) -> Outgoing:
        """One tick of the fleet (supervisor, formation control, limits, avoidance)
        at fleet time ``now_s``. ``drained_s``: fleet time up to which every frame
        that arrived is handled (see ``Fleet.supervise``); ``stamp_ms``: the
        setpoints' time_boot_ms (the shell's wall clock, protocols/README.md);
        ``heartbeat``: also a GCS HEARTBEAT on every link (after the setpoints).
        The setpoints are encoded while the result is iterated, stamped with its
        ``stamp_ms`` then (the shell may set it after the tick, as production does)."""
        out = self.fleet.tick(now_s, drained_s)

        def chunks(o: Outgoing):
            return self._lazy_chunks(out, o.stamp_ms, heartbeat)

        return Outgoing(self._encode(out.sends), out, out.done, stamp_ms, chunks)

    def stop(self, now_s: float, copies: int = 2) -> Outgoing:
        """Shutdown: HOLD to every rover we may have armed or steered, ``copies``
        times (datagrams may be lost)."""
        sends = self.fleet.stop(now_s)
        control: list[tuple[int, list[bytes]]] = []
        for _ in range(copies):
            control += self._encode(sends)
        return Outgoing(control)

    def command(self, payload: bytes, now_s: float, resolve=None):
        """One operator command (protocols.command request bytes) applied at ``now_s``:
        ``(reply, Outgoing)``; the reply (protocols.command.Reply) says accepted or refused and why.
        ``resolve(request) -> dict``: the shell's reading of files a command names (gains, scenario;
        gcs.fleet.operations), CommandError to refuse. Mission commands need ``fleet.operations``."""
        from gcs.fleet.authority import apply_command
        from gcs.fleet.operations import MISSION_COMMANDS, apply_operation
        from protocols.command import CommandError, Reply, decode_request

        req = None
        try:
            req = decode_request(payload)
            loaded = resolve(req) if resolve is not None else {}
        except CommandError as exc:
            return Reply(False, str(exc), None if req is None else req.cmd), Outgoing()
        if req.cmd in MISSION_COMMANDS:
            reply, sends = apply_operation(self.fleet, getattr(self.fleet, "operations", None), req, now_s, loaded)
        else:
            reply, sends = apply_command(self.fleet, req, now_s)
        return reply, Outgoing(self._encode(sends))

    def mission_over(self, now_s: float) -> Outgoing:
        """A service's mission is done: every rover HOLD then disarm, idle until the next start."""
        from gcs.fleet.operations import end_mission

        return Outgoing(self._encode(end_mission(self.fleet, self.fleet.operations, now_s)))

    def status(self, now_s: float, link_state: dict[int, str] | None = None, compact: bool = False) -> dict:
        """fleet-status/1 as far as the station knows it (the shell adds fleet name,
        time factor, tick timings and the map's I/O counters); ``compact``: the rovers
        column-wise (fleet-status/2, gcs.fleet.status_columns), for a big fleet."""
        if compact:
            from gcs.fleet.status_columns import drops_columns, status_compact

            st = status_compact(self.fleet, now_s, drops_columns(self.codecs), link_state)
        else:
            st = self.fleet.status(now_s, self.counters(), link_state)
        if self.map is not None:
            st["map"] = self.map.status()
            if self.avoidance is not None:
                st["map"]["avoid_field_builds"] = self.avoidance.field_builds
        from gcs.fleet.formation_status import formation_status

        st["formation"] = formation_status(self.fleet)  # slots, errors, path near the leader (for gcs web)
        return st

    def export_mission(self, now_s: float, epoch: int = 0) -> dict:
        """The mission state at ``now_s`` (progress, phases, authority, roles; gcs.fleet.mission_state)."""
        from gcs.fleet.mission_state import export_state

        return export_state(self.fleet, now_s, epoch)

    def import_mission(self, state: dict, now_s: float, advance_s: float = 0.0) -> None:
        """Resume the mission of an exported ``state`` at ``now_s``, ``advance_s`` fleet seconds on
        (MissionStateError if it is not this fleet's)."""
        from gcs.fleet.mission_state import import_state

        import_state(self.fleet, state, now_s, advance_s)

    def counters(self) -> dict[int, dict]:
        """Per link: the codec's counts of the peer's junk (plain dicts)."""
        return {i: codec.counters_dict() for i, codec in enumerate(self.codecs)}

    # ---------------------------------------------------------------- helpers

    def _avoid_stage(self, x, y, th, v, w, mask, now_s):
        return self.avoidance(x, y, th, v, w, mask, now_s, rover_mask=self.fleet.have_pose)

    def _encode(self, sends: Iterable[Send]) -> list[tuple[int, list[bytes]]]:
        iv = self.fleet.params.telemetry_intervals_s
        return [(s.slot, encode_send(self.codecs[s.slot], self.sysids[s.slot], s.action, iv, s.params)) for s in sends]

    def _lazy_chunks(self, out: TickOutput, stamp_ms: int, heartbeat: bool):
        """The tick's frames as two chunks: the setpoints (``setpoint_frames``: the bytes and sequence
        numbers ``iter_setpoints`` gives one by one), then a GCS HEARTBEAT on every link."""
        idx, frames = setpoint_frames(self.codecs, self.sysids, out, stamp_ms, self.signing, self._setpoints)
        if idx:
            yield idx, frames
        if heartbeat:
            yield list(range(len(self.codecs))), gcs_heartbeats(self.codecs)
