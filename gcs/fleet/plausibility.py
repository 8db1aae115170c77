"""Plausible telemetry: positions no vehicle could have reached, and sensor reports
placed far from the reporting rover, never enter the fleet state or the map.

Pure and vectorised over the fleet (arrays of shape (R,) per rover, (K,) per
batch of positions); time is the fleet clock, lengths here are metres (the fleet
converts world units with ``metres_per_unit``). Even with MAVLink signing off, a
peer that injects GLOBAL_POSITION_INT on a rover's link cannot move that rover's
pose faster than the vehicle can drive.

The position gate (:class:`PositionGate`). A fix ``p`` at fleet time ``t`` is
accepted when it is reachable from the rover's accepted history::

    |p - last|   <= k * v_max * (t - t_last   + latency_s) + noise_m     ("speed")
    |p - anchor| <= k * v_max * (t - t_anchor + latency_s) + noise_m     ("drift")

``last`` is the last accepted fix; ``anchor`` an older accepted fix, renewed with
an accepted fix at most every ``anchor_s``. ``k`` (``speed_factor``) over the
scenario's ``v_max``, ``noise_m`` the GPS jitter two fixes may show at standstill,
``latency_s`` the arrival-time jitter (fixes are timed by arrival on the fleet
clock, never by the sender's time_boot_ms, which a forger chooses).

Why the anchor: against ``last`` alone, a forger stepping ``noise_m`` per fix at
10 Hz drags the pose at ~``10 * noise_m`` m/s. Against the anchor, GPS noise is
paid once per anchor period: whatever a peer sends, accepted fixes move at most
``k * v_max * (1 + latency_s / anchor_s) + noise_m / anchor_s`` m/s on average
(tests/test_plausibility.py checks this bound with hypothesis).

The first fix of a rover has nothing to be checked against and is always
accepted; a forger who is first owns the rover's pose until the real fixes
are reachable from it (they are rejected meanwhile, counted, and the rover goes
STALE: held, not commanded). A fix long after the last one is accepted wherever
the vehicle could have driven in the meantime; a rover heard again after it was
LOST starts over with a first fix (it may have rebooted or been moved: the fleet
core resets its gate, gcs.fleet.telemetry_checks).

A sensor report (:func:`report_reach_m`, :func:`check_reports`) is placed with the
pose of the position it came with (the latest GLOBAL_POSITION_INT before it in
the batch). It is rejected when that pose plus the sensor's reach lies beyond the
sensor's range plus ``report_margin_m`` from the rover's own accepted pose (a
report that came with a rejected, forged position), or when the accepted pose is
older than the stale timeout (nobody knows where the rover is).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from protocols.codec import MineDetectorScan, ObstacleDistance

__all__ = ["PlausibilityParams", "PositionGate", "REASON_SPEED", "REASON_DRIFT", "REPORT_FAR", "REPORT_STALE",
           "REPORT_NO_POSE", "report_reach_m", "report_rejection"]

REASON_SPEED = "implausible_speed"   # unreachable from the last accepted fix
REASON_DRIFT = "implausible_drift"   # unreachable from the anchor fix (a drag by small steps)
POSITION_REASONS = (REASON_SPEED, REASON_DRIFT)
REPORT_FAR = "far_from_rover"        # sensor report placed beyond the sensor's range from the accepted pose
REPORT_STALE = "stale_pose"          # the reporting rover's accepted pose is older than the stale timeout
REPORT_NO_POSE = "no_accepted_pose"  # came with a rejected position, and the rover has no accepted pose
REPORT_REASONS = (REPORT_FAR, REPORT_STALE, REPORT_NO_POSE)


@dataclass(frozen=True)
class PlausibilityParams:
    """Limits of the telemetry checks; times on the fleet clock, lengths in metres.

    ``enabled = False`` accepts everything (the old behaviour; for debugging, loudly)."""

    max_speed_m_s: float = 10.0      # the vehicle's limit (the scenario's [vehicle] max_speed)
    speed_factor: float = 1.5
    gps_noise_m: float = 5.0
    latency_s: float = 0.1
    anchor_s: float = 2.0
    report_margin_m: float = 5.0
    detector_range_m: float = 10.0   # largest mine-detector reach believed (the map's max_detector_radius_m)
    fan_range_m: float = 100.0       # largest distance-fan reach believed (the map's max_range_m)
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in ("max_speed_m_s", "speed_factor", "anchor_s", "detector_range_m", "fan_range_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v!r}")
        for name in ("gps_noise_m", "latency_s", "report_margin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v!r}")

    def allowance_m(self, dt_s):
        """How far a fix may lie from one ``dt_s`` earlier (array or scalar)."""
        return self.speed_factor * self.max_speed_m_s * (np.maximum(dt_s, 0.0) + self.latency_s) + self.gps_noise_m

    def drag_bound_m_s(self) -> float:
        """The fastest a forger can move an accepted pose on average (see the module docstring)."""
        v = self.speed_factor * self.max_speed_m_s
        return v * (1.0 + self.latency_s / self.anchor_s) + self.gps_noise_m / self.anchor_s


class PositionGate:
    """Per rover: the last accepted fix and the anchor fix (metres, fleet time); per
    rover and reason: the rejected fixes. ``check`` a batch, then ``commit`` the
    accepted fixes the fleet keeps (the last one per rover)."""

    def __init__(self, n: int, params: PlausibilityParams) -> None:
        self.params = params
        self.has = np.zeros(n, dtype=bool)
        self.last_x, self.last_y, self.last_t = np.zeros(n), np.zeros(n), np.full(n, -math.inf)
        self.anchor_x, self.anchor_y, self.anchor_t = np.zeros(n), np.zeros(n), np.full(n, -math.inf)
        self.rejected = {r: np.zeros(n, dtype=np.int64) for r in POSITION_REASONS}
        self.accepted = np.zeros(n, dtype=np.int64)

    def check(self, slots, x_m, y_m, t_s) -> np.ndarray:
        """Fixes ``(x_m, y_m)`` of rovers ``slots`` at ``t_s`` (arrays (K,)), each
        against the state before the batch; returns the accepted mask (K,) and
        counts the rejected ones by reason."""
        s = np.asarray(slots, dtype=np.intp)
        x, y = np.asarray(x_m, dtype=float), np.asarray(y_m, dtype=float)
        ok = np.isfinite(x) & np.isfinite(y)
        if not self.params.enabled or len(s) == 0:
            return np.ones(len(s), dtype=bool)
        p = self.params
        t = np.asarray(t_s, dtype=float)
        known = self.has[s]
        with np.errstate(invalid="ignore"):  # squared distances against squared allowances
            a = p.allowance_m(t - self.last_t[s])
            fast = known & ~((x - self.last_x[s]) ** 2 + (y - self.last_y[s]) ** 2 <= a * a)
            a = p.allowance_m(t - self.anchor_t[s])
            drift = known & ~fast & ~((x - self.anchor_x[s]) ** 2 + (y - self.anchor_y[s]) ** 2 <= a * a)
        ok &= ~(fast | drift)
        if fast.any():
            np.add.at(self.rejected[REASON_SPEED], s[fast], 1)
        if drift.any():
            np.add.at(self.rejected[REASON_DRIFT], s[drift], 1)
        return ok

    def commit(self, slots, x_m, y_m, t_s) -> None:
        """The accepted fixes the rovers keep (one per rover)."""
        s = np.asarray(slots, dtype=np.intp)
        if len(s) == 0:
            return
        x, y, t = (np.asarray(v, dtype=float) for v in (x_m, y_m, t_s))
        renew = ~self.has[s] | (t - self.anchor_t[s] >= self.params.anchor_s)
        r = s[renew]
        self.anchor_x[r], self.anchor_y[r], self.anchor_t[r] = x[renew], y[renew], t[renew]
        self.last_x[s], self.last_y[s], self.last_t[s] = x, y, t
        self.has[s] = True
        self.accepted[s] += 1

    def rejected_total(self) -> np.ndarray:
        return sum(self.rejected.values())


def report_reach_m(ev) -> float:
    """How far from the rover a sensor report claims to reach (metres): the mine
    detection's offset (or the detector radius when nothing was found), the fan's
    max distance. NaN for junk (the map counts it)."""
    if isinstance(ev, MineDetectorScan):
        if ev.detected:
            return math.hypot(ev.forward_m, ev.right_m)
        return ev.detector_radius_m
    if isinstance(ev, ObstacleDistance):
        return ev.max_distance_m
    return 0.0


def report_rejection(ev, placed_m, accepted_m, accepted_age_s: float, stale_timeout_s: float | None,
                     params: PlausibilityParams) -> str | None:
    """Why a sensor report must not enter the map (None: it may).

    ``placed_m``: (x, y) metres of the pose the report is placed with; ``accepted_m``:
    the rover's accepted pose then (None: none); ``accepted_age_s``: its age."""
    if not params.enabled or not isinstance(ev, (MineDetectorScan, ObstacleDistance)):
        return None
    if accepted_m is None:
        return REPORT_NO_POSE if placed_m is not None else None  # no pose at all: the map counts it
    if stale_timeout_s is not None and accepted_age_s > stale_timeout_s:
        return REPORT_STALE
    reach = report_reach_m(ev)
    rng = params.detector_range_m if isinstance(ev, MineDetectorScan) else params.fan_range_m
    off = math.hypot(placed_m[0] - accepted_m[0], placed_m[1] - accepted_m[1])
    if math.isfinite(reach) and off + reach > rng + params.report_margin_m:
        return REPORT_FAR
    if not math.isfinite(reach) and off > params.report_margin_m:
        return REPORT_FAR
    return None
