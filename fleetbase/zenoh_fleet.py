"""Both ends of a fleet's MAVLink key space on Zenoh, for many rovers at once.

    ground side (gcs):  ZenohFleetReceiver  <- fleet/F/rover/*/mavlink/up
    vehicle side (sim): ZenohVehicles        <- fleet/F/rover/*/mavlink/down,
                        a BLOCK publisher per rover on .../mavlink/up and a
                        liveliness token .../alive

Each receives through ONE wildcard subscriber whose samples wait in a FIFO
inside Zenoh (not in Python callbacks), drained by the owner's loop thread with
``poll()``. Why: with a Python callback per sample, Zenoh's threads take the
GIL for every sample (tens of thousands per second for a big fleet) and the
loop thread's own work, publisher puts above all, waits for it. Here Zenoh's
threads never run Python for MAVLink. The receive time is the time the loop
takes the sample out. A full FIFO makes Zenoh wait (back-pressure), it never
drops. The sessions come from ``fleetbase.zenoh_session.open_zenoh``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from protocols import keys

from .fence import Fence

FIFO_CAPACITY = 1 << 16


def _undeclare(*decls) -> None:
    for d in decls:
        if d is not None:
            try:
                d.undeclare()
            except Exception:  # the session may already be closed; nothing left to free
                pass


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
        """Hand up to ``limit`` waiting samples to ``handle(slot, data, rx_monotonic_s)``;
        returns how many were taken (the unknown and fenced ones included)."""
        sub, slots, n, fence = self._sub, self._slot_of_key, 0, self.fence
        if sub is None:
            return 0
        while n < limit:
            sample = sub.try_recv()
            if sample is None:
                break
            n += 1
            slot = slots.get(str(sample.key_expr))
            if slot is None:
                self.unknown += 1
                continue
            if fence is not None:
                att = sample.attachment
                if not fence.accept(slot, None if att is None else att.to_bytes()):
                    continue
            handle(slot, sample.payload.to_bytes(), time.monotonic())
        return n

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
    ``poll`` hands ``(sysid, data, rx)``. Down samples for rovers of the fleet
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

    def poll(self, handle: Callable[[int, bytes, float], object], limit: int) -> int:
        """Hand up to ``limit`` waiting down samples to ``handle(sysid, data, rx_monotonic_s)``."""
        return 0 if self._fifo is None else self._fifo.poll(handle, limit)

    def take(self, limit: int) -> tuple[list[int], list[bytes]]:
        """Up to ``limit`` waiting down samples at once, as (sysids, payloads) in arrival order."""
        return ([], []) if self._fifo is None else self._fifo.take(limit)

    def send(self, sysid: int, payload: bytes) -> None:
        """Put ``payload`` (whole frames) on rover ``sysid``'s up key."""
        self._pubs[sysid].put(payload)

    def close(self) -> None:
        """Undeclare everything (idempotent); the session stays the caller's."""
        if self._fifo is not None:
            self._fifo.close()
        _undeclare(*self._tokens, *self._pubs.values())
        self._tokens, self._pubs, self._fifo = [], {}, None
