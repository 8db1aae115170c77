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

Events are handed to ``on_change(up, monotonic_s)`` from Zenoh's thread; the
shell puts them in its inbox.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

log = logging.getLogger("gcs.io.router_watch")


class RouterWatch:
    def __init__(self, session, on_change: Callable[[bool, float], None]) -> None:
        import zenoh

        self.session, self.on_change = session, on_change
        self._router = zenoh.WhatAmI.ROUTER
        self._listener = None
        self.up = bool(session.info.routers_zid())
        self.events = 0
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
            if ev.transport.whatami != self._router:
                return
        except Exception:  # an event we cannot read: ask the session instead
            pass
        self._set(bool(self.session.info.routers_zid()))

    def poll(self) -> None:
        """Without transport events: look at the session's routers (call it from the loop)."""
        if self._listener is None:
            self._set(bool(self.session.info.routers_zid()))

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
