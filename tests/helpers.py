"""Shared helpers for the process-level tests: waiting on a condition with a
deadline (never a fixed sleep for an outcome). Free loopback ports come from
``fleetbase.ports.free_port``."""

from __future__ import annotations

import time


def wait_for(pred, timeout_s: float, what: str, poll_s: float = 0.01):
    """Return pred()'s first truthy value; AssertionError naming `what` after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = pred()
        if got:
            return got
        time.sleep(poll_s)  # polling interval, not a wait for an outcome
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
