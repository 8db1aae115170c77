"""The boundary around the optional parts of `gcs run` (map saving / publishing / queries, the
tlog, status publishing): fleet control is the one thing that must not stop.

``Guard.call(part, fn, *args)`` runs ``fn``; an exception from it (any ``Exception``; never
``KeyboardInterrupt`` / ``SystemExit``) is

* logged once per (part, kind) with its traceback, later ones only counted,
* counted (per part, per kind),
* raised as an alarm ``{part, cause, since_s, errors}`` (``alarms()``, in fleet status under
  ``faults``) until the part works again,
* retried with backoff: the part is skipped (``call`` returns ``default`` at once, counted as
  ``skipped``) until ``retry_min_s``, doubling after each failure up to ``retry_max_s``;

and ``call`` returns ``default``: the caller carries on. When the part works again the alarm
closes into an *outage* record ``{part, cause, start_s, end_s, errors, skipped}`` (the recorded gap;
the last ``keep_outages`` are kept, all are counted). Times are wall-clock (``time.time``) seconds
in the records; backoff runs on the monotonic ``clock``.

A kind is the exception's class name plus its errno when it has one (``OSError[28]`` is a full disk,
``OSError[30]`` a read-only file system), so a disk that fills up and then turns read-only logs twice.

Owned by the service loop thread; ``call`` is not meant to be used from several threads at once
(the tlog keeps its own lock and pauses by itself, see gcs.io.tlog).
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field

log = logging.getLogger("gcs.io.guard")


def kind_of(exc: BaseException) -> str:
    errno = getattr(exc, "errno", None)
    name = type(exc).__name__
    return f"{name}[{errno}]" if isinstance(errno, int) else name


def cause_of(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}"[:200] if text else type(exc).__name__


@dataclass
class _Part:
    errors: int = 0
    skipped: int = 0
    calls: int = 0
    by_kind: dict = field(default_factory=dict)
    failing_since_s: float | None = None  # wall clock, first failure of the current outage
    cause: str = ""
    outage_errors: int = 0
    outage_skipped: int = 0
    backoff_s: float = 0.0
    retry_at: float = 0.0  # monotonic


class Guard:
    def __init__(self, *, retry_min_s: float = 1.0, retry_max_s: float = 30.0, keep_outages: int = 20,
                 clock=time.monotonic, wall=time.time) -> None:
        if not (0 < retry_min_s <= retry_max_s):
            raise ValueError(f"need 0 < retry_min_s <= retry_max_s, got {retry_min_s}, {retry_max_s}")
        self.retry_min_s, self.retry_max_s = float(retry_min_s), float(retry_max_s)
        self.clock, self.wall = clock, wall
        self.parts: dict[str, _Part] = {}
        self.outages: deque[dict] = deque(maxlen=keep_outages)
        self.outages_total = 0
        self._logged: set[tuple[str, str]] = set()

    def _part(self, part: str) -> _Part:
        p = self.parts.get(part)
        if p is None:
            p = self.parts[part] = _Part()
        return p

    def ready(self, part: str) -> bool:
        """False while ``part`` waits out its backoff (a call now would be skipped)."""
        p = self.parts.get(part)
        return p is None or p.failing_since_s is None or self.clock() >= p.retry_at

    def retry_now(self, part: str) -> None:
        """End ``part``'s backoff: the next call runs (e.g. one last attempt at shutdown)."""
        p = self.parts.get(part)
        if p is not None:
            p.retry_at = -math.inf

    def failing(self, part: str) -> bool:
        p = self.parts.get(part)
        return p is not None and p.failing_since_s is not None

    def call(self, part: str, fn, *args, default=None, always: bool = False, **kwargs):
        """``fn(*args, **kwargs)`` behind the boundary; ``always``: run it even during the backoff
        (shutdown steps, which have no later retry)."""
        p = self._part(part)
        if not always and p.failing_since_s is not None and self.clock() < p.retry_at:
            p.skipped += 1
            p.outage_skipped += 1
            return default
        p.calls += 1
        try:
            result = fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - the boundary: anything an optional part raises
            self.failed(part, exc)
            return default
        if p.failing_since_s is not None:
            self.recovered(part)
        return result

    def failed(self, part: str, exc: BaseException) -> None:
        """Record a failure of ``part`` (``call`` does this; also for parts that catch their own errors)."""
        p = self._part(part)
        kind = kind_of(exc)
        p.errors += 1
        p.by_kind[kind] = p.by_kind.get(kind, 0) + 1
        if (part, kind) not in self._logged:
            self._logged.add((part, kind))
            log.error("%s failed (%s); fleet control continues, %s is retried with backoff (logged once per kind)",
                      part, cause_of(exc), part, exc_info=exc)
        if p.failing_since_s is None:
            p.failing_since_s = self.wall()
            p.outage_errors = p.outage_skipped = 0
            p.backoff_s = self.retry_min_s
            log.warning("ALARM %s: %s", part, cause_of(exc))
        else:
            p.backoff_s = min(self.retry_max_s, p.backoff_s * 2.0)
        p.cause = cause_of(exc)
        p.outage_errors += 1
        p.retry_at = self.clock() + p.backoff_s

    def recovered(self, part: str) -> None:
        p = self._part(part)
        if p.failing_since_s is None:
            return
        rec = {"part": part, "cause": p.cause, "start_s": round(p.failing_since_s, 3), "end_s": round(self.wall(), 3),
               "errors": p.outage_errors, "skipped": p.outage_skipped}
        self.outages.append(rec)
        self.outages_total += 1
        log.warning("%s works again after %.1f s (%d errors, %d calls skipped): alarm cleared", part,
                    rec["end_s"] - rec["start_s"], p.outage_errors, p.outage_skipped)
        p.failing_since_s = None
        p.cause = ""
        p.backoff_s = 0.0

    def alarms(self) -> list[dict]:
        now = self.wall()
        return [{"part": name, "cause": p.cause, "since_s": round(p.failing_since_s, 3),
                 "for_s": round(now - p.failing_since_s, 1), "errors": p.outage_errors,
                 "retry_in_s": round(max(0.0, p.retry_at - self.clock()), 2)}
                for name, p in self.parts.items() if p.failing_since_s is not None]

    def status(self) -> dict:
        """``faults`` of fleet status: open alarms, recent outages, error counts per part and kind."""
        return {"alarms": self.alarms(), "outages": list(self.outages), "outages_total": self.outages_total,
                "errors": {name: {"errors": p.errors, "skipped": p.skipped, "kinds": dict(p.by_kind)}
                           for name, p in self.parts.items() if p.errors}}
