"""The fleet's telemetry checks, in one object the fleet core calls at four places:

* ``positions`` / ``commit``: every GLOBAL_POSITION_INT through the position gate
  (gcs.fleet.plausibility); a rejected fix never enters the fleet state;
* ``report_ok``: a sensor report placed far from the rover's accepted pose, or
  from a rover whose accepted pose is stale, never reaches the map;
* ``supervise``: telemetry freshness; an ACTIVE rover whose last accepted position
  is older than ``stale_timeout_s`` goes STALE (the bring-up table's POSE_STALE:
  held with zero setpoints, treated by the formation like a lost rover) and comes
  back on a fresh one (POSE_FRESH); the alarms' held-back LOST classification;
* ``status`` / ``status_rovers``: counters by rover and reason, the stale reason
  and pose age, the alarms (gcs.fleet.alarms).

Pure: fleet-clock ``now_s`` in, no I/O. Lengths: the fleet's world units are
turned into metres here (``metres_per_unit``) for the gate.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from .alarms import Alarms
from .bringup import SUPERVISED, Input, Phase
from .plausibility import POSITION_REASONS, REPORT_REASONS, PlausibilityParams, PositionGate, report_rejection

log = logging.getLogger("gcs.fleet.checks")

__all__ = ["TelemetryChecks", "check_stale_timeout"]

_CODE = {ph: i for i, ph in enumerate(Phase)}  # the fleet core's phase codes
ACTIVE, STALE, LOST = _CODE[Phase.ACTIVE], _CODE[Phase.STALE], _CODE[Phase.LOST]


def check_stale_timeout(stale_timeout_s: float | None, lost_timeout_s: float) -> None:
    """A stale timeout must be finite and > 0. The fleet config also requires it below the lost
    timeout (gcs.io.config); in the core a stale timeout at or above it only means the rover is
    LOST (the stronger state) before it could go STALE, so it is not refused here."""
    if stale_timeout_s is None:
        return
    if not (math.isfinite(stale_timeout_s) and stale_timeout_s > 0):
        raise ValueError(f"stale_timeout_s must be > 0 (or None), got {stale_timeout_s!r}")


class TelemetryChecks:
    """Plausibility gate, report check, freshness and alarms of one ``gcs.fleet.core.Fleet``."""

    def __init__(self, fleet, params: PlausibilityParams) -> None:
        self.fleet, self.params = fleet, params
        n = fleet.n
        self.k = float(fleet.frame.metres_per_unit)
        self.gate = PositionGate(n, params)
        self.report_rejected = {r: np.zeros(n, dtype=np.int64) for r in REPORT_REASONS}
        self.last_reject_s = np.full(n, -math.inf)
        self.alarms = Alarms([s.name for s in fleet.slots], [s.link.startswith("zenoh://") for s in fleet.slots],
                             fleet.params.alarm_grace_s, rejoin_s=fleet.params.lost_timeout_s,
                             lines=getattr(getattr(fleet, "pacing", None), "lines", None))
        self.reasons: list[str | None] = [None] * n  # why a rover is STALE / LOST (status)
        self._logged: set[tuple[int, str]] = set()
        if not params.enabled:
            log.warning("telemetry plausibility checks are OFF: any peer on a rover's link can move its pose")

    # ------------------------------------------------------------ positions

    def positions(self, slots, x, y, t_s) -> np.ndarray:
        """Accepted mask of a batch of fixes (world units); rejected ones counted, logged once per rover/reason."""
        k = self.k
        ok = self.gate.check(slots, np.asarray(x) * k, np.asarray(y) * k, t_s)
        if not ok.all():
            bad = np.flatnonzero(~ok)
            s = np.asarray(slots)[bad]
            self.last_reject_s[s] = np.asarray(t_s, dtype=float)[bad]
            for i in np.unique(s).tolist():
                self._once(int(i), "position", "GLOBAL_POSITION_INT no vehicle could have reached (faster than "
                           f"{self.params.speed_factor:g} x {self.params.max_speed_m_s:g} m/s + "
                           f"{self.params.gps_noise_m:g} m): rejected, counted")
        return ok

    def commit(self, slots, x, y, t_s) -> None:
        self.gate.commit(slots, np.asarray(x) * self.k, np.asarray(y) * self.k, t_s)

    # ------------------------------------------------------------ sensor reports

    def report_ok(self, slot: int, ev, placed, accepted, accepted_age_s: float) -> bool:
        """May this sensor report (placed with ``placed`` (x, y) world) enter the map?"""
        k = self.k
        why = report_rejection(ev, None if placed is None else (placed[0] * k, placed[1] * k),
                               None if accepted is None else (accepted[0] * k, accepted[1] * k),
                               accepted_age_s, self.fleet.params.stale_timeout_s, self.params)
        if why is None:
            return True
        self.report_rejected[why][slot] += 1
        self._once(slot, why, f"sensor report rejected ({why}): not put in the map")
        return False

    # ------------------------------------------------------------ freshness, alarms

    def supervise(self, now_s: float, ref_s: float) -> list:
        """STALE / fresh transitions (ages against ``ref_s``, the drained time), alarms."""
        f = self.fleet
        sends: list = []
        st = f.params.stale_timeout_s
        if st is not None:
            age = ref_s - f.pose_s
            active, stale = f.phase == ACTIVE, f.phase == STALE
            for i in np.flatnonzero(active & f.have_pose & (age > st)).tolist():
                why = (f"no accepted position for {age[i]:.1f} s (stale_timeout_s {st:g}, fleet clock): "
                       f"held with zero setpoints")
                sends += f._apply(i, Input.POSE_STALE, now_s, why)
            for i in np.flatnonzero(stale & (age <= st)).tolist():
                sends += f._apply(i, Input.POSE_FRESH, now_s)
        quiet = np.isfinite(self.last_reject_s) & (now_s - self.last_reject_s > 10.0 * f.params.lost_timeout_s)
        for i in np.flatnonzero(quiet).tolist():
            self.alarms.clear(f"implausible:{i}", now_s, "no rejection for a while")
            self.last_reject_s[i] = -math.inf
        self.alarms.update(now_s, f.phase == LOST)
        return sends

    def on_phase(self, i: int, before: Phase, after: Phase, why: str, now_s: float) -> None:
        """A rover changed phase (called by the fleet's one transition point)."""
        name = self.fleet.slots[i].name
        if after is Phase.STALE:
            self.reasons[i] = why
            self.alarms.set(f"stale:{i}", name, f"STALE: {why}", now_s)
        elif before is Phase.STALE:
            self.alarms.clear(f"stale:{i}", now_s, f"now {after.name}")
        if after is Phase.LOST:
            self.reasons[i] = why
            self.alarms.rover_lost(i, why, now_s)
        elif before is Phase.LOST:
            self.alarms.rover_back(i, now_s)
            # heard again after a loss: it may have rebooted or been moved (a restarted sim starts at its
            # start pose), so its next fix is a first fix, unchecked (docs/telemetry-checks.md)
            self.gate.has[i] = False
        if after not in (Phase.STALE, Phase.LOST):
            self.reasons[i] = None

    def router_lost(self, now_s: float, detail: str, lose_rovers: bool = True) -> list:
        """The transport says the Zenoh router is gone: one alarm; ``lose_rovers`` (a client
        session, which reaches the rovers only through its router): every Zenoh rover LOST now."""
        f = self.fleet
        self.alarms.router_lost(now_s, detail, lose_rovers)
        for i, z in enumerate(self.alarms.zenoh):
            if z and f.phase_of(i) is Phase.LOST:  # its liveliness token went first, with the router
                self.reasons[i] = "Zenoh router lost"
        sends = []
        for i, z in enumerate(self.alarms.zenoh):
            if lose_rovers and z and f.phase_of(i) in SUPERVISED:
                sends += f._apply(i, Input.LINK_LOST, now_s, "Zenoh router lost")
        return sends

    def router_back(self, now_s: float) -> None:
        self.alarms.router_back(now_s)

    def _once(self, slot: int, kind: str, msg: str) -> None:
        if (slot, kind) not in self._logged:
            self._logged.add((slot, kind))
            log.warning("%s: %s", self.fleet._label(slot), msg)
        if kind == "position":
            self.alarms.set(f"implausible:{slot}", self.fleet.slots[slot].name,
                            "implausible positions rejected (a forged or broken position stream?)",
                            float(self.last_reject_s[slot]))

    # ------------------------------------------------------------ status

    def status_rovers(self, rovers: list[dict], now_s: float) -> None:
        """Per rover: ``reason`` (STALE / LOST; the authority's reason in WAITING_OPERATOR / HELD stays),
        ``pose_age_s``, ``rejected`` counters (only where nonzero)."""
        f = self.fleet
        age = np.round(np.where(f.have_pose, now_s - f.pose_s, 0.0), 3).tolist()
        have = f.have_pose.tolist()
        for i, r in enumerate(rovers):
            if r.get("reason") is None:
                r["reason"] = self.reasons[i]
            r["pose_age_s"] = age[i] if have[i] else None
        totals = self.gate.rejected_total() + sum(self.report_rejected.values())
        for i in np.flatnonzero(totals).tolist():
            counts = {k: int(v[i]) for k, v in self.gate.rejected.items()}
            counts |= {k: int(v[i]) for k, v in self.report_rejected.items()}
            rovers[i]["rejected"] = {k: v for k, v in counts.items() if v}

    def status(self, now_s: float) -> dict:
        """Fleet-level: ``telemetry`` (settings, rejected totals by reason), ``alarms``."""
        f = self.fleet
        rej = {k: int(v.sum()) for k, v in self.gate.rejected.items()}
        rej |= {k: int(v.sum()) for k, v in self.report_rejected.items()}
        return {
            "telemetry": {"plausibility": self.params.enabled, "stale_timeout_s": f.params.stale_timeout_s,
                          "stale": int(np.count_nonzero(f.phase == STALE)),
                          "accepted_positions": int(self.gate.accepted.sum()), "rejected": rej},
            "alarms": self.alarms.alarms(),
        }

