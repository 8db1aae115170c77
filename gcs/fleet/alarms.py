"""Fleet alarms: what is wrong now, naming the rover, the cause and the time.

Pure (no clock: every call takes the fleet time ``now_s``; the shell adds the wall
time when it publishes). One :class:`Alarms` per fleet; fleet status lists the
active ones as ``{"rover", "cause", "since_s"}`` (``alarms()``), the log gets one
line when an alarm is raised and one when it clears.

Telling a lost router from silent rovers. When the Zenoh router goes, the GCS's
session drops every rover's liveliness token at once, a few milliseconds before
the session reports its router transport closed (zenoh-python 1.x: liveliness
DELETEs first, then the transport event; measured). So a rover lost over Zenoh is
LOST at once (safety does not wait), but its alarm is held back ``grace_s``
(fleet clock): if the router is reported lost meanwhile (``router_lost``), the
rovers are named in ONE alarm "Zenoh router lost"; if every Zenoh rover of the
fleet went silent within the grace without that signal, also one alarm ("every
Zenoh rover silent at once"); otherwise one alarm per rover with its own cause.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

log = logging.getLogger("gcs.fleet.alarms")

ROUTER = "zenoh-router"


@dataclass
class Alarm:
    rover: str
    cause: str
    since_s: float

    def as_dict(self) -> dict:
        return {"rover": self.rover, "cause": self.cause, "since_s": round(float(self.since_s), 3)}


class Alarms:
    """Active alarms by key; rover LOST alarms classified after ``grace_s``."""

    def __init__(self, names, zenoh_mask, grace_s: float = 0.5) -> None:
        self.names = list(names)
        self.zenoh = [bool(z) for z in zenoh_mask]
        self.grace_s = float(grace_s)
        self.active: dict[str, Alarm] = {}
        self._pending: dict[int, tuple[str, float]] = {}  # slot -> (cause, since_s): lost, not yet classified
        self.raised = 0

    # ------------------------------------------------------------ generic

    def set(self, key: str, rover: str, cause: str, now_s: float) -> bool:
        """Raise (or keep) alarm ``key``; True if it is new. A changed cause is updated, not re-logged."""
        a = self.active.get(key)
        if a is not None:
            a.cause = cause
            return False
        self.active[key] = Alarm(rover, cause, now_s)
        self.raised += 1
        log.warning("ALARM %s: %s (since t=%.1f s fleet clock)", rover, cause, now_s)
        return True

    def clear(self, key: str, now_s: float, why: str = "") -> None:
        a = self.active.pop(key, None)
        if a is not None:
            log.warning("alarm cleared %s: %s%s after %.1f s", a.rover, a.cause, f" ({why})" if why else "",
                        now_s - a.since_s)

    def alarms(self) -> list[dict]:
        return [a.as_dict() for a in sorted(self.active.values(), key=lambda a: (a.since_s, a.rover))]

    # ------------------------------------------------------------ rovers lost / back

    def rover_lost(self, slot: int, cause: str, now_s: float) -> None:
        """Rover ``slot`` is LOST now because of ``cause``."""
        if self.zenoh[slot] and ROUTER in self.active:
            log.info("rover %r lost with the Zenoh router", self.names[slot])
            return
        if self.zenoh[slot]:
            self._pending[slot] = (cause, now_s)
        else:
            self.set(f"lost:{slot}", self.names[slot], f"LOST: {cause}", now_s)

    def rover_back(self, slot: int, now_s: float) -> None:
        self._pending.pop(slot, None)
        self.clear(f"lost:{slot}", now_s, "heard again")

    def router_lost(self, now_s: float, detail: str = "the session's router transport closed",
                    unreachable: bool = True) -> None:
        """The Zenoh session reports its router gone: one alarm for every Zenoh rover
        (``unreachable``: a client session, whose rovers are all cut off with it)."""
        n = sum(self.zenoh)
        for slot in [s for s in self._pending]:
            del self._pending[slot]
        for slot, z in enumerate(self.zenoh):
            if z:
                self.active.pop(f"lost:{slot}", None)
        self.set(ROUTER, "router", f"Zenoh router lost ({detail})"
                 + (f"; {n} Zenoh rover(s) unreachable" if unreachable else ""), now_s)

    def router_back(self, now_s: float) -> None:
        self.clear(ROUTER, now_s, "router connected again")
        self.clear("zenoh-silent", now_s, "router connected again")

    def update(self, now_s: float, lost) -> None:
        """Classify the held-back LOST alarms older than the grace; ``lost`` (R,) bool: LOST now."""
        if not self._pending:
            return
        due = [s for s, (_, t) in self._pending.items() if now_s - t >= self.grace_s]
        if not due:
            return
        zen = [s for s, z in enumerate(self.zenoh) if z]
        if len(zen) > 1 and all(lost[s] for s in zen) and all(s in self._pending for s in zen):
            first = min(t for _, t in self._pending.values())
            self._pending.clear()
            self.set("zenoh-silent", "router",
                     f"every Zenoh rover ({len(zen)}) silent at once: router or network lost?", first)
            return
        for s in due:
            cause, t = self._pending.pop(s)
            if lost[s]:
                self.set(f"lost:{s}", self.names[s], f"LOST: {cause}", t)
