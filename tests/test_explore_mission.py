"""ExploreMission (gcs.fleet.explore): the exploration mission of `gcs run`, pure, with a fake clock.

The closed-loop test uses sim as the plant and the sensors (tests may import sim), hands the mission
what the station would: decoded OBSTACLE_DISTANCE / MINE_DETECTOR_SCAN events folded into a LiveMap,
and the fans to ``observe_fan``; then checks coverage, contacts and mines found against the truth.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs.control.explore_config import ExploreConfig, default_area, explore_settings
from gcs.control.formation import FuzzyFormationController
from gcs.fleet.explore import FAN_FRAME_BODY_FRD, ExploreMission
from gcs.io.config import ConfigError, config_from_dict
from gcs.mapping import GridSpec, MapParams, OccupancyMap
from gcs.mapping.live import LiveMap
from gcs.mapping.mavlink_adapter import Pose
from gcs.scenario import ScenarioError, load_scenario
from protocols.codec import MineDetectorScan, ObstacleDistance

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "gcs/data/scenarios/explore_small.toml"


def mission_of(path=SMALL, **kw):
    sc = load_scenario(path)
    cfg = explore_settings(sc.world, source=str(path), error=ScenarioError)
    from dataclasses import replace

    from gcs.control.follower import RejoinParams
    rejoin = replace(RejoinParams(spare_speed=False), radius_out=cfg.rejoin_out_m, radius_in=cfg.rejoin_in_m)
    ctl = FuzzyFormationController(sc.formation(), surface=True, rejoin=rejoin)
    size = float(sc.world["size"])
    m = ExploreMission(controller=ctl, cfg=cfg, area=default_area(cfg, size), nominal_dt_s=sc.dt_s, **kw)
    omap = OccupancyMap(GridSpec(size, cfg.cell_size_m), MapParams())
    m.use_map(omap)
    return sc, cfg, m, omap


def fan_event(sysid, ranges_m, angles_rad, max_m, frame=FAN_FRAME_BODY_FRD):
    r = np.where(np.asarray(ranges_m) >= max_m, np.inf, ranges_m)
    return ObstacleDistance(sysid, 1, 0, 0, frame, 0.2, max_m, 8.0, 0.0, r, np.asarray(angles_rad, dtype=float))


def start_poses(sc):
    x0, y0, th0 = sc.start_poses()
    return np.array(x0, float), np.array(y0, float), np.array(th0, float)


def test_waits_for_every_rover_then_plans_the_sweep_from_the_leader():
    sc, cfg, m, _ = mission_of()
    x, y, th = start_poses(sc)
    R = len(x)
    assert m.step(0.0, x, y, th, np.zeros(R), np.array([True, False, True])) is None
    assert m.start_s is None
    st = m.step(1.0, x, y, th, np.zeros(R), np.ones(R, bool))
    assert m.start_s == 1.0 and st.t_s == 0.0 and not st.done
    assert np.allclose(m.main_path.pts[0], (x[0], y[0]))
    x0, y0, x1, y1 = m.area
    assert np.all((m.main_path.pts >= (x0, y0)) & (m.main_path.pts <= (x1, y1)))
    assert st.v.shape == (R,) and np.all(np.isfinite(st.v)) and np.all(np.isfinite(st.w))
    assert m.swath_m == pytest.approx(16.0 + 2 * cfg.sensors.detector_radius_m)


def test_no_map_no_start():
    sc = load_scenario(SMALL)
    cfg = explore_settings(sc.world, source=str(SMALL), error=ScenarioError)
    m = ExploreMission(controller=FuzzyFormationController(sc.formation()), cfg=cfg, area=(0, 0, 100, 100))
    x, y, th = start_poses(sc)
    with pytest.raises(RuntimeError, match="use_map"):
        m.step(0.0, x, y, th, np.zeros(3), np.ones(3, bool))


def test_done_when_the_map_is_swept_to_the_target():
    sc, cfg, m, omap = mission_of()
    x, y, th = start_poses(sc)
    ones = np.ones(3, bool)
    assert not m.step(0.0, x, y, th, np.zeros(3), ones).done
    rows = int(omap.swept.shape[0] * (cfg.coverage_target + 0.02))
    omap.swept[:rows] = 1
    omap.seq += 1
    st = m.step(0.1, x, y, th, np.full(3, 2.0), ones)
    assert st.done and m.coverage >= cfg.coverage_target
    assert np.all(st.v == 0.0) and np.all(st.w == 0.0)


def test_no_leader_all_stop():
    sc, _, m, _ = mission_of()
    x, y, th = start_poses(sc)
    m.step(0.0, x, y, th, np.zeros(3), np.ones(3, bool))
    st = m.step(0.1, x, y, th, np.full(3, 1.0), np.array([False, True, True]))
    assert np.all(st.v == 0.0) and np.all(st.w == 0.0) and not st.done


def test_fan_ranges_used_while_fresh_and_in_world_units():
    sc, _, m, _ = mission_of(metres_per_unit=2.0, fan_max_age_s=1.0)
    ang = np.radians(np.linspace(60, -60, 15))
    m.observe_fan(1, fan_event(2, np.full(15, 3.0), ang, 15.0), now_s=10.0)
    m.observe_fan(2, fan_event(3, np.full(15, 3.0), ang, 15.0, frame=8), now_s=10.0)   # not body frame
    assert m.fans.ignored == 1 and m.fans.scans == 1
    r = m.fans.fresh(10.5)
    np.testing.assert_allclose(r[1], 1.5)          # 3 m = 1.5 world units
    assert np.isnan(r[0]).all() and np.isnan(r[2]).all()
    assert np.isnan(m.fans.fresh(11.5)).all()       # older than fan_max_age_s: not used


def test_a_wall_in_the_fan_turns_the_leader_away():
    """The same step with and without a close return dead ahead of the leader: the fan's push
    (sensor repulsion) and the governor (sensed obstacle) slow it down."""
    sc, _, m1, _ = mission_of()
    _, _, m2, _ = mission_of()
    x, y, th = start_poses(sc)
    ones, v0 = np.ones(3, bool), np.full(3, 2.0)
    ang = np.radians(np.linspace(60, -60, 15))
    r = np.full(15, 15.0)
    r[6:9] = 2.5
    m2.observe_fan(0, fan_event(1, r, ang, 15.0), now_s=0.0)
    a = m1.step(0.0, x, y, th, v0, ones)
    b = m2.step(0.0, x, y, th, v0, ones)
    assert b.v[0] < a.v[0] - 0.1
    assert m2.v_scale < m1.v_scale


# --------------------------------------------------------------------------- closed loop


def closed_loop(path=SMALL, max_time_s=400.0):
    """The mission against sim's plant and sensors, events as the station hands them over."""
    from sim.kinematics import VehicleLimits, limit_command, unicycle_step
    from sim.sensors import DistanceFan, MineDetector, detect_mines, fan_scan, nearest_mine_reports
    from sim.world import signed_distance, world_from_toml

    sc, cfg, m, omap = mission_of(path)
    live = LiveMap(omap)
    w = {k: v for k, v in sc.world.items() if k not in ("explore", "sensors")}
    world = world_from_toml(w, source=str(path))
    s = cfg.sensors
    fan = DistanceFan(fov_rad=math.radians(s.fan_fov_deg), beam_count=s.fan_beams, max_range_m=s.fan_range_m)
    det = MineDetector(radius_m=s.detector_radius_m)
    a = sc.actuator
    lim = VehicleLimits(min_speed=a.min_speed, max_speed=a.max_speed, max_turn_rate=a.max_turn_rate,
                        max_accel=a.max_accel)
    x, y, th = start_poses(sc)
    R, dt = len(x), sc.dt_s
    v = np.zeros(R)
    ones = np.ones(R, bool)
    rr = cfg.rover_radius_m
    worst = {"rock": np.inf, "mine": np.inf, "rover": np.inf}
    t = 0.0
    st = None
    for _ in range(int(max_time_s / dt)):
        ranges = fan_scan(world, fan, x, y, th)
        d, f, rgt = nearest_mine_reports(detect_mines(world, det, x, y, th), R)
        for i in range(R):
            pose = Pose(float(x[i]), float(y[i]), float(th[i]))
            ev = fan_event(i + 1, ranges[i], fan.beam_angles_rad, fan.max_range_m)
            live.apply(ev, i + 1, pose)
            m.observe_fan(i, ev, t)
            live.apply(MineDetectorScan(i + 1, 1, 0, det.radius_m, bool(d[i]), float(f[i]), float(rgt[i])), i + 1,
                       pose)
        st = m.step(t, x, y, th, v, ones)
        if st.done:
            break
        v, w_ = limit_command(st.v, st.w, v, lim, dt)
        x, y, th = unicycle_step(x, y, th, v, w_, dt)
        t += dt
        worst["rock"] = min(worst["rock"], float(np.min(signed_distance(world, x, y))) - rr)
        worst["mine"] = min(worst["mine"], float(np.min(np.hypot(x[:, None] - world.mines[:, 0],
                                                                  y[:, None] - world.mines[:, 1]))) - rr)
        dd = np.hypot(x[:, None] - x[None], y[:, None] - y[None]) + np.eye(R) * 1e9
        worst["rover"] = min(worst["rover"], float(dd.min()) - 2 * rr)
    return m, omap, world, worst, st


@pytest.mark.slow
def test_closed_loop_small_world_reaches_coverage_without_contacts():
    m, omap, world, worst, st = closed_loop()
    assert st is not None and st.done, f"coverage {m.coverage:.3f} at t = {st.t_s:.0f} s"
    assert m.coverage >= m.cfg.coverage_target
    assert worst["rock"] > 0 and worst["mine"] > 0 and worst["rover"] > 0, worst
    rows, cols = np.nonzero(omap.mine)
    swept = 0
    for mx, my in world.mines:   # every true mine the detectors swept over is in the map, within 1.5 cells
        if omap.swept[int(my), int(mx)]:
            swept += 1
            assert np.any(np.hypot(cols + 0.5 - mx, rows + 0.5 - my) <= 1.5), (mx, my)
    assert swept >= 2
    d = np.hypot(cols[:, None] + 0.5 - world.mines[:, 0], rows[:, None] + 0.5 - world.mines[:, 1])
    assert np.all(d.min(axis=1) <= 1.5)          # no mine cell away from a true mine
    assert len(m.detours) + len(m.escapes) >= 1        # the GA detour ran on the live map


# --------------------------------------------------------------------------- config


def _cfg_table(extra: str = "", with_map: bool = True):
    import tomllib
    text = (f'[fleet]\nname = "t"\nscenario = "{SMALL}"\n'
            '[[rovers]]\nrole = "leader"\nurl = "udpin:127.0.0.1:14550"\nsysid = 1\n' + extra)
    if with_map:
        text += "[map]\npublish = false\n"
    return tomllib.loads(text)


def test_mission_kind_default_formation_and_explore():
    assert config_from_dict(_cfg_table(), Path("f.toml")).mission.kind == "formation"
    c = config_from_dict(_cfg_table('[mission]\nkind = "explore"\n'), Path("f.toml"))
    assert c.mission.kind == "explore"


def test_explore_without_map_names_file_and_key():
    with pytest.raises(ConfigError, match=r"f\.toml: key 'mission\.kind' = \"explore\" needs a \[map\]"):
        config_from_dict(_cfg_table('[mission]\nkind = "explore"\n', with_map=False), Path("f.toml"))


def test_unknown_mission_kind_rejected():
    with pytest.raises(ConfigError, match=r"mission\.kind"):
        config_from_dict(_cfg_table('[mission]\nkind = "patrol"\n'), Path("f.toml"))


def test_build_fleet_builds_the_explore_mission_and_no_map_avoid_on_top(tmp_path):
    from gcs.io.config import load_config
    from gcs.io.service import build_fleet, build_station

    cfg = load_config(ROOT / "gcs/data/fleet-sim-explore.toml", fresh=None)
    fleet, sc, entries = build_fleet(cfg)
    assert isinstance(fleet.mission, ExploreMission) and fleet.mission.kind == "explore"
    assert fleet.mission.area == (0.0, 0.0, 100.0, 100.0)

    class FakeMapService:
        live = LiveMap(OccupancyMap(GridSpec(100.0, 1.0), MapParams()))
    from dataclasses import replace
    cfg2 = replace(cfg, map=replace(cfg.map, avoid=True))
    station = build_station(cfg2, fleet, entries, FakeMapService())
    assert station.avoidance is None and fleet.avoid is None
    assert fleet.mission.omap is FakeMapService.live.map


def test_explore_scenario_without_world_is_a_scenario_error(tmp_path):
    from gcs.io.config import load_config
    from gcs.io.service import build_fleet

    p = tmp_path / "fleet.toml"
    p.write_text(f'[fleet]\nname = "t"\nscenario = "{ROOT / "gcs/data/scenarios/paper.toml"}"\n'
                 '[mission]\nkind = "explore"\n[map]\npublish = false\narea_size = 100.0\n'
                 + "".join(f'[[rovers]]\nrole = "{n}"\nurl = "udpin:127.0.0.1:{14550 + i}"\nsysid = {i + 1}\n'
                           for i, n in enumerate(load_scenario(ROOT / "gcs/data/scenarios/paper.toml").names)))
    with pytest.raises(ScenarioError, match=r"paper\.toml: key 'world\.size'"):
        build_fleet(load_config(p))


def test_explore_settings_errors_name_the_key():
    with pytest.raises(ScenarioError, match=r"s\.toml: .*world\.explore\.lookahed_m"):
        explore_settings({"size": 100.0, "explore": {"lookahed_m": 3.0}}, source="s.toml", error=ScenarioError)
    with pytest.raises(ScenarioError, match=r"world\.explore\.area"):
        explore_settings({"size": 50.0, "explore": {"area": [0, 0, 60, 40]}}, source="s.toml", error=ScenarioError)
    assert explore_settings({"size": 50.0}, source="s.toml") == ExploreConfig()


def test_station_hands_each_rovers_obstacle_distance_to_the_mission():
    """Bytes in: OBSTACLE_DISTANCE of rover 2 on its own link reaches the mission's fan of slot 1 (and
    the map); the same report from a foreign sysid on that link does not."""
    from gcs.fleet.core import FleetParams, RoverSlot, fleet_from_scenario
    from gcs.station import Station
    from protocols.codec import MavCodec
    from protocols.frames import WorldFrame

    sc, _, m, omap = mission_of()
    slots = [RoverSlot(n, i + 1, f"mem://{i + 1}") for i, n in enumerate(sc.names)]
    fleet = fleet_from_scenario(sc, slots, frame=WorldFrame(47.0, 8.0), params=FleetParams())
    fleet.mission = m
    station = Station(fleet, [True] * 3, live_map=LiveMap(omap))
    r2, r9 = MavCodec(system_id=2, component_id=1, datagrams=True), MavCodec(system_id=9, component_id=1, datagrams=True)
    kw = dict(time_usec=1, ranges_m=[4.0, 6.0, 20.0], angle_offset_deg=-10.0, increment_deg=10.0,
              min_distance_m=0.2, max_distance_m=15.0)
    station.receive(1, r9.obstacle_distance(**kw), 1.0)
    assert m.fans.scans == 0
    station.receive(1, r2.obstacle_distance(**kw), 1.0)
    assert m.fans.scans == 1
    np.testing.assert_allclose(m.fans.ranges[1, :3], [4.0, 6.0, 15.0])      # "nothing" = max range
    np.testing.assert_allclose(m.fans.angles[1, :3], np.radians([10.0, 0.0, -10.0]))
    assert station.map.reports == 2
