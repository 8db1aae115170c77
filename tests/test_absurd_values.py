"""Absurd values are refused, not crashed on: one line naming the key and the file, exit code 2.

Each class goes through the command line as a user meets it (a subprocess of `gcs`), with the
bundled files edited by one value. Every check also runs the unedited file's loader in-process, so
the refusal is the edited value's doing (the same command with the good file gets past validation)."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gcs.data import data_dir

DATA = data_dir()
PAPER = (DATA / "scenarios" / "paper.toml").read_text()


def _gcs(*args, timeout=120):
    return subprocess.run([sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main())", *args],
                          capture_output=True, text=True, timeout=timeout)


def _edited(tmp_path: Path, name: str, text: str, old: str, new: str) -> Path:
    assert old in text, old
    p = tmp_path / name
    p.write_text(text.replace(old, new, 1))
    return p


def _refused(r, file: Path, *words):
    """Exit 2, one line on stderr naming the file and the words, no traceback."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and "OverflowError" not in r.stderr
    assert str(file.name) in lines[0], lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


SCENARIO_CASES = {
    # class: (old text, new text, words of the message)
    "steps": ("duration_s = 800.0", "duration_s = 1e12", ("duration_s / dt_s", "2,000,000")),
    "far_start": ("start = [0.0, 250.0, -30.0]", "start = [1e300, 250.0, -30.0]", ("'leader.start'",)),
    "nan_speed": ("v_d = 5.0", "v_d = nan", ("'scenario.v_d'", "finite")),
    "v_d_above_max": ("v_d = 5.0", "v_d = 50.0", ("'scenario.v_d'", "max_speed")),
}
#: more of the same classes, checked in-process (the CLI path is the one above)
LOADER_CASES = {
    "huge_max_speed": ("max_speed = 10.0", "max_speed = 1e300", "'vehicle.max_speed'"),
    "infinite_radius": ('kind = "line"\nstart = [0.0, 0.0]\nheading_deg = 0.0',
                        'kind = "arc"\nradius = inf\nstart_angle_deg = 0.0', "'path.radius' must be a finite"),
    "huge_offset": ("offset = [-500.0, -300.0]", "offset = [-5e9, -300.0]", "'followers[0].offset'"),
    "huge_waypoint": ('kind = "line"\nstart = [0.0, 0.0]\nheading_deg = 0.0',
                      'kind = "waypoints"\npoints = [[0.0, 0.0], [1e30, 0.0]]', "'path.points'"),
    "tiny_dt": ("dt_s = 0.1", "dt_s = 1e-300", "'scenario.dt_s'"),
}


@pytest.mark.parametrize("case", sorted(SCENARIO_CASES))
def test_gcs_simulate_refuses_an_absurd_scenario_value(tmp_path, case):
    old, new, words = SCENARIO_CASES[case]
    f = _edited(tmp_path, f"{case}.toml", PAPER, old, new)
    r = _gcs("simulate", "--scenario", str(f), "--out", str(tmp_path / "out"), "--no-figures")
    _refused(r, f, *words)
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_the_unedited_scenario_loads_and_the_loader_refuses_each_edit():
    """The cases fail because of their one edit (the same file unedited is valid)."""
    import tomllib

    from gcs.scenario import ScenarioError, scenario_from_dict

    sc = scenario_from_dict(tomllib.loads(PAPER), "paper.toml")
    assert sc.duration_s == 800.0 and sc.v_d == 5.0
    for case, (old, new, words) in LOADER_CASES.items():
        assert old in PAPER, case
        with pytest.raises(ScenarioError, match=re.escape(words)):
            scenario_from_dict(tomllib.loads(PAPER.replace(old, new, 1)), f"{case}.toml")


def test_gcs_run_refuses_a_tick_rate_that_cannot_be_met(tmp_path):
    text = (DATA / "fleet-sim.toml").read_text().replace('"scenarios/', f'"{DATA}/scenarios/').replace(
        '"gains/', f'"{DATA}/gains/')
    f = _edited(tmp_path, "tick.toml", text, "tick_rate_hz = 10.0", "tick_rate_hz = 50000.0")
    line = _refused(_gcs("run", "--config", str(f), timeout=60), f, "'fleet.tick_rate_hz'", "wall second")
    assert "50000" in line
    ok = _edited(tmp_path, "ok.toml", text, "tick_rate_hz = 10.0", "tick_rate_hz = 20.0")
    from gcs.io.config import load_config

    assert load_config(ok).tick_rate_hz == 20.0       # a sane rate in the same file loads


def test_gcs_explore_refuses_a_grid_that_cannot_be_allocated(tmp_path):
    text = (DATA / "scenarios" / "explore_small.toml").read_text()
    f = _edited(tmp_path, "grid.toml", text, "size = 100.0", "size = 1e7")
    r = _gcs("explore", "--scenario", str(f), "--out", str(tmp_path / "out"), "--no-figures", timeout=60)
    _refused(r, f, "'world.explore.cell_size_m'", "'world.size'", "cells")


def test_a_map_section_too_big_to_allocate_is_refused(tmp_path):
    from gcs.io.config import ConfigError, config_from_dict
    import tomllib

    text = (DATA / "fleet-sim-map.toml").read_text()
    data = tomllib.loads(text)
    data["map"] = dict(data.get("map", {}), area_size=20000.0, cell_size=0.5)   # 40000^2 cells
    with pytest.raises(ConfigError, match=r"fleet-sim-map.toml: \[map\]: .*40000 x 40000 cells"):
        config_from_dict(data, DATA / "fleet-sim-map.toml")


def test_metrics_json_is_standard_json_even_with_non_finite_values():
    """json.dumps writes NaN / Infinity by default (not JSON); metrics.dumps writes null."""
    from gcs.metrics import dumps

    m = {"leader": {"settling_time_s": math.inf, "x": float("nan")}, "v": np.float64(-np.inf), "n": np.int64(3)}
    with pytest.raises(ValueError):
        json.loads(json.dumps({k: float(v) if k == "v" else v for k, v in m.items()}, default=int),
                   parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    text = dumps(m)
    assert not re.search(r"NaN|Infinity", text)
    assert json.loads(text) == {"leader": {"settling_time_s": None, "x": None}, "v": None, "n": 3}


def test_a_map_sized_by_the_scenarios_world_too_big_to_allocate_is_refused_at_load(tmp_path):
    # [map] without area_size takes the scenario's [world] size: checked when the config loads (before: only
    # when the map grid was built), exit 2 naming both keys and both files
    scen = _edited(tmp_path, "huge_world.toml", (DATA / "scenarios" / "map_small.toml").read_text(),
                   "size = 60.0", "size = 1e6")
    text = (DATA / "fleet-sim-map.toml").read_text()
    assert 'scenario = "scenarios/map_small.toml"' in text and "area_size" not in text.split("[map]")[1].split("\n[")[0]
    cfg = _edited(tmp_path, "fleet.toml", text, 'scenario = "scenarios/map_small.toml"', f'scenario = "{scen}"')
    cfg.write_text(cfg.read_text().replace('gains = "gains/fleet.toml"', f'gains = "{DATA / "gains" / "fleet.toml"}"')
                   .replace('state = "../out/map-run/map_state.npz"', f'state = "{tmp_path / "s.npz"}"'))
    from gcs.io.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=r"fleet.toml: key 'map.cell_size' = 1 with the scenario's key 'world.size' "
                                          r"= 1e\+06 \(.*huge_world.toml; .*1000000 x 1000000 cells"):
        load_config(cfg)
    line = _refused(_gcs("run", "--config", str(cfg), timeout=60), cfg, "'map.cell_size'", "'world.size'", "cells")
    assert "huge_world.toml" in line
    ok = _edited(tmp_path, "ok.toml", cfg.read_text(), "cell_size = 1.0", "cell_size = 200.0")  # 5000^2 cells
    assert load_config(ok).map.cell_size == 200.0
