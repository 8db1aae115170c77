"""Sensors on the simulated rovers, reported over MAVLink.

:class:`SensorRovers` wraps a :class:`sim.rover_endpoint.RoverFleet` (same
``receive`` / ``tick`` interface) and adds, per rover, a distance fan sent as
OBSTACLE_DISTANCE (330) and, for rovers that carry one, a mine detector sent as
MINE_DETECTOR_SCAN (fleet.xml, 43500). A rover without a detector never sends
MINE_DETECTOR_SCAN.

The sensor frames come from the rover's companion computer: same system id as
the autopilot, component ``MAV_COMP_ID_ONBOARD_COMPUTER`` (191), with its own
sequence counter. That is how a real rover's proximity sensor reaches a GCS
(ArduPilot routes a companion's broadcast frames to its other links), so the
GCS side does not care whether the rover is simulated.

Conventions are those of :mod:`sim.sensors` (fan angles CCW, left to right;
``DistanceFan.obstacle_distance_layout()`` gives the wire's clockwise
``angle_offset`` / ``increment_f``). A reading at the fan's max range means
"nothing" and goes out as ``max_distance + 1``. World units are converted to
metres with the fleet's ``frame.metres_per_unit``.

Timing: scans are taken in ``tick(now_s)`` right after the fleet's physics,
at the pose of that instant. Each rover's sensor schedule has the same phase
as its GLOBAL_POSITION_INT stream (``i / N`` of the interval), so with equal
intervals (the default, 4 Hz) a scan leaves in the same tick as the position
the GCS will pair it with. Noise comes only from the given Generator.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Collection

import numpy as np

from protocols.codec import MavCodec
from protocols.mavlink import fleet_v20 as _d
from sim.rover_endpoint import Outgoing, RoverFleet
from sim.sensors import DistanceFan, MineDetector, detect_mines, fan_scan, nearest_mine_reports
from sim.world import World

__all__ = ["SensorRovers", "SENSOR_COMPONENT_ID", "DEFAULT_SENSOR_INTERVAL_S"]

SENSOR_COMPONENT_ID = _d.MAV_COMP_ID_ONBOARD_COMPUTER
#: Same as GLOBAL_POSITION_INT's default interval in the fleet (4 Hz).
DEFAULT_SENSOR_INTERVAL_S = 0.25


class SensorRovers:
    """A RoverFleet plus simulated sensors on each rover.

    ``fan``: every rover's distance fan (None = no OBSTACLE_DISTANCE);
    ``detector``: the mine detector (None = nobody has one);
    ``detector_sysids``: which rovers carry it (None = all);
    ``obstacle_interval_s`` / ``detector_interval_s``: report intervals
    (``math.inf`` disables); ``rng``: a seeded Generator, needed when the
    fan or detector is noisy.
    """

    def __init__(
        self,
        fleet: RoverFleet,
        world: World,
        *,
        fan: DistanceFan | None = None,
        detector: MineDetector | None = None,
        detector_sysids: Collection[int] | None = None,
        rng: np.random.Generator | None = None,
        obstacle_interval_s: float = DEFAULT_SENSOR_INTERVAL_S,
        detector_interval_s: float = DEFAULT_SENSOR_INTERVAL_S,
        component_id: int = SENSOR_COMPONENT_ID,
    ) -> None:
        for name, v in (("obstacle_interval_s", obstacle_interval_s), ("detector_interval_s", detector_interval_s)):
            if not (v > 0):  # inf allowed (disabled); NaN rejected
                raise ValueError(f"{name} must be > 0 (math.inf disables), got {v!r}")
        noisy = (fan is not None and (fan.noise_std_m > 0 or fan.outlier_prob > 0)) or (
            detector is not None and detector.position_noise_std_m > 0)
        if noisy and rng is None:
            raise ValueError("noisy sensors need a seeded numpy Generator (rng=np.random.default_rng(seed))")
        self.fleet = fleet
        self.world = world
        self.fan = fan
        self.detector = detector
        self.rng = rng
        n = fleet.n
        if detector is None:
            self.has_detector = np.zeros(n, dtype=bool)
        elif detector_sysids is None:
            self.has_detector = np.ones(n, dtype=bool)
        else:
            self.has_detector = np.zeros(n, dtype=bool)
            for s in detector_sysids:
                self.has_detector[fleet.index(s)] = True   # KeyError names an unknown sysid
        self.has_fan = np.full(n, fan is not None)
        self.interval_s = np.array([obstacle_interval_s, detector_interval_s], dtype=float)
        phase = (np.arange(n) / n)[:, None]
        iv = np.where(np.isfinite(self.interval_s), self.interval_s, 0.0)[None, :]
        self.next_due_s = fleet.boot_s + phase * iv
        self.next_due_s[:, 0] = np.where(self.has_fan & np.isfinite(self.interval_s[0]), self.next_due_s[:, 0], math.inf)
        self.next_due_s[:, 1] = np.where(self.has_detector & np.isfinite(self.interval_s[1]), self.next_due_s[:, 1],
                                         math.inf)
        self._encoders = [MavCodec(system_id=int(s), component_id=component_id) for s in fleet.sysids]
        if fan is not None:
            self._layout = fan.obstacle_distance_layout()
            k = fleet.frame.metres_per_unit
            self._max_m = fan.max_range_m * k
            self._min_m = fan.min_range_m * k
        self.stats: Counter[str] = Counter()

    @property
    def n(self) -> int:
        return self.fleet.n

    def receive(self, data: bytes, now_s: float, *, via: int | None = None) -> list[Outgoing]:
        return self.fleet.receive(data, now_s, via=via)

    def tick(self, now_s: float) -> list[Outgoing]:
        """The fleet's tick (physics + telemetry), then the sensor reports due."""
        out = self.fleet.tick(now_s)
        due = self.next_due_s <= now_s
        if not due.any():
            return out
        iv = self.interval_s[None, :]
        behind = np.where(due, np.floor((now_s - self.next_due_s) / iv) + 1.0, 0.0)
        self.next_due_s = np.where(due, self.next_due_s + behind * iv, self.next_due_s)
        if due[:, 0].any():
            out += self._obstacle_reports(np.flatnonzero(due[:, 0]), now_s)
        if due[:, 1].any():
            out += self._detector_reports(np.flatnonzero(due[:, 1]), self.fleet.time_boot_ms(now_s))
        return out

    def _encoder(self, i: int) -> MavCodec:
        """Rover ``i``'s sensor encoder, signing as the rover does now (its key may come later, by
        SETUP_SIGNING: the fleet's per-rover Signing, shared, so timestamps stay monotonic)."""
        enc = self._encoders[i]
        signing = getattr(self.fleet, "signing", None)
        enc.signing = None if signing is None else signing[i]
        return enc

    def _obstacle_reports(self, idx: np.ndarray, now_s: float) -> list[Outgoing]:
        f, fan = self.fleet, self.fan
        r = fan_scan(self.world, fan, f.x[idx], f.y[idx], f.theta[idx], self.rng)
        r_m = np.where(r >= fan.max_range_m, np.inf, r * f.frame.metres_per_unit)
        t_us = int(round((now_s - f.boot_s) * 1e6))
        off, inc = self._layout
        out = []
        for j, i in enumerate(idx.tolist()):
            out.append((int(f.sysids[i]), self._encoder(i).obstacle_distance(
                time_usec=t_us, ranges_m=r_m[j], angle_offset_deg=off, increment_deg=inc or 1.0,
                min_distance_m=self._min_m, max_distance_m=self._max_m)))
        self.stats["obstacle_distance"] += len(idx)
        return out

    def _detector_reports(self, idx: np.ndarray, time_boot_ms: int) -> list[Outgoing]:
        f = self.fleet
        dets = detect_mines(self.world, self.detector, f.x[idx], f.y[idx], f.theta[idx], self.rng)
        detected, fwd, right = nearest_mine_reports(dets, idx.size)
        k = f.frame.metres_per_unit
        radius_m = self.detector.radius_m * k
        out = []
        for j, i in enumerate(idx.tolist()):
            hit = bool(detected[j])
            out.append((int(f.sysids[i]), self._encoder(i).mine_detector_scan(
                time_boot_ms=time_boot_ms, detector_radius_m=radius_m, detected=hit,
                forward_m=float(fwd[j]) * k if hit else math.nan, right_m=float(right[j]) * k if hit else math.nan)))
        self.stats["mine_detector_scan"] += len(idx)
        self.stats["mines_reported"] += int(detected.sum())
        return out

    # pass-throughs used by the process
    def link_counters(self) -> dict[str, dict[str, int]]:
        return self.fleet.link_counters()

    def drain_receipts(self) -> np.ndarray:
        return self.fleet.drain_receipts()

