"""One Zenoh liveliness subscriber per rover fleet, fanning the rovers' presence out to their links.

Why: a ``ZenohRoverLink`` that declares its own liveliness subscriber (``fleet/F/rover/N/alive``)
with a Python callback gets a thread of its own from zenoh-python (a callback is run "indirect",
through a channel and a thread per subscriber), so a 1000-rover GCS had 1010 threads, 1000 of
them idle (docs/scale.md, Session 8: inputs); a sampling profiler walks all of them per sample.
``FleetPresence`` declares one subscriber on the fleet's wildcard (``keys.all_alive``, which the
router's ACL already grants the gcs role) with ``history=True`` and hands each token's PUT /
DELETE to the links of that sysid, as their own subscriber did: ``link.presence_changed(present,
monotonic_s)`` on Zenoh's thread. Tokens of sysids that no link of ours has are ignored (counted).
"""

from __future__ import annotations

import logging
import threading
import time

from protocols import keys

log = logging.getLogger("fleetbase.presence")


class FleetPresence:
    """The presence of fleet ``fleet``'s rovers for the links ``add``-ed before ``start``."""

    def __init__(self, session, fleet: str) -> None:
        self._session, self.fleet = session, fleet
        self._by_key: dict[str, list] = {}  # the token key of a sysid -> the links of that sysid
        self._sub = None
        self._lock = threading.Lock()
        #: tokens seen of sysids no link here has (another GCS's rovers of the same fleet)
        self.counts = {"other_rover": 0}

    def add(self, link) -> None:
        """Deliver the presence of ``link.url.sysid`` to ``link`` (before ``start``)."""
        if self._sub is not None:
            raise RuntimeError("FleetPresence.add after start: the token history was already delivered")
        self._by_key.setdefault(keys.alive(self.fleet, link.url.sysid), []).append(link)

    def __len__(self) -> int:
        return sum(len(v) for v in self._by_key.values())

    def start(self) -> None:
        """Declare the one wildcard subscriber (the tokens already there come first: history)."""
        import zenoh

        put, by_key = zenoh.SampleKind.PUT, self._by_key

        def on_token(sample) -> None:
            links = by_key.get(str(sample.key_expr))
            if links is None:
                with self._lock:
                    self.counts["other_rover"] += 1
                return
            present, now = sample.kind == put, time.monotonic()
            for link in links:
                link.presence_changed(present, now)

        self._sub = self._session.liveliness().declare_subscriber(keys.all_alive(self.fleet), on_token,
                                                                  history=True)

    def close(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:  # the session may already be closed; nothing left to free
                pass
            self._sub = None


class Presences:
    """The ``FleetPresence`` of each fleet a ground station's Zenoh links belong to: ``of(fleet)``
    while the links are set up (``link.presence = presences.of(url.fleet)`` before ``link.start``),
    then ``start()`` once after them, ``close()`` at the end."""

    def __init__(self, session) -> None:
        self._session = session
        self.hubs: dict[str, FleetPresence] = {}

    def of(self, fleet: str) -> FleetPresence:
        hub = self.hubs.get(fleet)
        if hub is None:
            hub = self.hubs[fleet] = FleetPresence(self._session, fleet)
        return hub

    def start(self) -> None:
        for hub in self.hubs.values():
            hub.start()

    def close(self) -> None:
        for hub in self.hubs.values():
            hub.close()
