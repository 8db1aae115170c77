"""The map on Zenoh: publisher + snapshot queryable (GCS side) and a healing subscriber (watch side).

Key ``fleet/<F>/map`` (protocols.keys.map_key) carries MAPWIRE messages (protocols/MAPWIRE.md):

* DELTA samples, one per map update, put with congestion control DROP: a slow or
  stalled watcher never blocks the GCS loop; it may miss deltas instead.
* A queryable on the same key answers ``get`` with one SNAPSHOT reply.

A subscriber detects a missing delta from its seq (``seq > s + 1``), re-queries the
snapshot and replaces its map, then applies buffered deltas newer than the snapshot.

Rover positions go on ``fleet/<F>/map/rovers`` (protocols.keys.map_rovers_key, JSON
``fleet-rovers/1``), also DROP.

Zenoh callbacks run on Zenoh threads: they only put into a queue; the owning loop
replies to queries and applies samples.  Sessions are closed in ``close()``.
"""

from __future__ import annotations

import logging
import queue

import numpy as np

from fleetbase.queues import BoundedQueue
from fleetbase.zenoh_session import open_zenoh
from fleetbase.zenoh_session import zenoh_config as _project_config
from protocols import keys
from protocols import mapwire as mw

log = logging.getLogger("gcs.io.mapzenoh")


def zenoh_config(connect=(), listen=(), security=None):
    """Config for the map publisher and watchers (the project policy; ``security`` a
    fleetbase.zenoh_security.ZenohSecurity, None = plain): a client of the router it connects
    to, a peer only when it listens itself (a peer that does not listen is reached by no one:
    a router does not forward between peers)."""
    return _project_config(_mode(connect, listen), connect, listen, security)


def _mode(connect, listen) -> str:
    return "peer" if listen or not connect else "client"


def _open(connect, listen, security):
    """A session with the policy; a client keeps retrying until its peer or router answers (10 s)."""
    return open_zenoh(_mode(connect, listen), connect, listen, 10.0, security=security)


class MapPublisher:
    """``queries_max``: snapshot queries waiting for the owner's loop; more are dropped (counted in
    ``queries_dropped``; the querier's get times out and it asks again)."""

    def __init__(self, fleet: str, connect=(), listen=(), security=None, queries_max: int = 64) -> None:
        import zenoh

        self._z = zenoh
        self.key = keys.map_key(fleet)
        self.session = _open(connect, listen, security)
        self._queries = BoundedQueue(queries_max, on_drop=lambda q: q.drop())
        try:
            self.pub = self.session.declare_publisher(self.key, congestion_control=zenoh.CongestionControl.DROP)
            self.rovers = self.session.declare_publisher(keys.map_rovers_key(fleet),
                                                         congestion_control=zenoh.CongestionControl.DROP)
            self.qbl = self.session.declare_queryable(self.key, self._queries.put)
        except BaseException:
            self.session.close()
            raise
        self.deltas_published = 0
        self.snapshots_served = 0

    @property
    def queries_dropped(self) -> int:
        return self._queries.dropped

    def queries_status(self) -> dict:
        """The bounded query queue: max, waiting, high water, dropped."""
        return self._queries.status()

    def publish_delta(self, data: bytes) -> None:
        self.pub.put(data)
        self.deltas_published += 1

    def publish_rovers(self, time_s: float, names, x, y, th) -> None:
        self.rovers.put(keys.encode_map_rovers(time_s, [
            {"name": n, "x_m": float(a), "y_m": float(b), "heading_rad": float(c)} for n, a, b, c in zip(names, x, y, th)]))

    def has_queries(self) -> bool:
        return self._queries.qsize() > 0

    def serve_queries(self, snapshot_fn, timeout_s: float = 0.0) -> int:
        """Reply to every waiting query with one snapshot (built once). Blocks up to timeout_s for the first."""
        served = 0
        data = None
        while True:
            try:
                q = self._queries.get(timeout=timeout_s) if (timeout_s and served == 0) else self._queries.get_nowait()
            except queue.Empty:
                return served
            try:
                if data is None:
                    data = snapshot_fn()
                q.reply(self.key, data)
                served += 1
                self.snapshots_served += 1
            except Exception as e:   # a query whose peer went away: count, keep serving
                log.debug("query reply failed: %s", e)
            finally:
                try:
                    q.drop()
                except Exception:
                    pass

    def close(self) -> None:
        try:
            self.qbl.undeclare()
        except Exception:
            pass
        self.session.close()


class MapSubscriber:
    """Reconstructs the publisher's map: deltas buffered from the start, snapshot first, gaps healed.

    Call :meth:`poll` from the owning loop; it returns True when the map changed.
    """

    def __init__(self, fleet: str, connect=(), listen=(), security=None, inbox_max: int = 4096) -> None:
        self.key = keys.map_key(fleet)
        self.session = _open(connect, listen, security)
        # bounded: a watcher that falls behind drops deltas (counted) and heals from the seq gap by a snapshot
        self.inbox = BoundedQueue(inbox_max)
        self.rover_inbox = BoundedQueue(64)
        try:
            self.sub = self.session.declare_subscriber(self.key, lambda s: self.inbox.put(s.payload.to_bytes()))
            self.rsub = self.session.declare_subscriber(keys.map_rovers_key(fleet),
                                                        lambda s: self.rover_inbox.put(s.payload.to_bytes()))
        except BaseException:
            self.session.close()
            raise
        self.snap: mw.Snapshot | None = None
        self.rock = self.mine = self.swept = None
        self.seq = -1
        self.buffer: list[mw.Delta] = []
        self.stats = {"snapshots": 0, "deltas": 0, "gaps": 0, "bad": 0, "first": None}
        self.rovers: list[dict] = []

    def request_snapshot(self, timeout_s: float = 2.0) -> bool:
        for reply in self.session.get(self.key, timeout=timeout_s):
            ok = getattr(reply, "ok", None)
            if ok is None:
                continue
            try:
                s = mw.decode_snapshot(ok.payload.to_bytes())
            except mw.MapWireError:
                self.stats["bad"] += 1
                continue
            if self.snap is None or s.seq >= self.seq:
                self.snap = s
                self.rock, self.mine, self.swept = s.rock.copy(), s.mine.copy(), s.swept.copy()
                self.seq = s.seq
                self.stats["snapshots"] += 1
                if self.stats["first"] is None:
                    self.stats["first"] = "snapshot"
                pend, self.buffer = self.buffer, []
                for d in sorted(pend, key=lambda d: d.seq):
                    self._apply(d)
                return True
        return False

    def _apply(self, d: mw.Delta) -> bool:
        if self.rock is None:
            self.buffer.append(d)
            if self.stats["first"] is None:
                pass
            return False
        try:
            new = mw.apply_delta(self.rock, self.mine, self.swept, self.seq, d)
        except mw.SequenceError:
            self.stats["gaps"] += 1
            self.buffer.append(d)
            self.request_snapshot()
            return True
        if new != self.seq:
            self.seq = new
            self.stats["deltas"] += 1
            return True
        return False

    def poll(self, timeout_s: float = 0.1) -> bool:
        changed = False
        try:
            data = self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            data = None
        while data is not None:
            try:
                msg = mw.decode(data)
            except mw.MapWireError:
                self.stats["bad"] += 1
                msg = None
            if isinstance(msg, mw.Delta):
                changed |= self._apply(msg)
            elif isinstance(msg, mw.Snapshot):
                pass
            try:
                data = self.inbox.get_nowait()
            except queue.Empty:
                data = None
        while True:
            try:
                r = self.rover_inbox.get_nowait()
            except queue.Empty:
                break
            try:
                self.rovers = keys.decode_map_rovers(r)["rovers"]
                changed = True
            except ValueError:
                self.stats["bad"] += 1
        if self.rock is None:
            changed |= self.request_snapshot(timeout_s=1.0)
        return changed

    @property
    def T(self) -> np.ndarray | None:
        return None if self.rock is None else (self.rock | self.mine).astype(np.uint8)

    def close(self) -> None:
        self.session.close()
