"""The rovers' up keys declared in the GCS's Zenoh session, so that Zenoh routes their samples from
a cache instead of matching each sample's key against the whole key tree.

Why: a sample whose key is not a resource of the receiving session's routing tables has its route
computed on arrival, every time (zenoh 1.x ``Resource::get_matches`` over every declared key: the
GCS declares a publisher and a liveliness subscriber per rover, so the tree holds thousands of keys).
Live at 1000 rovers that was about half the GCS process's CPU, on Zenoh's rx threads, outside every
stage the loop times (perf: ``get_matches``, ``keyexpr::intersects``, ``memcmp``; docs/scale.md,
Session 3). A key declared with ``Session.declare_keyexpr`` is such a resource: its route is computed
once and kept until the declarations change. Offline (a router, 1000 publishers, one wildcard FIFO
subscriber, the GCS's per-rover declarations): ~155 us of Zenoh-thread CPU per sample without, ~10
with. No change on the wire, nothing for the rovers to do.
"""

from __future__ import annotations

import logging

from protocols import keys

log = logging.getLogger("gcs.zenoh_routes")


class RouteKeys:
    """The declared up keys of the Zenoh rovers ``(fleet, sysid)`` on their own keys and of the rover
    hosts ``hosts`` ``(fleet, host)`` (protocols.keys.host_up), kept until ``close``."""

    def __init__(self, session, rovers, hosts=()) -> None:
        self._session = session
        self._decls: list = []
        wanted = [(keys.mavlink_up(f, s), f"rover {s} of fleet {f!r}") for f, s in rovers]
        wanted += [(keys.host_up(f, h), f"rover host {h!r} of fleet {f!r}") for f, h in hosts]
        for key, what in wanted:
            try:
                self._decls.append(session.declare_keyexpr(key))
            except Exception as exc:  # noqa: BLE001 - an optimisation: without it samples are still routed
                log.warning("could not declare the up key of %s (%s); its samples are routed uncached", what, exc)

    def __len__(self) -> int:
        return len(self._decls)

    def close(self) -> None:
        for d in self._decls:
            try:
                self._session.undeclare(d)
            except Exception:  # noqa: BLE001 - the session may already be closed
                pass
        self._decls = []
