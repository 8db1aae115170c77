"""``python -m sim.rover --world FILE.toml``: sensor options parsed at the edge,
the endpoint gets sensors only with a world (no network: parse + build only)."""

from __future__ import annotations

import pytest

from protocols.codec import MavCodec, MineDetectorScan, ObstacleDistance
from sim.rover import build_endpoint, parse_args
from sim.rover_endpoint import RoverFleet
from sim.rover_sensors import SensorRovers

WORLD = """
[world]
size = 50.0
mines = [[12.0, 0.5]]

[[world.rocks]]
type = "circle"
center = [25.0, 0.0]
radius = 2.0
"""

BASE = ["--fleet", "f", "--count", "2", "--no-zenoh", "--mavlink", "udpin:127.0.0.1:0"]


@pytest.fixture
def world_file(tmp_path):
    p = tmp_path / "w.toml"
    p.write_text(WORLD)
    return p


def test_without_world_nothing_changes():
    cfg, _ = parse_args(BASE)
    assert cfg.world is None and cfg.fan is None and cfg.detector is None
    fleet, endpoint = build_endpoint(cfg, 0.0)
    assert endpoint is fleet and isinstance(fleet, RoverFleet)


def test_world_turns_sensors_on_and_they_report(world_file):
    cfg, _ = parse_args(BASE + ["--world", str(world_file), "--fan-beams", "21", "--fan-range", "15",
                                "--detector-sysid", "1", "--obstacle-rate-hz", "10", "--detector-rate-hz", "2"])
    assert cfg.world.size == 50.0 and len(cfg.world.circles) == 1 and len(cfg.world.mines) == 1
    assert cfg.fan.beam_count == 21 and cfg.fan.max_range_m == 15.0 and cfg.detector_sysids == (1,)
    fleet, ep = build_endpoint(cfg, 0.0)
    assert isinstance(ep, SensorRovers) and ep.fleet is fleet
    gcs = MavCodec(system_id=255, component_id=190, datagrams=True)
    got = []
    t = 0.0
    for _ in range(100):                       # 2 s
        t = round(t + 0.02, 9)
        for _sysid, frame in ep.tick(t):
            got += gcs.feed(frame)
    od = [e for e in got if isinstance(e, ObstacleDistance)]
    ms = [e for e in got if isinstance(e, MineDetectorScan)]
    assert 38 <= len(od) <= 42 and {e.sysid for e in od} == {1, 2}
    assert 3 <= len(ms) <= 5 and {e.sysid for e in ms} == {1}
    assert od[0].max_distance_m == 15.0
    assert gcs.counters.dropped == 0


@pytest.mark.parametrize("extra,needle", [
    (["--fan-beams", "9"], "need --world"),
    (["--world", "/nonexistent/w.toml"], "/nonexistent/w.toml"),
])
def test_bad_sensor_arguments_exit_2(extra, needle, capsys):
    with pytest.raises(SystemExit) as e:
        parse_args(BASE + extra)
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_bad_world_files_exit_2_naming_the_problem(tmp_path, capsys):
    cases = {"nope.toml": ("[other]\nx = 1\n", "no [world]"),
             "bad.toml": ("[world\n", "not valid TOML"),
             "key.toml": ("[world]\nsize = 10.0\nsizee = 3\n", "sizee")}
    for name, (text, needle) in cases.items():
        p = tmp_path / name
        p.write_text(text)
        with pytest.raises(SystemExit) as e:
            parse_args(BASE + ["--world", str(p)])
        assert e.value.code == 2
        assert needle in capsys.readouterr().err, name


def test_sensor_option_conflicts_exit_2(world_file, capsys):
    for extra in (["--no-detector", "--detector-sysid", "1"], ["--detector-sysid", "7"], ["--fan-beams", "80"],
                  ["--obstacle-rate-hz", "0"]):
        with pytest.raises(SystemExit) as e:
            parse_args(BASE + ["--world", str(world_file)] + extra)
        assert e.value.code == 2, extra
    capsys.readouterr()
