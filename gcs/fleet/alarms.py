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
SILENT = "zenoh-silent"


@dataclass
class Alarm:
    rover: str
    cause: str
    since_s: float

    def as_dict(self) -> dict:
        return {"rover": self.rover, "cause": self.cause, "since_s": round(float(self.since_s), 3)}


class Alarms:
    """Active alarms by key; rover LOST alarms over Zenoh classified after ``grace_s``.

    A rover whose loss is covered by a group alarm (the router, or every Zenoh rover at
    once) gets no alarm of its own; if it is still LOST ``rejoin_s`` after the group
    alarm cleared, it gets one ("not heard since ...")."""

    def __init__(self, names, zenoh_mask, grace_s: float = 0.5, rejoin_s: float = 3.0, lines=None) -> None:
        self.names = list(names)
        self._rover_names = set(self.names)
        self.lines = lines  # the fleet's budget of per-rover lines (gcs.fleet.pacing.LineBudget), None: no limit
        self.zenoh = [bool(z) for z in zenoh_mask]
        self.grace_s, self.rejoin_s = float(grace_s), float(rejoin_s)
        self.active: dict[str, Alarm] = {}
        # slot -> (cause, since_s, due_s): LOST, its alarm not raised yet
        self._pending: dict[int, tuple[str, float, float]] = {}
        self._grouped: set[int] = set()  # LOST, covered by a group alarm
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
        log.log(self._level(rover), "ALARM %s: %s (since t=%.1f s fleet clock)", rover, cause, now_s)
        return True

    def clear(self, key: str, now_s: float, why: str = "") -> None:
        a = self.active.pop(key, None)
        if a is not None:
            log.log(self._level(a.rover), "alarm cleared %s: %s%s after %.1f s", a.rover, a.cause, f" ({why})" if why else "",
                        now_s - a.since_s)

    def _level(self, rover: str) -> int:
        """WARNING; a rover's own alarm line at DEBUG once the fleet's line budget is spent (5000 rovers
        going LOST at once: the status lists them all; the fleet's summary counts the lines)."""
        if self.lines is None or rover not in self._rover_names or self.lines.allow():
            return logging.WARNING
        return logging.DEBUG

    def alarms(self) -> list[dict]:
        return [a.as_dict() for a in sorted(self.active.values(), key=lambda a: (a.since_s, a.rover))]

    # ------------------------------------------------------------ rovers lost / back

    def rover_lost(self, slot: int, cause: str, now_s: float) -> None:
        """Rover ``slot`` is LOST now because of ``cause``."""
        if not self.zenoh[slot]:
            self.set(f"lost:{slot}", self.names[slot], f"LOST: {cause}", now_s)
        elif ROUTER in self.active or SILENT in self.active:
            log.info("rover %r lost with the others (%s)", self.names[slot], cause)
            self._grouped.add(slot)
        else:
            self._pending[slot] = (cause, now_s, now_s + self.grace_s)

    def rover_back(self, slot: int, now_s: float) -> None:
        self._pending.pop(slot, None)
        self._grouped.discard(slot)
        self.clear(f"lost:{slot}", now_s, "heard again")
        if SILENT in self.active and self.zenoh[slot]:  # the network is there: the others are their own case
            self.clear(SILENT, now_s, f"{self.names[slot]} heard again")
            self._ungroup(now_s, "not heard since another Zenoh rover was", self.grace_s)

    def router_lost(self, now_s: float, detail: str = "the session's router transport closed",
                    unreachable: bool = True) -> None:
        """The Zenoh session reports its router gone: one alarm for every Zenoh rover
        (``unreachable``: a client session, whose rovers are all cut off with it)."""
        n = sum(self.zenoh)
        self._grouped.update(self._pending)
        self._pending.clear()
        for slot, z in enumerate(self.zenoh):
            if z and self.active.pop(f"lost:{slot}", None) is not None:
                self._grouped.add(slot)
        self.set(ROUTER, "router", f"Zenoh router lost ({detail})"
                 + (f"; {n} Zenoh rover(s) unreachable" if unreachable else ""), now_s)

    def router_back(self, now_s: float) -> None:
        self.clear(ROUTER, now_s, "router connected again")
        self.clear(SILENT, now_s, "router connected again")
        self._ungroup(now_s, "not heard since the Zenoh router came back", self.rejoin_s)

    def _ungroup(self, now_s: float, cause: str, wait_s: float) -> None:
        for slot in self._grouped:
            self._pending[slot] = (cause, now_s, now_s + wait_s)
        self._grouped.clear()

    def update(self, now_s: float, lost) -> None:
        """Classify the held-back LOST alarms that are due; ``lost`` (R,) bool: LOST now."""
        if not self._pending:
            return
        due = [s for s, (_, _, t_due) in self._pending.items() if now_s >= t_due]
        if not due:
            return
        zen = [s for s, z in enumerate(self.zenoh) if z]
        if len(zen) > 1 and all(lost[s] for s in zen) and all(s in self._pending for s in zen):
            first = min(t for _, t, _ in self._pending.values())
            self._grouped.update(self._pending)
            self._pending.clear()
            self.set(SILENT, "router", f"every Zenoh rover ({len(zen)}) silent at once: router or network lost?",
                     first)
            return
        for s in due:
            cause, t, _ = self._pending.pop(s)
            if lost[s]:
                self.set(f"lost:{s}", self.names[s], f"LOST: {cause}", t)
