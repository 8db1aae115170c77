"""Is the Zenoh router there? The session's own word, for the fleet's alarms.

zenoh-python >= 1.5 reports transports opening and closing
(``session.info.declare_transport_events_listener``, a PUT when a transport to
another node opens, a DELETE when it closes, ``transport.whatami`` the remote
node's role). A DELETE of the last router transport is "router lost"; a PUT of
one is "router back". Older zenoh: ``session.info.routers_zid()`` is polled.

Measured (zenoh-python 1.10, router killed): the rovers' liveliness DELETEs reach
the GCS first, the router transport DELETE in the same millisecond, and
``routers_zid()`` is still non-empty while the liveliness callbacks run; hence
the alarms' grace (gcs.fleet.alarms) rather than a check at the first DELETE.
For the same reason the watch does not ask ``routers_zid()`` when an event
comes: a DELETE of the router transport can find the closing router still
listed (an idle CI run of tests/test_telemetry_faults.py missed the loss that
way, about one run in four). It keeps the router transports the events name,
added on PUT and removed on DELETE (by zid), and the loop's ``poll`` (1 Hz)
still asks the session: no router listed while the watch says up is a loss
missed, reported then; a router listed at two polls in a row while the watch
says none is a PUT missed.

Events are handed to ``on_change(up, monotonic_s)`` from Zenoh's thread; the
shell puts them in its inbox.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger("gcs.io.router_watch")


class RouterWatch:
    def __init__(self, session, on_change: Callable[[bool, float], None]) -> None:
        import zenoh

        self.session, self.on_change = session, on_change
        self._router, self._delete = zenoh.WhatAmI.ROUTER, zenoh.SampleKind.DELETE
        self._listener = None
        self._lock = threading.Lock()  # events come on Zenoh's thread, polls on the loop's
        #: the router transports open, by zid (str), as the session listed them and the events since
        self._routers = {str(z) for z in session.info.routers_zid()}
        self.up = bool(self._routers)
        self.events = 0
        self._listed_while_down = 0
        info = session.info
        if hasattr(info, "declare_transport_events_listener"):
            try:
                self._listener = info.declare_transport_events_listener(self._event)
            except Exception as exc:  # an API that exists but is refused: poll instead
                log.info("Zenoh transport events unavailable (%s): polling the session's routers", exc)

    @property
    def polling(self) -> bool:
        return self._listener is None

    def _event(self, ev) -> None:
        try:
            transport = ev.transport
            if transport.whatami != self._router:
                return
            zid, closed = str(transport.zid), ev.kind == self._delete
        except Exception:  # an event we cannot read: ask the session instead
            self._reset(self.session.info.routers_zid())
            return
        with self._lock:
            if closed:
                self._routers.discard(zid)
            else:
                self._routers.add(zid)
            self._set(bool(self._routers))

    def poll(self) -> None:
        """Look at the session's routers (the loop calls it at the status rate). Without transport
        events this is the watch; with them it catches a loss the events missed (no router listed)."""
        zids = self.session.info.routers_zid()
        if self._listener is None or not zids:
            self._reset(zids)
            self._listed_while_down = 0
        elif not self.up:  # listed while the events say none: a PUT missed, if two polls in a row say so
            self._listed_while_down += 1
            if self._listed_while_down >= 2:
                self._reset(zids)

    def _reset(self, zids) -> None:
        with self._lock:
            self._routers = {str(z) for z in zids}
            self._set(bool(self._routers))

    def _set(self, up: bool) -> None:
        if up != self.up:
            self.up = up
            self.events += 1
            self.on_change(up, time.monotonic())

    def close(self) -> None:
        if self._listener is not None:
            try:
                self._listener.undeclare()
            except Exception:
                pass
            self._listener = None
