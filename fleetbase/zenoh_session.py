"""The Zenoh session policy every process of the project uses (GCS, bridge,
router, map publisher, simulated rovers): multicast scouting off, shared memory
off, explicit endpoints only; and the one way to open a session with it.

It lived in protocols/ until the transport layer had a home: it is not a wire
contract (the key expressions and payloads, protocols.keys and
protocols.mapwire, are) but how a process joins the network, and it imports the
zenoh package, which the bottom layer protocols/ keeps out of.
"""

from __future__ import annotations

import json
import threading
import time

from fleetbase.links import LinkError


def zenoh_config(mode: str, connect=(), listen=()):
    """zenoh.Config in ``mode`` ("peer", "client", "router") with the project's policy."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return c


def open_zenoh(mode: str, connect=(), listen=(), open_timeout_s: float = 10.0, stop: threading.Event | None = None):
    """Open a session with the project's policy; in client mode keep retrying
    until a router answers, ``open_timeout_s`` passes (LinkError) or ``stop`` is set."""
    import zenoh

    deadline = time.monotonic() + open_timeout_s
    while True:
        try:
            return zenoh.open(zenoh_config(mode, connect, listen))
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                raise LinkError(f"could not open a Zenoh session (mode {mode}, connect={list(connect)}, "
                                f"listen={list(listen)}): {exc}") from None
            time.sleep(0.2)
