"""Sensors over MAVLink, in memory: simulated rovers with a distance fan and a
mine detector (sim.rover_sensors) <-> GCS codec -> mapping adapter -> map T.

No network, no sleeps: a fake clock drives the fleet; the GCS flies it with
setpoints through the codec and builds its map only from the decoded bytes
and the positions the rovers report."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from gcs.mapping import GridSpec, OccupancyMap
from gcs.mapping.mavlink_adapter import (
    I_UNKNOWN_BEAM,
    R_IMPLAUSIBLE_DETECTOR_RADIUS,
    R_IMPLAUSIBLE_MAX_RANGE,
    R_NO_POSE,
    R_UNSUPPORTED_FRAME,
    Pose,
    apply_sensor_event,
)
from gcs.mapping.occupancy import R_BEYOND_DETECTOR_RADIUS, R_NAN_DETECTION
from protocols import profile as P
from protocols.codec import GlobalPosition, MavCodec, MineDetectorScan, ObstacleDistance
from protocols.frames import WorldFrame
from sim.rover_endpoint import RoverFleet
from sim.rover_sensors import SENSOR_COMPONENT_ID, SensorRovers
from sim.sensors import DistanceFan, MineDetector
from sim.world import World

HOME = WorldFrame(home_lat_deg=47.0, home_lon_deg=8.0, metres_per_unit=1.0)
ROCK = (30.0, 24.0, 3.0)          # circle rock cx, cy, r: rover 1 drives toward it
MINE = (15.4, 20.6)               # on rover 1's lane, inside its detector radius when it passes
SIZE = 60.0


def make_world() -> World:
    return World(size=SIZE, circles=np.array([ROCK]), mines=np.array([MINE]))


class GcsSide:
    """What the ground station does with rover bytes: decode, track poses, map."""

    def __init__(self, frame=HOME):
        self.codec = MavCodec(system_id=255, component_id=190, datagrams=True)
        self.frame = frame
        self.poses: dict[int, Pose] = {}
        self.map = OccupancyMap(GridSpec(area_size_m=SIZE, cell_size_m=1.0))
        self.counts = {"ObstacleDistance": {}, "MineDetectorScan": {}}
        self.changes = 0

    def feed(self, out):
        for sysid, data in out:
            for ev in self.codec.feed(data):
                if isinstance(ev, GlobalPosition):
                    x, y, th = self.frame.global_to_world(ev.lat_deg, ev.lon_deg, ev.heading_rad)
                    self.poses[ev.sysid] = Pose(float(x), float(y), float(th))
                    continue
                name = type(ev).__name__
                if name in self.counts:
                    per = self.counts[name]
                    per[ev.sysid] = per.get(ev.sysid, 0) + 1
                ch = apply_sensor_event(self.map, ev, self.poses, metres_per_unit=self.frame.metres_per_unit)
                if ch is not None:
                    self.changes += len(ch)


class Run:
    def __init__(self, fan: DistanceFan, seed=3, t0=500.0):
        self.t = t0
        fleet = RoverFleet([1, 2], [(5.0, 20.0, 0.0), (5.0, 45.0, 0.0)], now_s=t0, frame=HOME)
        self.rovers = SensorRovers(fleet, make_world(), fan=fan, detector=MineDetector(radius_m=1.5),
                                   detector_sysids=[1], rng=np.random.default_rng(seed))
        self.gcs = GcsSide()
        self.cmd = MavCodec(system_id=255, component_id=190)

    def send(self, data):
        self.gcs.feed(self.rovers.receive(data, self.t))

    def drive(self, seconds, speed=1.0, dt=0.02, setpoint_every=5):
        for s in (1, 2):
            self.send(self.cmd.arm(target_system=s))
            self.send(self.cmd.do_set_mode(target_system=s, mode=P.RoverMode.GUIDED))
        k = 0
        end = self.t + seconds
        while self.t < end - 1e-9:
            if k % setpoint_every == 0:
                for s in (1, 2):
                    self.send(self.cmd.setpoint(target_system=s, forward_m_s=speed, yaw_rate_rad_s=0.0))
            self.t = round(self.t + dt, 9)
            self.gcs.feed(self.rovers.tick(self.t))
            k += 1


def cell_centres(grid: GridSpec):
    n = grid.n
    rows, cols = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return grid.cell_center(rows, cols)


def near_rock(grid: GridSpec, tol_cells=1.0):
    """Cells whose centre lies within tol cells of the rock's surface."""
    cx, cy = cell_centres(grid)
    d = np.hypot(cx - ROCK[0], cy - ROCK[1]) - ROCK[2]
    return d <= tol_cells * grid.cell_size_m * math.sqrt(2)


@pytest.fixture(scope="module")
def noisy_run():
    fan = DistanceFan(fov_rad=math.radians(120), beam_count=31, max_range_m=20.0, noise_std_m=0.05,
                      outlier_prob=0.02)
    r = Run(fan)
    r.drive(18.0)
    return r


def test_rovers_drove_and_reported(noisy_run):
    r = noisy_run
    x1, y1, _ = r.rovers.fleet.pose(1)
    assert 20.0 < x1 < ROCK[0] - ROCK[2] - 1.0 and abs(y1 - 20.0) < 1e-6    # drove east, stopped short of the rock
    c = r.gcs.codec.counters
    assert c.dropped == 0 and c.invalid_beams == 0
    od, ms = r.gcs.counts["ObstacleDistance"], r.gcs.counts["MineDetectorScan"]
    assert abs(od[1] - od[2]) <= 1 and 70 <= min(od.values()) <= max(od.values()) <= 73   # 4 Hz for 18 s
    assert ms == {1: od[1]}                                       # rover 2 has no detector: never sends one


def test_rock_and_mine_cells_appear_and_empty_ground_stays_empty(noisy_run):
    m = noisy_run.gcs.map
    g = m.grid
    T = m.T
    rock_zone = near_rock(g)
    mr, mc, inside = g.cell_of(*MINE)
    assert inside and m.mine[mr, mc] == 1 and int(m.mine.sum()) == 1
    # the side of the rock facing the rover is mapped
    seen_rock = int((m.rock.astype(bool) & rock_zone).sum())
    assert seen_rock >= 5, seen_rock
    # the cell of the rock's west point (the nearest to the lane) is in T
    wr, wc, _ = g.cell_of(ROCK[0] - ROCK[2] + 0.1, ROCK[1])
    assert T[wr, wc] == 1
    # false obstacle cells: in T but neither near the rock nor the mine cell
    false = T.astype(bool) & ~rock_zone
    false[mr, mc] = False
    n_false = int(false.sum())
    assert n_false <= 2, (n_false, np.argwhere(false))
    # nothing at all along rover 2's lane (the world is empty there)
    assert T[35:56, :].sum() == 0
    assert m.rejected.total() == 0, dict(m.rejected)
    assert m.swept.sum() > 0


def test_junk_sensor_frames_are_counted_and_never_written(noisy_run):
    r = noisy_run
    gcs = r.gcs
    T0 = gcs.map.T.copy()
    swept0 = gcs.map.swept.copy()
    rej0 = dict(gcs.map.rejected)
    c0 = gcs.codec.counters
    junk = MavCodec(system_id=1, component_id=SENSOR_COMPONENT_ID)
    pose = gcs.poses[1]
    assert pose.x > 10
    frames = [
        # a detection 8 m ahead claimed by a 1.5 m detector (in the empty area between the lanes)
        junk.mine_detector_scan(time_boot_ms=1, detector_radius_m=1.5, detected=True, forward_m=1.0, right_m=-8.0),
        # a 500 m "detector" would sweep the whole map
        junk.mine_detector_scan(time_boot_ms=2, detector_radius_m=500.0, detected=True, forward_m=0.0, right_m=-10.0),
        # NaN detection (codec: invalid_value)
        junk.mine_detector_scan_raw(detected=1, forward_m=math.nan, right_m=0.0),
        # no increment at all (ArduPilot drops it; codec: invalid_value)
        junk.obstacle_distance_raw(increment=0, increment_f=0.0, distances=[500] * 72),
        # readings above max_distance + 1 (codec: invalid_beams -> unknown)
        junk.obstacle_distance_raw(distances=[3000] * 72, max_distance=2000, increment_f=5.0),
        # a north-aligned scan (frame GLOBAL) pointing at empty ground
        junk.obstacle_distance_raw(distances=[500] * 72, frame=0, increment_f=5.0),
        # a 600 m "range finder"
        junk.obstacle_distance_raw(distances=[50000] * 72, max_distance=60000, increment_f=5.0),
        # line noise and a cut frame
        bytes(np.random.default_rng(1).integers(0, 256, 300, dtype=np.uint8)),
        junk.mine_detector_scan(time_boot_ms=3, detector_radius_m=1.5, detected=True, forward_m=0.0,
                                right_m=-1.0)[:-3],
    ]
    for f in frames:
        gcs.feed([(1, f)])
    # a report from a rover whose position the GCS has never seen
    stranger = MavCodec(system_id=9, component_id=SENSOR_COMPONENT_ID)
    gcs.feed([(9, stranger.mine_detector_scan(time_boot_ms=1, detector_radius_m=1.5, detected=True,
                                              forward_m=0.5, right_m=0.0))])
    np.testing.assert_array_equal(gcs.map.T, T0)
    np.testing.assert_array_equal(gcs.map.swept, swept0)
    c = gcs.codec.counters
    assert c.invalid_value - c0.invalid_value == 2
    assert c.invalid_beams - c0.invalid_beams == 72
    assert c.bad_crc + c.truncated + c.garbage_bytes > c0.bad_crc + c0.truncated + c0.garbage_bytes
    rej = {k: v - rej0.get(k, 0) for k, v in gcs.map.rejected.items() if v != rej0.get(k, 0)}
    assert rej == {R_BEYOND_DETECTOR_RADIUS: 1, R_IMPLAUSIBLE_DETECTOR_RADIUS: 1, R_UNSUPPORTED_FRAME: 72,
                   R_IMPLAUSIBLE_MAX_RANGE: 72, R_NO_POSE: 1}, rej
    assert gcs.map.ignored[I_UNKNOWN_BEAM] > 0


def test_nan_pose_or_detection_built_by_hand_is_rejected_by_the_map():
    m = OccupancyMap(GridSpec(area_size_m=20.0))
    ev = MineDetectorScan(1, SENSOR_COMPONENT_ID, 0, 1.5, True, math.nan, 0.0)
    assert len(apply_sensor_event(m, ev, {1: Pose(5.0, 5.0, 0.0)})) == 0
    ev = MineDetectorScan(1, SENSOR_COMPONENT_ID, 0, 1.5, True, 0.5, 0.0)
    assert len(apply_sensor_event(m, ev, {1: Pose(math.nan, 5.0, 0.0)})) == 0
    assert m.rejected[R_NAN_DETECTION] == 1 and m.rejected["nan_pose"] == 1
    assert m.T.sum() == 0 and m.swept.sum() == 0
    r = np.full(3, 4.0)
    r.flags.writeable = False
    od = ObstacleDistance(1, SENSOR_COMPONENT_ID, 0, 0, 12, 0.0, 20.0, 5.0, 0.0, r, np.zeros(3))
    assert len(apply_sensor_event(m, od, {1: Pose(5.0, 5.0, math.inf)})) == 0
    assert m.rejected["nan_pose"] == 4 and m.T.sum() == 0


def test_exact_fan_maps_the_rock_face_with_no_false_cells():
    r = Run(DistanceFan(fov_rad=math.radians(120), beam_count=31, max_range_m=20.0))
    r.drive(18.0)
    m = r.gcs.map
    rock_zone = near_rock(m.grid)
    false = m.rock.astype(bool) & ~rock_zone
    assert int(false.sum()) == 0
    assert int((m.rock.astype(bool) & rock_zone).sum()) >= 5


def test_without_detector_or_fan_nothing_of_that_kind_is_sent():
    fleet = RoverFleet([1], [(5.0, 20.0, 0.0)], now_s=0.0, frame=HOME)
    rovers = SensorRovers(fleet, make_world(), fan=None, detector=None)
    gcs = GcsSide()
    t = 0.0
    for _ in range(200):
        t = round(t + 0.02, 9)
        gcs.feed(rovers.tick(t))
    assert gcs.counts == {"ObstacleDistance": {}, "MineDetectorScan": {}}
    assert set(gcs.poses) == {1}                                  # the autopilot's telemetry still flows
    with pytest.raises(ValueError):
        SensorRovers(fleet, make_world(), fan=DistanceFan(noise_std_m=0.1))   # noisy without a Generator
    with pytest.raises(KeyError):
        SensorRovers(fleet, make_world(), detector=MineDetector(), detector_sysids=[5])


@pytest.mark.parametrize("module,forbidden", [("sim.rover_sensors", "gcs"), ("gcs.mapping.mavlink_adapter", "sim")])
def test_layering(module, forbidden):
    import json
    import subprocess
    import sys
    from pathlib import Path

    code = f"import sys, json, {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, check=True)
    mods = json.loads(out.stdout)
    assert not [m for m in mods if m == forbidden or m.startswith(forbidden + ".")]


def test_sensor_reports_are_signed_like_the_rest_when_the_rover_has_a_key():
    """A signing rover signs its OBSTACLE_DISTANCE / MINE_DETECTOR_SCAN too (a GCS that requires
    signatures would drop them and map nothing); without a key they stay unsigned."""
    from protocols.codec.signing import Signing

    key = bytes(range(32))
    for signing_key in (None, key):
        fleet = RoverFleet([1], [(5.0, 20.0, 0.0)], now_s=0.0, frame=HOME, signing_key=signing_key)
        fleet.advance_signing(1.8e9)
        rovers = SensorRovers(fleet, make_world(), fan=DistanceFan(), detector=MineDetector(radius_m=1.5),
                              detector_sysids=[1])
        gcs = MavCodec(system_id=255, component_id=190, signing=None if signing_key is None else Signing(key))
        kinds, t = Counter(), 0.0
        for _ in range(200):
            t = round(t + 0.02, 9)
            for _sysid, frame in rovers.tick(t):
                signed = frame[0] == 0xFD and frame[2] & 0x01
                assert bool(signed) == (signing_key is not None)
                kinds.update(type(e).__name__ for e in gcs.feed(frame))
        assert kinds["ObstacleDistance"] > 0 and kinds["MineDetectorScan"] > 0, kinds
