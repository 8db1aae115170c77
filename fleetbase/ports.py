"""A free loopback port, for tests, demos and benchmarks that start processes."""

from __future__ import annotations

import socket


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (TCP by default; pass
    ``socket.SOCK_DGRAM`` for UDP). Another process may take it before the
    caller binds it: good enough for loopback tests, not for production."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
