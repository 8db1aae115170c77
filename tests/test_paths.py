"""Paths made of segments (gcs.control.path.SegmentPath): lines, arcs and filleted waypoint routes, with
arc length continuous across segments, in scenario files in world units or lat/lon, and the leader's
curvature feed-forward through changes of curvature."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from gcs.control.leader import heading_error
from gcs.control.path import ArcPath, LinePath, PathGeometryError, SegmentPath, reference_curvature, waypoint_path
from gcs.data import data_dir, scenario_path
from gcs.scenario import ScenarioError, load_scenario, scenario_from_dict

S_CURVE = SegmentPath.build((10.0, -5.0), 0.3, [(400.0, 0.0), (600.0, 1 / 400), (600.0, -1 / 250), (300.0, 0.0)])


def test_one_segment_paths_match_line_and_arc():
    s = np.linspace(-300.0, 3000.0, 97)
    qx, qy = np.random.default_rng(1).uniform(-500, 500, (2, 40))
    for ref, seg in ((LinePath(3.0, -2.0, 0.4), SegmentPath.build((3.0, -2.0), 0.4, [(1000.0, 0.0)])),
                     (ArcPath(0.0, 300.0, 300.0, -math.pi / 2, True),
                      SegmentPath.build((0.0, 0.0), 0.0, [(300.0 * math.pi, 1 / 300)])),
                     (ArcPath(0.0, -300.0, 300.0, math.pi / 2, False),
                      SegmentPath.build((0.0, 0.0), 0.0, [(300.0, -1 / 300)]))):
        for a, b in zip(ref.point(s), seg.point(s)):
            np.testing.assert_allclose(a, b, atol=1e-9)
        np.testing.assert_allclose(np.angle(np.exp(1j * (ref.heading(s) - seg.heading(s)))), 0, atol=1e-12)
        np.testing.assert_allclose(ref.curvature(s), seg.curvature(s), atol=1e-15)
        np.testing.assert_allclose(ref.cross_track(qx, qy + 100), seg.cross_track(qx, qy + 100), atol=1e-9)
        if isinstance(ref, LinePath):
            np.testing.assert_allclose(ref.project(qx, qy), seg.project(qx, qy), atol=1e-9)


def test_arc_length_and_heading_are_continuous_across_segments():
    s = np.linspace(-50.0, S_CURVE.length + 50.0, 20001)
    x, y = S_CURVE.point(s)
    step = np.hypot(np.diff(x), np.diff(y))
    np.testing.assert_allclose(step, np.diff(s), rtol=1e-6)            # unit speed: no jump at a joint
    h = S_CURVE.heading(s)
    assert np.abs(np.diff(h)).max() < 1e-3
    np.testing.assert_allclose(np.arctan2(np.diff(y), np.diff(x)), 0.5 * (h[1:] + h[:-1]), atol=1e-6)
    assert list(np.unique(S_CURVE.curvature(s))) == sorted({0.0, 1 / 400, -1 / 250})


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(-60.0, 60.0))
def test_project_finds_the_arc_length_of_a_point_beside_the_path(u, off):
    s = u * S_CURVE.length
    x, y = S_CURVE.point(s)
    h = S_CURVE.heading(s)
    px, py = x - off * math.sin(h), y + off * math.cos(h)               # `off` to the left of the path at s
    assert float(S_CURVE.project(px, py)) == pytest.approx(s, abs=1e-6)
    assert float(S_CURVE.cross_track(px, py)) == pytest.approx(off, abs=1e-6)


def test_waypoint_corners_are_filleted_tangent_arcs():
    pts = [(0.0, 0.0), (1000.0, 0.0), (1000.0, 1000.0), (2000.0, 2000.0), (3000.0, 1000.0), (4000.0, 1000.0)]
    p = waypoint_path(pts, 200.0)
    turns = np.flatnonzero(p.kappa)
    assert len(turns) == 4                                              # four corners, both directions
    assert set(np.sign(p.kappa[turns])) == {-1.0, 1.0}
    for i, (cx, cy) in enumerate(pts[1:-1]):                            # the arc passes inside each corner
        hd_in = math.atan2(cy - pts[i][1], cx - pts[i][0])
        hd_out = math.atan2(pts[i + 2][1] - cy, pts[i + 2][0] - cx)
        turn = abs(np.angle(np.exp(1j * (hd_out - hd_in))))
        assert float(p.distance_to(cx, cy)) == pytest.approx(200.0 * (1 / math.cos(turn / 2) - 1), abs=1e-6)
    ex, ey = p.point(p.length)
    assert (float(ex), float(ey)) == pytest.approx((4000.0, 1000.0), abs=1e-6)
    with pytest.raises(PathGeometryError, match=r"leg 1 \(waypoint 1 -> 2, 1000 units\) is too short"):
        waypoint_path(pts, 1500.0)


def test_the_lean_feed_forward_is_exact_for_a_leader_on_the_path_through_a_change_of_curvature():
    """A leader on the path, on its tangent, with the reference L ahead sees zero heading error with the
    chord-circle curvature, wherever the two points fall (a line and an arc between them); the arc's own
    curvature at the reference (what a one-segment path uses) leaves an error there."""
    lead = 150.0
    s_l = np.array([250.0, 300.0, 350.0, 390.0, 700.0, 950.0, 1100.0])  # around the joints at 400 and 1000
    x, y = S_CURVE.point(s_l)
    th = S_CURVE.heading(s_l)
    rx, ry = S_CURVE.point(s_l + lead)
    e = heading_error(x, y, th, rx, ry, reference_curvature(S_CURVE, s_l + lead, lead))
    np.testing.assert_allclose(e, 0.0, atol=1e-12)
    e_ref = heading_error(x, y, th, rx, ry, S_CURVE.curvature(s_l + lead))
    assert np.abs(e_ref[[1, 2, 3, 5]]).min() > 0.02                     # straddling a joint: 0.02 .. 0.3 rad
    arc = ArcPath(0.0, 300.0, 300.0, -math.pi / 2)                      # a one-segment path: its curvature, exact
    assert np.array_equal(reference_curvature(arc, s_l, lead), arc.curvature(s_l))


def test_bundled_s_curve_and_waypoint_scenarios():
    sc = load_scenario(scenario_path("s_curve"))
    assert isinstance(sc.path, SegmentPath) and len(sc.path.kappa) == 4
    assert set(np.sign(sc.path.kappa)) == {-1.0, 0.0, 1.0}
    assert sc.speed_plan is not None                                    # the outer slot needs 10.8 on r = 400
    wp = load_scenario(scenario_path("waypoints"))
    assert np.count_nonzero(wp.path.kappa) >= 4 and wp.speed_plan is None  # default fillets keep v_d


def test_waypoints_as_lat_lon_give_the_same_path(tmp_path):
    from protocols.frames import WorldFrame

    d = tomllib.loads(scenario_path("waypoints").read_text())
    pts = d["path"].pop("points")
    wf = WorldFrame(47.4, 8.5, 0.0, 2.0)
    north, east, _ = wf.world_to_ned(np.array(pts)[:, 0], np.array(pts)[:, 1], 0.0)
    lat, lon = wf.ned_to_latlon(north, east)
    d["path"].update(latlon=[[float(a), float(b)] for a, b in zip(lat, lon)], home=[47.4, 8.5], metres_per_unit=2.0)
    got = scenario_from_dict(d, "latlon").path
    want = load_scenario(scenario_path("waypoints")).path
    for k in ("x0", "y0", "h0", "seg_length", "kappa"):
        np.testing.assert_allclose(getattr(got, k), getattr(want, k), atol=1e-6, err_msg=k)
    d["path"].pop("home")
    with pytest.raises(ScenarioError, match=r"latlon: \[path\]: latlon waypoints need home"):
        scenario_from_dict(d, "latlon")


def test_a_fillet_that_does_not_fit_is_refused_naming_the_leg():
    d = tomllib.loads((data_dir() / "scenarios" / "waypoints.toml").read_text())
    d["path"]["fillet_radius"] = 5000.0
    with pytest.raises(ScenarioError, match=r"wp.toml: \[path\]: leg 1 \(waypoint 1 -> 2, 2000 units\) is too short"):
        scenario_from_dict(d, "wp.toml")


def test_a_fleet_configs_mission_path_replaces_the_scenarios():
    """[mission.path] in a fleet config: checked at load naming mission.path.<key>; latlon waypoints
    without a home take the [frame] home; gcs run's scenario then follows it (with its speed plan)."""
    from gcs.io.config import ConfigError, config_from_dict
    from gcs.scenario import with_path

    src = data_dir() / "fleet-sim.toml"
    d = tomllib.loads(src.read_text())
    lat, lon = d["frame"]["home_lat_deg"], d["frame"]["home_lon_deg"]
    d.setdefault("mission", {})["path"] = {"kind": "waypoints", "fillet_radius": 100.0,
                                           "latlon": [[lat, lon], [lat, lon + 0.01], [lat + 0.01, lon + 0.01]]}
    cfg = config_from_dict(d, src)
    sc = with_path(load_scenario(cfg.scenario), cfg.mission.path, cfg.source,
                   home=(cfg.home_lat_deg, cfg.home_lon_deg), metres_per_unit=cfg.metres_per_unit)
    assert sc.path.names[1] == "corner 2 (arc r=100)" and sc.source == str(src)
    assert sc.speed_plan.stretches[0].segment == "corner 2 (arc r=100)"    # the outer slot needs 32 there
    d["mission"]["path"]["pointz"] = [[0.0, 0.0]]
    with pytest.raises(ConfigError, match=r"fleet-sim.toml: unknown key 'mission.path.pointz'"):
        config_from_dict(d, src)
