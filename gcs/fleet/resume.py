"""A rover back from LOST resumes on its first position (issue 14, docs/multihost.md). Pure: no I/O.

A rover lost while it was commanded (ACTIVE or STALE) and armed in GUIDED at its last heartbeat
is, after a cut link, usually still armed in GUIDED and still streaming: its own setpoint timeout
stopped it, nothing else changed (its stream rates and its mode last until it reboots). Going
through the whole bring-up again (streams, GUIDED, ready, arm: four round trips, each retried
after ``retry_s`` when an answer is lost, and first the wait for its 1 Hz heartbeat) kept it
standing 1-1.5 s longer than needed, and seconds longer when a request or an answer was lost
right after the repair (docs/multihost.md, "After the repair").

So such a rover (``resumable``) goes LOST -> ACTIVE on its first accepted position after the loss
(the table's ``(LOST, POSE_FRESH)``), as a STALE one does on a fresh position; the rejoin speed
cap applies as for any rover back in the formation. Its heartbeat while LOST, armed in GUIDED, is
held back for ``wait_s``: if no position comes meanwhile (its streams do not flow), the heartbeat
goes through the table as before (LOST -> REQUEST_STREAMS: streams requested again, the bring-up).
A heartbeat not armed in GUIDED goes through the table at once (-> WAITING_OPERATOR). A rover
resumed on a position whose first heartbeat then says it is no longer armed in GUIDED (disarmed or
switched during the loss; ArduPilot ignores setpoints outside GUIDED meanwhile) waits for the
operator with the reason "back after LOST, ...", as it would have without the shortcut. A reboot
(boot time gone back) never resumes. Lost during its bring-up: the bring-up goes on, as before.
"""

from __future__ import annotations

import math

import numpy as np

from .bringup import Phase

COMMANDED = (Phase.ACTIVE, Phase.STALE)


class Resume:
    """Per rover (n,): may resume on a position, when its held-back heartbeat came, whether it was
    resumed without a heartbeat since the loss."""

    def __init__(self, n: int, wait_s: float) -> None:
        self.wait_s = float(wait_s)
        self.resumable = np.zeros(n, dtype=bool)
        self.held_heartbeat_s = np.full(n, math.nan)
        self.unconfirmed = np.zeros(n, dtype=bool)
        self.resumed = 0  # how many times a rover resumed on its first position
        #: when each rover last resumed: the lost timeout counts from it until its next heartbeat
        self.resumed_s = np.full(n, -math.inf)

    def on_transition(self, i: int, before: Phase, after: Phase, guided_armed: bool, now_s: float = 0.0) -> None:
        """Bookkeeping at every phase change of rover ``i`` (the fleet's one transition point)."""
        if after is Phase.LOST and before is not Phase.LOST:
            self.resumable[i] = before in COMMANDED and guided_armed
            self.unconfirmed[i] = False
        elif before is Phase.LOST and after is not Phase.LOST:
            self.resumable[i] = False
            self.unconfirmed[i] = after is Phase.ACTIVE and math.isnan(self.held_heartbeat_s[i])
            if after is Phase.ACTIVE:
                self.resumed += 1
                self.resumed_s[i] = now_s
        self.held_heartbeat_s[i] = math.nan

    def hold_heartbeat(self, i: int, lost: bool, guided_armed: bool, now_s: float) -> bool:
        """A heartbeat of rover ``i``: True = held back (LOST, resumable, armed in GUIDED: wait for a
        position first)."""
        if lost and self.resumable[i] and guided_armed:
            if math.isnan(self.held_heartbeat_s[i]):
                self.held_heartbeat_s[i] = now_s
            return True
        return False

    def heard(self, i: int) -> None:
        """A heartbeat of rover ``i`` went through the table: a resumed rover is confirmed (until
        then, ``unconfirmed[i]``: a heartbeat not armed in GUIDED counts as one back after LOST)."""
        self.unconfirmed[i] = False

    def on_positions(self, slots, lost, rebooted) -> np.ndarray:
        """Mask over the rovers ``slots`` (distinct) with an accepted position now (``lost``,
        ``rebooted``: masks over them): those that resume (the caller feeds (LOST, POSE_FRESH))."""
        s = np.asarray(slots, dtype=np.intp)
        return np.asarray(lost, dtype=bool) & self.resumable[s] & ~np.asarray(rebooted, dtype=bool)

    def due(self, now_s: float) -> np.ndarray:
        """Rovers whose held-back heartbeat waited ``wait_s`` without a position: they take the
        bring-up path (their streams are requested again)."""
        due = np.flatnonzero(self.resumable & (now_s - self.held_heartbeat_s >= self.wait_s))
        self.resumable[due] = False
        return due
