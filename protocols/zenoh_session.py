"""The Zenoh session policy every process of the project uses (GCS, bridge,
map publisher, simulated rovers): multicast scouting off, shared memory off,
explicit endpoints only. Builds a ``zenoh.Config``; opens nothing."""

from __future__ import annotations

import json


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
