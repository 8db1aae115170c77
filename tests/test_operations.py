"""The operator's mission commands in memory (issue 12 item 1): the contract (protocols.command),
the slot feasibility rule, and pause / resume / abort of a configured mission on a Station and
simulated rovers (the mission clock stops and runs again; abort ends the run). Over the wire, as
a service: tests/test_operator_service.py."""

from __future__ import annotations

import json

import pytest

from gcs.control.path import ArcPath, LinePath
from gcs.fleet.bringup import Input, Phase
from gcs.fleet.operations import MissionContext, slot_speeds
from protocols import command as C
from test_station import SC
from test_vehicle_authority import cmd, pair


def test_contract_round_trip_and_refusals():
    assert C.encode_request(C.Request("pause")) == b'{"v": 1, "cmd": "pause"}'
    for req in (C.Request("resume"), C.Request("abort"), C.Request("speed", v_d=6.0), C.Request("gains", gains="x"),
                C.Request("start", path={"kind": "line"}, duration_s=10.0),
                C.Request("slots", slots={"left": (-1.0, 2.0)})):
        assert C.decode_request(C.encode_request(req)) == req
    for payload, why in (('{"v":1,"cmd":"pause","rover":1}', "unknown field"),
                         ('{"v":1,"cmd":"speed"}', "missing field 'v_d'"),
                         ('{"v":1,"cmd":"speed","v_d":"fast"}', "'v_d' must be a finite number"),
                         ('{"v":1,"cmd":"slots","slots":{"left":[1]}}', "slot of 'left' must be [dx, dy]"),
                         ('{"v":1,"cmd":"start","path":{},"scenario":"arc"}', "not both"),
                         ('{"v":1,"cmd":"gains","gains":""}', "non-empty string")):
        with pytest.raises(C.CommandError, match=rf".*{why[:20]}"):
            C.decode_request(payload)


def test_slot_speed_on_the_curvature():
    assert slot_speeds(LinePath(0, 0, 0), [0, -500], [0, -3000], 5.0)[0] == pytest.approx(5.0)
    need, j = slot_speeds(ArcPath(0, 2000, 2000, -1.5708), [0, -500, -500], [0, -3000, 300], 5.0)
    assert j == 1 and need == pytest.approx(5.0 * ((500 / 2000) ** 2 + 2.5 ** 2) ** 0.5)


def test_pause_stops_the_clock_resume_runs_it_abort_ends_a_configured_run():
    p = pair(duration_s=600.0)
    f = p.fleet
    f.operations = MissionContext(controller=f.mission.controller, path=SC.path, ref_lead=SC.ref_lead, v_d=SC.v_d,
                                  limit=SC.actuator.limit, min_speed=SC.actuator.min_speed,
                                  max_speed=SC.actuator.max_speed, rejoin_speed_max=None, duration_s=600.0,
                                  nominal_dt_s=0.1, service=False)
    assert cmd(p, cmd="start").reason == "a formation mission is running (the config's)"
    p.run(20.0)
    assert f.mission_start_s is not None
    r = cmd(p, cmd="pause")
    assert r.ok and r.reason.startswith("paused: 3 rover(s) HOLD"), r.reason
    t0 = f.mission_time_s
    p.run(p.t + 3.0)
    assert [f.phase_of(i) for i in range(3)] == [Phase.HELD] * 3 and f.armed.all() and (f.mode == 4).all()
    assert f.mission_time_s == pytest.approx(t0, abs=0.11)
    assert cmd(p, cmd="resume").ok
    p.run(p.t + 5.0)
    assert [f.phase_of(i) for i in range(3)] == [Phase.ACTIVE] * 3
    assert t0 + 1.0 < f.mission_time_s < t0 + 5.0
    r = cmd(p, cmd="abort")
    assert (r.ok, r.reason) == (True, "aborted: 3 rover(s) HOLD and disarmed; mission over")
    out = p.step()
    p.run(p.t + 1.0)
    assert out.done and not f.armed.any()
    assert json.loads(C.encode_reply(r))["ok"] is True


def test_gcs_ctl_builds_the_requests():
    from gcs.cli import UsageError, build_parser
    from gcs.commands.ctl import request_of

    def req(*argv):
        return C.encode_request(request_of(build_parser().parse_args(["ctl", *argv, "--insecure"]))).decode()

    assert req("pause") == '{"v": 1, "cmd": "pause"}'
    assert req("abort") == '{"v": 1, "cmd": "abort"}'
    assert json.loads(req("start", "--scenario", "arc", "--duration-s", "60")) == {
        "v": 1, "cmd": "start", "scenario": "arc", "duration_s": 60.0}
    assert json.loads(req("slots", "right=-400,-300", "left=-400,300"))["slots"] == {
        "right": [-400.0, -300.0], "left": [-400.0, 300.0]}
    assert json.loads(req("speed", "6")) == {"v": 1, "cmd": "speed", "v_d": 6.0}
    assert json.loads(req("hold", "3")) == {"v": 1, "cmd": "hold", "rover": 3}
    for bad in (("pause", "3"), ("speed", "fast"), ("slots", "right"), ("hold", "--scenario", "arc")):
        with pytest.raises(UsageError):
            req(*bad)


def test_a_service_holds_unarmed_starts_aborts_and_starts_again():
    from gcs.fleet.operations import go_idle

    p = pair()
    f = p.fleet
    f.operations = MissionContext(controller=f.mission.controller, path=SC.path, ref_lead=SC.ref_lead, v_d=SC.v_d,
                                  limit=SC.actuator.limit, min_speed=SC.actuator.min_speed,
                                  max_speed=SC.actuator.max_speed, rejoin_speed_max=None, duration_s=None,
                                  nominal_dt_s=0.1, service=True)
    go_idle(f, f.operations)
    p.run(5.0)
    assert [f.phase_of(i) for i in range(3)] == [Phase.HELD] * 3 and not f.armed.any() and (f.mode == 4).all()
    assert f.authority.reason[0].startswith("no mission")
    for _ in range(2):  # a mission, aborted, then the next one
        assert cmd(p, cmd="start").ok
        p.run(p.t + 10.0)
        assert f.mission_start_s is not None and f.armed.all() and (f.mode == 15).all()
        assert cmd(p, cmd="abort").ok
        out = p.run(p.t + 2.0)
        assert not out.done and f.mission_start_s is None and not f.armed.any()
        assert [f.phase_of(i) for i in range(3)] == [Phase.HELD] * 3
    # a rover heard again armed while the service is idle is disarmed (it is brought to HELD, not armed)
    f.apply_input(1, Input.LINK_LOST, p.t)
    f.apply_input(1, Input.HEARTBEAT_GUIDED, p.t)  # back, armed in GUIDED: its bring-up starts over
    f.armed[1] = True
    sends = f.apply_input(1, Input.STREAMS_DONE, p.t)
    assert [s.action.name for s in sends] == ["HOLD", "DISARM"] and f.phase_of(1) is Phase.HELD


def test_a_service_config_needs_zenoh(tmp_path):
    from gcs.io.config import ConfigError, load_config

    rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "udp://127.0.0.1:{14550 + i}"\nsysid = {i + 1}\n'
                     for i, n in enumerate(SC.names))
    cfg = tmp_path / "f.toml"
    cfg.write_text(f'[fleet]\nname = "x"\nscenario = "{SC.source}"\n[mission]\nkind = "none"\n{rovers}')
    with pytest.raises(ConfigError, match="needs a \\[zenoh\\] section"):
        load_config(cfg)
    cfg.write_text(cfg.read_text().replace('kind = "none"', 'kind = "formation"'))
    assert load_config(cfg).mission.kind == "formation"


def _service(p, **kw):
    """``p``'s fleet as an idle service, with a controller of its own: `speed` and `slots` change the
    controller, and the pairs of test_vehicle_authority share one (a v_d of 4.5 left in it made a later
    test of that module fail in CI)."""
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import DEFAULT_GAINS
    from gcs.fleet.operations import go_idle

    f = p.fleet
    f.mission.controller = FuzzyFormationController(SC.formation(), DEFAULT_GAINS, surface=True)
    f.operations = MissionContext(controller=f.mission.controller, path=SC.path, ref_lead=SC.ref_lead, v_d=SC.v_d,
                                  limit=SC.actuator.limit, min_speed=SC.actuator.min_speed,
                                  max_speed=SC.actuator.max_speed, rejoin_speed_max=None, duration_s=None,
                                  nominal_dt_s=0.1, service=True, **kw)
    go_idle(f, f.operations)
    p.run(5.0)


#: an arc the paper's outer slot (-500, -300) cannot follow at v_d 5: it would need 5 * hypot(500 / 400,
#: 1 + 300 / 400) = 10.75 units/s, the vehicle's max is 10
TIGHT_ARC = {"kind": "arc", "center": [0.0, 400.0], "radius": 400.0, "start_angle_deg": -90.0, "direction": "ccw",
             "ref_lead": 150.0}


def test_an_operators_start_has_the_configs_speed_plan_and_start_approach():
    """An operator's `start` along a path some slot cannot hold at v_d slows the formation there, as a
    config's mission does (gcs.scenario.mission_speed_plan), and plans the leader's start approach where
    needed ([scenario] approach); a `speed` change plans again. Without the vehicle's limits in the
    context (the station before this) the same start is refused."""
    p = pair()
    _service(p, actuator=SC.actuator, approach=True)
    r = cmd(p, cmd="start", path=TIGHT_ARC)
    assert r.ok and "speed plan" in r.reason, r.reason
    m = p.fleet.mission
    assert m.approach and m.speed_plan is not None and float(m.speed_plan.v.max()) < 5.0
    first = float(m.speed_plan.v.min())
    r = cmd(p, cmd="speed", v_d=4.5)
    assert r.ok, r.reason
    assert m.speed_plan is not None and m.speed_plan.v_d == 4.5
    assert float(m.speed_plan.v.min()) == pytest.approx(first, rel=0.05)  # the arc's limit, whatever v_d
    p.run(p.t + 30.0)
    assert p.fleet.mission_start_s is not None
    q = pair()
    _service(q)
    r = cmd(q, cmd="start", path=TIGHT_ARC)
    assert not r.ok and "slot infeasible at this speed" in r.reason, r.reason
