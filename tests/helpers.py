"""Shared helpers for the process-level tests: free loopback ports and waiting
on a condition with a deadline (never a fixed sleep for an outcome)."""

from __future__ import annotations

import socket
import time


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (TCP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.01):
    """Return pred()'s first truthy value; AssertionError naming `what` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(poll_s)  # polling interval, not a wait for an outcome
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
