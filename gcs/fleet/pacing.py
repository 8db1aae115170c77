"""Bring-up pacing for big fleets (issue 15, session 4). Pure: no clock, no I/O; the jitter is seeded.

The bring-up table (gcs.fleet.bringup) says *what* to ask a rover (telemetry streams, GUIDED, arm)
and when a request timed out; this module says *when* it goes out, so that a fleet of thousands
does not ask everything at once and then again every ``retry_s`` while the rovers' answers are
still queued behind the first round (what made 5000 rovers cycle REQUEST_STREAMS -> LOST ->
WAITING_OPERATOR -> REQUEST_STREAMS 20 times each, session 3):

* a **token budget per tick** (``frames_per_tick``: the frames of the requests sent in one tick, 17
  for a telemetry request with its parameters, 1 for GUIDED or arm) and a bound on the frames **in
  flight** for the whole fleet (``max_frames_in_flight``: requests sent, neither answered nor timed
  out); what does not fit
  waits in a queue, served **round robin over rover hosts** (one request of each host in turn, in
  the order they were asked), so one big host cannot starve a small one;
* **exponential back-off with jitter per rover** on no answer: the k-th consecutive timeout
  without any answer waits ``retry_s * min(2**k, backoff_max_factor) * (1 + jitter * u)``, u from
  the fleet's seeded generator (a refusal is an answer: refused commands keep ``retry_s``);
* **log lines per fleet**: at most ``lines_per_interval`` per-rover bring-up lines at INFO per
  ``summary_interval_s`` (the rest at DEBUG), and one INFO summary per interval while anything
  happened ("bring-up: 4211 ACTIVE, 789 REQUEST_STREAMS; last 5 s: 812 transitions, ...").

A small fleet never waits: with the queue empty and tokens left a request goes out at once, as
before (3 rovers come up as fast as without pacing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

import numpy as np

from fleetbase.config import setting


@dataclass(frozen=True)
class PacingParams:
    """The pacing knobs; also the ``[fleet.pacing]`` table of a `gcs run` config (gcs.io.config:
    each field a key, bounds checked by fleetbase.config, unknown keys refused)."""

    frames_per_tick: int = setting(4096, ge=1)       #: frames of bring-up requests sent per tick at most
    max_frames_in_flight: int = setting(8192, ge=1)  #: frames of the requests sent and neither answered nor timed out
    backoff_max_factor: float = setting(8.0, ge=1)   #: the back-off on no answer grows to this many retry_s at most
    jitter: float = setting(0.25, ge=0, le=1)        #: + up to this share of the delay, drawn per retry
    seed: int = 0                   #: the jitter's generator (deterministic in tests)
    lines_per_interval: int = setting(40, ge=1)      #: per-rover bring-up lines at INFO per summary interval
    summary_interval_s: float = setting(5.0, gt=0)   #: fleet seconds between two summary lines
    param_tries: int = setting(3, ge=1)  #: a parameter the vehicle does not answer is asked this often per bring-up

    def __post_init__(self) -> None:
        for name in ("frames_per_tick", "max_frames_in_flight", "lines_per_interval", "param_tries"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if not (math.isfinite(self.backoff_max_factor) and self.backoff_max_factor >= 1.0):
            raise ValueError(f"backoff_max_factor must be >= 1, got {self.backoff_max_factor!r}")
        if not (math.isfinite(self.summary_interval_s) and self.summary_interval_s > 0):
            raise ValueError(f"summary_interval_s must be > 0, got {self.summary_interval_s!r}")
        if not (math.isfinite(self.jitter) and 0.0 <= self.jitter <= 1.0):
            raise ValueError(f"jitter must be in [0, 1], got {self.jitter!r}")


def host_groups(slots) -> np.ndarray:
    """(R,) int: the rover host of each slot (``?host=`` of its link, else its sysid space / link)."""
    keys = []
    for s in slots:
        host = parse_qs(urlsplit(s.link).query).get("host")
        keys.append(("host", host[0]) if host else ("net", s.network) if s.network else ("link", s.link))
    index: dict = {}
    return np.array([index.setdefault(k, len(index)) for k in keys], dtype=np.int64)


class Pacer:
    """Per-rover request queue, in-flight marks and back-off streaks of a fleet of ``len(groups)``."""

    def __init__(self, groups, params: PacingParams = PacingParams()) -> None:
        self.p = params
        self.groups = np.asarray(groups, dtype=np.int64)
        n = len(self.groups)
        self.pending = np.zeros(n, dtype=bool)
        self.seq = np.zeros(n, dtype=np.int64)
        self.in_flight = np.zeros(n, dtype=bool)
        self.cost = np.zeros(n, dtype=np.int64)  # frames of the rover's queued or in-flight request
        self.no_answer = np.zeros(n, dtype=np.int64)  # consecutive timeouts without any answer
        self.rng = np.random.default_rng(params.seed)
        self._next_seq = 0
        self.n_pending = self.n_in_flight = self.frames_in_flight = 0
        self.tokens = params.frames_per_tick
        self.lines = LineBudget(params.lines_per_interval)
        self.window = {"transitions": 0, "requests": 0, "retries": 0, "queued": 0, "lost": 0}
        self.totals = dict.fromkeys(self.window, 0)
        self.next_summary_s = -math.inf

    def refill(self) -> None:
        """A new tick: its token budget."""
        self.tokens = self.p.frames_per_tick

    def clear(self, i: int, pending: bool = True) -> None:
        """Rover ``i`` answered (no longer in flight) or moved on (``pending``: its queued request is
        no longer wanted either)."""
        if pending and self.pending[i]:
            self.pending[i] = False
            self.n_pending -= 1
        if self.in_flight[i]:
            self.in_flight[i] = False
            self.n_in_flight -= 1
            self.frames_in_flight -= int(self.cost[i])

    def _fits(self, cost: int) -> bool:
        """A request of ``cost`` frames fits this tick's tokens and the in-flight bound (one bigger than
        the bounds goes alone: the first of a tick, nothing in flight)."""
        if self.tokens >= cost and self.frames_in_flight + cost <= self.p.max_frames_in_flight:
            return True
        return self.tokens == self.p.frames_per_tick and self.frames_in_flight == 0

    def want(self, i: int, cost: int = 1) -> bool:
        """Rover ``i`` has a request of ``cost`` frames to send: True = send it now (counted in flight),
        else queued."""
        self.clear(i)
        self.cost[i] = cost
        if self.n_pending == 0 and self._fits(cost):
            self.tokens -= cost
            self.in_flight[i] = True
            self.n_in_flight += 1
            self.frames_in_flight += cost
            return True
        self.pending[i] = True
        self.n_pending += 1
        self.seq[i] = self._next_seq
        self._next_seq += 1
        self.window["queued"] += 1
        return False

    def release(self) -> list[int]:
        """The queued rovers that may send now: round robin over hosts, oldest first in each, as many
        as this tick's tokens and the in-flight bound allow."""
        room = min(self.tokens, self.p.max_frames_in_flight - self.frames_in_flight)
        if self.n_pending == 0 or (room <= 0 and not self._fits(1)):
            return []
        idx = np.flatnonzero(self.pending)
        g, s = self.groups[idx], self.seq[idx]
        o = np.lexsort((s, g))
        gs = g[o]
        first = np.r_[0, np.flatnonzero(np.diff(gs)) + 1]
        rank = np.arange(len(o)) - np.repeat(first, np.diff(np.r_[first, len(o)]))
        order = idx[o[np.lexsort((s[o], rank))]]
        k = int(np.searchsorted(np.cumsum(self.cost[order]), room, side="right"))
        if k == 0 and self._fits(int(self.cost[order[0]])):
            k = 1  # one request bigger than the bounds, alone
        chosen = order[:k]
        spent = int(self.cost[chosen].sum())
        self.pending[chosen] = False
        self.in_flight[chosen] = True
        self.n_pending -= len(chosen)
        self.n_in_flight += len(chosen)
        self.frames_in_flight += spent
        self.tokens -= spent
        return chosen.tolist()

    def on_timeout(self, i: int, answered: bool) -> None:
        self.no_answer[i] = 0 if answered else self.no_answer[i] + 1

    def delay_s(self, i: int, retry_s: float) -> float:
        """The retry timer of rover ``i``'s request sent now."""
        factor = min(2.0 ** int(self.no_answer[i]), self.p.backoff_max_factor)
        return retry_s * factor * (1.0 + self.p.jitter * float(self.rng.random()))

    def count(self, what: str, k: int = 1) -> None:
        self.window[what] += k
        self.totals[what] += k

    def summary(self, now_s: float, phase_counts: dict[str, int]) -> str | None:
        """The fleet's bring-up line for the interval ending at ``now_s`` (None: not due, or quiet)."""
        if now_s < self.next_summary_s:
            return None
        first = not math.isfinite(self.next_summary_s)
        self.next_summary_s = now_s + self.p.summary_interval_s
        w, quiet = self.window, self.lines.roll()
        if first or not (w["transitions"] or w["requests"] or quiet):
            self.window = dict.fromkeys(w, 0)
            return None
        phases = ", ".join(f"{c} {name}" for name, c in sorted(phase_counts.items(), key=lambda kv: -kv[1]) if c)
        line = (f"bring-up: {phases}; last {self.p.summary_interval_s:g} s: {w['transitions']} transitions, "
                f"{w['requests']} requests sent ({w['retries']} retries, {w['queued']} queued), {w['lost']} lost; "
                f"{self.n_in_flight} rovers in flight ({self.frames_in_flight} frames), {self.n_pending} waiting"
                + (f"; {quiet} per-rover lines at DEBUG" if quiet else ""))
        self.window = dict.fromkeys(w, 0)
        return line


class LineBudget:
    """At most ``per_interval`` lines allowed per interval; ``roll()`` starts the next one and says how
    many were refused in the last."""

    def __init__(self, per_interval: int) -> None:
        self.per_interval, self.used, self.refused = per_interval, 0, 0

    def allow(self) -> bool:
        if self.used < self.per_interval:
            self.used += 1
            return True
        self.refused += 1
        return False

    def roll(self) -> int:
        refused, self.used, self.refused = self.refused, 0, 0
        return refused
