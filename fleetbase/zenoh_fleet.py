"""Both ends of a fleet's MAVLink key space on Zenoh, for many rovers at once.

    ground side (gcs):  ZenohFleetReceiver  <- fleet/F/rover/*/mavlink/up
    vehicle side (sim): ZenohVehicles        <- fleet/F/rover/*/mavlink/down,
                        a BLOCK publisher per rover on .../mavlink/up and a
                        liveliness token .../alive

and the rover-host form (protocols.hostwire: one sample per host and tick, both ways):

    ground side (gcs):  ZenohHostReceiver   <- fleet/F/host/*/mavlink/up (records demultiplexed
                                               to the rovers configured on each host, the rest counted)
                        ZenohHostSender     -> fleet/F/host/H/mavlink/down (one put per flush)
    vehicle side (sim): HostVehicles        <- fleet/F/host/H/mavlink/down, one publisher on
                                               .../host/H/mavlink/up, a liveliness token per rover

Each receives through ONE wildcard subscriber whose samples wait in a FIFO
inside Zenoh (not in Python callbacks), drained by the owner's loop thread with
``take()``. Why: with a Python callback per sample, Zenoh's threads take the
GIL for every sample (tens of thousands per second for a big fleet) and the
loop thread's own work, publisher puts above all, waits for it. Here Zenoh's
threads never run Python for MAVLink. The receive time is the time the loop
takes the sample out. A full FIFO makes Zenoh wait (back-pressure), it never
drops. The sessions come from ``fleetbase.zenoh_session.open_zenoh``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable

from protocols import hostwire, keys
from protocols.records import Records

from .fence import Fence

FIFO_CAPACITY = 1 << 16
log = logging.getLogger("fleetbase.zenoh_fleet")


def _undeclare(*decls) -> None:
    for d in decls:
        if d is not None:
            try:
                d.undeclare()
            except Exception:  # the session may already be closed; nothing left to free
                pass


def _hand(taken: tuple[list[int], list[bytes]], handle: Callable[[int, bytes, float], object]) -> int:
    """``take``'s (slots, payloads) handed one by one to ``handle(slot, data, rx_monotonic_s)``, all
    with one receive time (as the loop stamps a batch); how many were handed."""
    slots, datas = taken
    rx = time.monotonic()
    for slot, data in zip(slots, datas):
        handle(slot, data, rx)
    return len(slots)


class _KeyFifo:
    """One wildcard subscriber into a Zenoh FIFO; samples are mapped to a slot
    by their exact key, samples on other keys of the wildcard are counted."""

    def __init__(self, session, key_expr: str, slot_of_key: dict[str, int], capacity: int) -> None:
        import zenoh

        self._slot_of_key = dict(slot_of_key)
        self.unknown = 0  # samples on keys of the wildcard that are not ours
        self._sub = session.declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity))
        #: optional fencing (fleetbase.fence.Fence): samples it refuses are dropped, counted there
        self.fence = None

    def poll(self, handle: Callable[[int, bytes, float], object], limit: int) -> int:
        """Hand up to ``limit`` waiting samples to ``handle(slot, data, rx_monotonic_s)`` (``take``,
        one receive time); returns how many were handed."""
        return _hand(self.take(limit), handle)

    def take(self, limit: int) -> tuple[list[int], list[bytes]]:
        """Up to ``limit`` waiting samples at once, as (slots, payloads) in arrival order
        (the unknown ones counted and left out); the caller stamps the batch with one
        receive time. The loop's hot path: no Python call per sample beyond Zenoh's own
        (and the fence's, when one is set: refused samples are left out, counted there)."""
        sub, slots, fence = self._sub, self._slot_of_key, self.fence
        got_slots: list[int] = []
        got: list[bytes] = []
        if sub is None:
            return got_slots, got
        recv = sub.try_recv
        for _ in range(limit):
            sample = recv()
            if sample is None:
                break
            slot = slots.get(str(sample.key_expr))
            if slot is None:
                self.unknown += 1
                continue
            if fence is not None:
                att = sample.attachment
                if not fence.accept(slot, None if att is None else att.to_bytes()):
                    continue
            got_slots.append(slot)
            got.append(sample.payload.to_bytes())
        return got_slots, got

    def close(self) -> None:
        _undeclare(self._sub)
        self._sub = None


class ZenohFleetReceiver(_KeyFifo):
    """Ground side: the up keys of every configured rover of one fleet;
    ``poll`` hands ``(slot, data, rx)`` with the slot given per sysid."""

    def __init__(self, session, fleet: str, slot_of_sysid: dict[int, int], capacity: int = FIFO_CAPACITY) -> None:
        self.fleet = fleet
        super().__init__(session, keys.all_mavlink_up(fleet),
                         {keys.mavlink_up(fleet, s): i for s, i in slot_of_sysid.items()}, capacity)


class ZenohVehicles:
    """Vehicle side for the rovers ``sysids`` of one fleet hosted in this process:
    per rover a publisher (congestion control BLOCK) on its up key and a
    liveliness token; one FIFO subscriber on the fleet's down keys, whose
    ``take`` hands ``(sysids, payloads)``. Down samples for rovers of the fleet
    hosted elsewhere are counted in ``foreign``; samples of a ground station that lost
    its fencing epoch are dropped and counted in ``fence.counts`` (fleetbase.fence)."""

    def __init__(self, session, fleet: str, sysids: Iterable[int], capacity: int = FIFO_CAPACITY) -> None:
        import zenoh

        sysids = tuple(sysids)
        self._pubs: dict = {}
        self._tokens: list = []
        self._fifo: _KeyFifo | None = None
        self.fence: Fence | None = None
        try:
            for sysid in sysids:
                self._pubs[sysid] = session.declare_publisher(
                    keys.mavlink_up(fleet, sysid), congestion_control=zenoh.CongestionControl.BLOCK)
                self._tokens.append(session.liveliness().declare_token(keys.alive(fleet, sysid)))
            self._fifo = _KeyFifo(session, keys.all_mavlink_down(fleet),
                                  {keys.mavlink_down(fleet, s): s for s in sysids}, capacity)
            self._fifo.fence = self.fence = Fence()  # a hot-standby GCS pair's epochs (fleetbase.fence)
        except BaseException:
            self.close()
            raise

    @property
    def foreign(self) -> int:
        return 0 if self._fifo is None else self._fifo.unknown

    def take(self, limit: int) -> tuple[list[int], list[bytes]]:
        """Up to ``limit`` waiting down samples at once, as (sysids, payloads) in arrival order."""
        return ([], []) if self._fifo is None else self._fifo.take(limit)

    def send(self, sysid: int, payload: bytes) -> None:
        """Put ``payload`` (whole frames) on rover ``sysid``'s up key."""
        self._pubs[sysid].put(payload)

    def send_many(self, sysids: list[int], payloads: list[bytes]) -> None:
        """``send`` for each (sysid, payload): one sample per rover."""
        pubs = self._pubs
        for sysid, payload in zip(sysids, payloads):
            pubs[sysid].put(payload)

    def close(self) -> None:
        """Undeclare everything (idempotent); the session stays the caller's."""
        if self._fifo is not None:
            self._fifo.close()
        _undeclare(*self._tokens, *self._pubs.values())
        self._tokens, self._pubs, self._fifo = [], {}, None


# ------------------------------------------------------------------ rover hosts (protocols.hostwire)


_DROPPED = {"malformed": "a malformed host sample",
            "corrupted": "a host sample whose CRC-32 does not match (changed on the way; protocols.hostwire)",
            "foreign_rover": "records for rovers that are not on this host"}


class _HostDemux:
    """Host samples -> per-rover datagrams; per host the counters of protocols.hostwire.demux,
    each reason logged once per host."""

    def __init__(self, tables: dict[int, tuple[str, object]], records: bool = False) -> None:
        self._tables = tables  # fifo slot -> (host name, sysid -> slot lookup array)
        self.counts = {name: hostwire.new_counts() for name, _ in tables.values()}
        self._logged: set[tuple[str, str]] = set()
        #: the datagrams left in their samples (protocols.records.Records) instead of a list of bytes
        self.records = records

    def split(self, fifo_slots: list[int], payloads: list[bytes]) -> tuple[list[int], list[bytes]]:
        slots: list[int] = []
        datas = Records() if self.records else []
        demux = hostwire.demux_records if self.records else hostwire.demux
        for k, payload in zip(fifo_slots, payloads):
            name, table = self._tables[k]
            c = self.counts[name]
            bad = c["malformed"], c["corrupted"], c["foreign_rover"]
            s, d = demux(payload, table, c)
            slots += s
            datas += d
            if bad != (c["malformed"], c["corrupted"], c["foreign_rover"]):
                self._log(name, c)
        return slots, datas

    def _log(self, name: str, c: dict) -> None:
        for reason in ("malformed", "corrupted", "foreign_rover"):
            if c[reason] and (name, reason) not in self._logged:
                self._logged.add((name, reason))
                log.warning("rover host %r: dropped %s (%s so far; counted in its host counters)", name,
                            _DROPPED[reason], c[reason])


class ZenohHostReceiver:
    """Ground side: the up keys of the rover hosts of one fleet; ``hosts``: host name ->
    {sysid: slot} of the rovers configured on it. ``take`` / ``poll`` hand the records of
    those rovers as (slot, datagram), exactly what the rovers' own up keys would have
    carried; records for other sysids are dropped and counted in ``counts[host]``
    (protocols.hostwire.demux), samples on hosts not configured in ``unknown``."""

    def __init__(self, session, fleet: str, hosts: dict[str, dict[int, int]], capacity: int = FIFO_CAPACITY) -> None:
        self.fleet = fleet
        names = sorted(hosts)
        self._demux = _HostDemux({k: (h, hostwire.slot_table(hosts[h])) for k, h in enumerate(names)}, records=True)
        self._fifo = _KeyFifo(session, keys.all_host_up(fleet), {keys.host_up(fleet, h): k for k, h in enumerate(names)},
                              capacity)

    @property
    def counts(self) -> dict[str, dict[str, int]]:
        return self._demux.counts

    @property
    def unknown(self) -> int:
        return self._fifo.unknown

    def take(self, limit: int) -> tuple[list[int], list[bytes]]:
        """The records of up to ``limit`` waiting host samples, as (slots, datagrams) in arrival order."""
        return self._demux.split(*self._fifo.take(limit))

    def poll(self, handle: Callable[[int, bytes, float], object], limit: int) -> int:
        """Hand the records of up to ``limit`` waiting host samples to ``handle(slot, data, rx)``."""
        return _hand(self.take(limit), handle)

    def close(self) -> None:
        self._fifo.close()


class ZenohHostSender:
    """Ground side, one rover host: ``add(sysid, data)`` buffers what a rover's own down key
    would have carried (one record per call, in order), ``flush()`` puts it all as ONE sample
    (congestion control BLOCK) on ``fleet/F/host/H/mavlink/down``, with ``attachment`` (a
    hot-standby GCS's fencing token, fleetbase.fence) when set."""

    def __init__(self, session, fleet: str, host: str) -> None:
        import zenoh

        self.key = keys.host_down(fleet, host)
        self.attachment: bytes | None = None
        self._sysids: list[int] = []
        self._datas: list[bytes] = []
        self._parts: list = []  # what came before ``_datas``: lists of records and FrameRuns, in order
        self._pub = session.declare_publisher(self.key, congestion_control=zenoh.CongestionControl.BLOCK)

    def add(self, sysid: int, data: bytes) -> None:
        self._sysids.append(sysid)
        self._datas.append(data)

    def add_many(self, sysids, datas) -> None:
        """``add`` for each pair, in order (one call for a tick's frames of this host). A run of
        equal-length frames in one buffer (``joined()``: protocols.codec.frame_run.FrameRun) is kept
        whole: the sample takes its buffer in one piece (protocols.hostwire.pack_parts)."""
        self._sysids.extend(sysids)
        if getattr(datas, "joined", None) is None:
            self._datas.extend(datas)
            return
        if self._datas:
            self._parts.append(self._datas)
            self._datas = []
        self._parts.append(datas)

    def flush(self) -> None:
        if not (self._datas or self._parts) or self._pub is None:
            return
        if self._parts:
            payload = hostwire.pack_parts(self._sysids, [*self._parts, self._datas] if self._datas else self._parts)
        else:
            payload = hostwire.pack(self._sysids, self._datas)
        self._sysids, self._datas, self._parts = [], [], []
        if self.attachment is None:
            self._pub.put(payload)
        else:
            self._pub.put(payload, attachment=self.attachment)

    def close(self) -> None:
        _undeclare(self._pub)
        self._pub = None


class HostVehicles:
    """Vehicle side, rover-host form: the rovers ``sysids`` of rover host ``host`` of one fleet.
    One publisher (BLOCK) on the host's up key: ``send_many`` puts the datagrams of all its
    rovers as one sample; a liveliness token per rover; one FIFO subscriber on the host's own
    down key whose ``take`` hands (sysid, datagram) per record. Records for other sysids are
    dropped and counted (``counts``, ``foreign``); the fencing token (fleetbase.fence) is checked
    once per sample, for the host as a whole (``fence.counts``)."""

    def __init__(self, session, fleet: str, host: str, sysids: Iterable[int], capacity: int = FIFO_CAPACITY) -> None:
        import zenoh

        sysids = tuple(sysids)
        self.host = host
        self._pub = None
        self._tokens: list = []
        self._fifo: _KeyFifo | None = None
        self._demux = _HostDemux({0: (host, hostwire.slot_table({s: s for s in sysids}))})
        self.fence: Fence | None = None
        try:
            self._pub = session.declare_publisher(keys.host_up(fleet, host),
                                                  congestion_control=zenoh.CongestionControl.BLOCK)
            for sysid in sysids:
                self._tokens.append(session.liveliness().declare_token(keys.alive(fleet, sysid)))
            down = keys.host_down(fleet, host)
            self._fifo = _KeyFifo(session, down, {down: 0}, capacity)
            self._fifo.fence = self.fence = Fence()  # one epoch state for the host's samples
        except BaseException:
            self.close()
            raise

    @property
    def counts(self) -> dict[str, int]:
        return self._demux.counts[self.host]

    @property
    def foreign(self) -> int:
        return self.counts["foreign_rover"]

    def take(self, limit: int) -> tuple[list[int], list[bytes]]:
        """The records of up to ``limit`` waiting down samples, as (sysids, datagrams) in arrival order."""
        return ([], []) if self._fifo is None else self._demux.split(*self._fifo.take(limit))

    def send_many(self, sysids: list[int], payloads: list[bytes]) -> None:
        """One sample: ``payloads[k]`` (whole frames) for rover ``sysids[k]``, what each rover's up key
        would have carried."""
        if payloads:
            self._pub.put(hostwire.pack(sysids, payloads))

    def send(self, sysid: int, payload: bytes) -> None:
        self.send_many([sysid], [payload])

    def close(self) -> None:
        if self._fifo is not None:
            self._fifo.close()
        _undeclare(*self._tokens, self._pub)
        self._tokens, self._pub, self._fifo = [], None, None


def ground_wiring(session, rovers: Iterable[tuple[int, object, int]], capacity: int = FIFO_CAPACITY):
    """The ground side's Zenoh receivers and rover-host senders for ``rovers``: (slot, ZenohUrl,
    sysid) each. Rovers on their own keys: one ``ZenohFleetReceiver`` per fleet; rovers of a host
    (``?host=H``): one ``ZenohHostReceiver`` per fleet and one ``ZenohHostSender`` per host.
    Returns (receivers, {slot: its host's sender})."""
    own: dict[str, dict[int, int]] = {}
    hosted: dict[str, dict[str, dict[int, int]]] = {}
    for slot, url, sysid in rovers:
        if url.host is None:
            own.setdefault(url.fleet, {})[sysid] = slot
        else:
            hosted.setdefault(url.fleet, {}).setdefault(url.host, {})[sysid] = slot
    receivers: list = []
    senders: dict[int, ZenohHostSender] = {}
    try:
        for fleet, slot_of in own.items():
            receivers.append(ZenohFleetReceiver(session, fleet, slot_of, capacity=capacity))
        for fleet, hosts in hosted.items():
            receivers.append(ZenohHostReceiver(session, fleet, hosts, capacity=capacity))
            for host, slot_of in hosts.items():
                sender = ZenohHostSender(session, fleet, host)
                senders.update((slot, sender) for slot in slot_of.values())
    except BaseException:
        for r in receivers:
            r.close()
        for s in set(senders.values()):
            s.close()
        raise
    return receivers, senders
