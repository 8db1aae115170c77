"""fleetbase.config: one helper validating a TOML table into a frozen dataclass, used by every loader."""

from __future__ import annotations

import dataclasses
import enum
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from fleetbase.config import InvalidConfigError, key_names, load_file, load_table, read_toml, setting
from fleetbase.errors import UserError

ROOT = Path(__file__).resolve().parents[1]


class Colour(enum.Enum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Inner:
    depth_m: float = setting(1.0, ge=0, le=10)
    label: str = "x"


@dataclass(frozen=True, kw_only=True)
class Item:
    name: str
    weight_kg: float = setting(gt=0)


@dataclass(frozen=True, kw_only=True)
class Line:
    kind: Literal["line"]
    length_m: float = 1.0


@dataclass(frozen=True, kw_only=True)
class Arc:
    kind: Literal["arc"]
    radius_m: float = setting(gt=0)


def _even(n: int) -> None:
    if n % 2:
        raise ValueError(f"must be even, got {n}")


@dataclass(frozen=True, kw_only=True)
class Top:
    rate_hz: float = setting(gt=0)                       # required
    count: int = setting(3, ge=1, check=_even)
    enabled: bool = True
    mode: Literal["peer", "client"] = "peer"
    colour: Colour = Colour.RED
    out: Path | None = None
    limit_m: float | None = setting(None, gt=0)
    start: tuple[float, float] = (0.0, 0.0)
    names: tuple[str, ...] = ()
    inner: Inner = field(default_factory=Inner)
    items: tuple[Item, ...] = ()
    shape: Line | Arc | None = None
    notes: dict = field(default_factory=dict)
    computed: int = setting(0, in_file=False)

    def __post_init__(self) -> None:
        if self.limit_m is not None and self.limit_m < self.start[0]:
            raise ValueError(f"limit_m must be >= start[0], got {self.limit_m} < {self.start[0]}")


def load(table: dict, **kw) -> Top:
    return load_table(Top, table, where="cfg.toml", **kw)


def error_of(table: dict) -> str:
    with pytest.raises(InvalidConfigError) as e:
        load(table)
    assert isinstance(e.value, UserError) and isinstance(e.value, ValueError) and e.value.exit_code == 2
    msg = str(e.value)
    assert msg.startswith("cfg.toml: ") and "\n" not in msg
    return msg


def test_values_and_defaults_come_from_the_dataclass():
    t = load({"rate_hz": 5, "out": "a/b.json", "start": [1, 2], "names": ["p", "q"], "colour": "blue",
              "inner": {"depth_m": 2}, "items": [{"name": "a", "weight_kg": 1.5}], "shape": {"kind": "arc",
                                                                                           "radius_m": 3},
              "notes": {"free": [1, "x"]}, "mode": "client"}, base_dir=Path("/cfg"))
    assert t.rate_hz == 5.0 and isinstance(t.rate_hz, float)
    assert t.count == 3 and t.enabled is True and t.limit_m is None and t.computed == 0
    assert t.out == Path("/cfg/a/b.json") and t.start == (1.0, 2.0) and t.names == ("p", "q")
    assert t.colour is Colour.BLUE and t.mode == "client"
    assert t.inner == Inner(depth_m=2.0) and t.items == (Item(name="a", weight_kg=1.5),)
    assert t.shape == Arc(kind="arc", radius_m=3.0) and t.notes == {"free": [1, "x"]}
    with pytest.raises(dataclasses.FrozenInstanceError):
        t.rate_hz = 1.0
    assert load({"rate_hz": 1, "out": "/abs/x"}).out == Path("/abs/x")
    assert load({"rate_hz": 1, "out": "rel/x"}).out == Path("rel/x")       # no base_dir: as written
    assert load({"rate_hz": 1}, given={"computed": 7}).computed == 7
    assert load({"rate_hz": 1, "shape": {"kind": "line"}}).shape == Line(kind="line", length_m=1.0)


def test_unknown_key_names_file_key_and_the_known_keys():
    msg = error_of({"rate_hz": 1, "rate_hx": 2})
    assert msg.startswith("cfg.toml: unknown key 'rate_hx' (known: rate_hz, count, enabled, mode, colour,")
    assert "computed" not in msg                            # set by code: not a key of the file
    assert error_of({"rate_hz": 1, "computed": 1}).startswith("cfg.toml: unknown key 'computed'")


def test_unknown_keys_in_nested_tables_name_the_full_path():
    assert error_of({"rate_hz": 1, "inner": {"dept_m": 1}}) == \
        "cfg.toml: unknown key 'inner.dept_m' (known: depth_m, label)"
    assert error_of({"rate_hz": 1, "items": [{"name": "a", "weight_kg": 1}, {"name": "b", "weight_kg": 1, "w": 2}]}) \
        == "cfg.toml: unknown key 'items[1].w' (known: name, weight_kg)"
    assert error_of({"rate_hz": 1, "shape": {"kind": "line", "radius_m": 2}}) == \
        "cfg.toml: unknown key 'shape.radius_m' (known: kind, length_m)"


def test_section_prefixes_every_key():
    with pytest.raises(InvalidConfigError, match=r"^f\.toml: unknown key 'a\.b\.rate_hx'"):
        load_table(Top, {"rate_hz": 1, "rate_hx": 1}, where="f.toml", section="a.b")
    with pytest.raises(InvalidConfigError, match=r"^f\.toml: \[a\.b\]: limit_m must be >= start\[0\]"):
        load_table(Top, {"rate_hz": 1, "limit_m": 1, "start": [2, 0]}, where="f.toml", section="a.b")


@pytest.mark.parametrize("table, message", [
    ({"rate_hz": "5"}, "key 'rate_hz' must be a number, got '5'"),
    ({"rate_hz": True}, "key 'rate_hz' must be a number, got True"),
    ({"rate_hz": 1, "count": 2.0}, "key 'count' must be an integer, got 2.0"),
    ({"rate_hz": 1, "count": True}, "key 'count' must be an integer, got True"),
    ({"rate_hz": 1, "enabled": 1}, "key 'enabled' must be a boolean, got 1"),
    ({"rate_hz": 1, "mode": "router"}, "key 'mode' must be one of \"peer\", \"client\", got 'router'"),
    ({"rate_hz": 1, "colour": "green"}, "key 'colour' must be one of 'red', 'blue', got 'green'"),
    ({"rate_hz": 1, "out": 3}, "key 'out' must be a path (string), got 3"),
    ({"rate_hz": 1, "start": [1]}, "key 'start' must be a list of 2 numbers, got [1]"),
    ({"rate_hz": 1, "start": [1, "a"]}, "key 'start' must be a list of 2 numbers, got [1, 'a']"),
    ({"rate_hz": 1, "start": 1.0}, "key 'start' must be a list of 2 numbers, got 1.0"),
    ({"rate_hz": 1, "names": ["a", 2]}, "key 'names[1]' must be a string, got 2"),
    ({"rate_hz": 1, "inner": 3}, "[inner] must be a table, got 3"),
    ({"rate_hz": 1, "inner": {"label": 3}}, "key 'inner.label' must be a string, got 3"),
    ({"rate_hz": 1, "items": {"name": "a"}}, "key 'items' must be an array of tables, got a table"),
    ({"rate_hz": 1, "notes": [1]}, "key 'notes' must be a table, got [1]"),
    ({"rate_hz": 1, "shape": {"kind": "spiral"}}, "key 'shape.kind' must be one of \"line\", \"arc\", got 'spiral'"),
    ({"rate_hz": 1, "shape": {"kind": ["line"]}}, "key 'shape.kind' must be one of \"line\", \"arc\", got ['line']"),
    ({"rate_hz": 1, "mode": ["peer"]}, "key 'mode' must be one of \"peer\", \"client\", got ['peer']"),
])
def test_wrong_types_name_the_key_the_type_and_the_value(table, message):
    assert error_of(table) == f"cfg.toml: {message}"


@pytest.mark.parametrize("table, message", [
    ({"rate_hz": 0}, "key 'rate_hz' must be > 0, got 0"),
    ({"rate_hz": -1.5}, "key 'rate_hz' must be > 0, got -1.5"),
    ({"rate_hz": math.inf}, "key 'rate_hz' must be a finite number, got inf"),
    ({"rate_hz": math.nan}, "key 'rate_hz' must be a finite number, got nan"),
    ({"rate_hz": 1, "count": 0}, "key 'count' must be >= 1, got 0"),
    ({"rate_hz": 1, "count": 3}, "key 'count': must be even, got 3"),
    ({"rate_hz": 1, "limit_m": -2}, "key 'limit_m' must be > 0, got -2"),
    ({"rate_hz": 1, "inner": {"depth_m": 11}}, "key 'inner.depth_m' must be in [0, 10], got 11"),
    ({"rate_hz": 1, "items": [{"name": "a", "weight_kg": 0}]}, "key 'items[0].weight_kg' must be > 0, got 0"),
    ({"rate_hz": 1, "shape": {"kind": "arc", "radius_m": -1}}, "key 'shape.radius_m' must be > 0, got -1"),
    ({"rate_hz": 1, "limit_m": 1, "start": [2, 0]}, "limit_m must be >= start[0], got 1.0 < 2.0"),
])
def test_out_of_range_names_the_key_the_range_and_the_value(table, message):
    assert error_of(table) == f"cfg.toml: {message}"


def test_missing_required_keys_and_sections():
    assert error_of({}) == "cfg.toml: missing key 'rate_hz'"
    assert error_of({"rate_hz": 1, "items": [{"name": "a"}]}) == "cfg.toml: missing key 'items[0].weight_kg'"
    assert error_of({"rate_hz": 1, "shape": {"length_m": 2}}) == "cfg.toml: missing key 'shape.kind'"
    assert error_of({"rate_hz": 1, "shape": {"kind": "arc"}}) == "cfg.toml: missing key 'shape.radius_m'"

    @dataclass(frozen=True)
    class Outer:
        inner: Inner

    with pytest.raises(InvalidConfigError, match=r"^o\.toml: missing section \[inner\]$"):
        load_table(Outer, {}, where="o.toml")
    with pytest.raises(InvalidConfigError, match=r"^o\.toml: the file must be a table"):
        load_table(Outer, [1], where="o.toml")


def test_key_names_and_error_class():
    class MyError(InvalidConfigError):
        pass

    assert key_names(Inner) == ("depth_m", "label")
    with pytest.raises(MyError, match="unknown key 'z'"):
        load_table(Inner, {"z": 1}, where="w", error=MyError)


def test_unsupported_annotation_is_a_bug_not_a_user_error():
    @dataclass(frozen=True)
    class Bad:
        x: set = field(default_factory=set)

    with pytest.raises(TypeError):
        load_table(Bad, {"x": [1]}, where="b")


def test_read_toml_names_the_file_and_the_line(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[a]\nx = 1\ny = \n")
    with pytest.raises(InvalidConfigError) as e:
        read_toml(p)
    assert str(e.value).startswith(f"{p}: not valid TOML: ") and "line 3" in str(e.value)
    with pytest.raises(InvalidConfigError, match=r"missing\.toml: config file not found"):
        read_toml(tmp_path / "missing.toml")
    with pytest.raises(InvalidConfigError, match="cannot read scenario file"):
        read_toml(tmp_path, what="scenario file")
    p.write_bytes(b"x = '\xff'\n")
    with pytest.raises(InvalidConfigError, match="cannot read"):
        read_toml(p)


def test_load_file_resolves_paths_relative_to_the_file(tmp_path):
    p = tmp_path / "sub" / "c.toml"
    p.parent.mkdir()
    p.write_text('rate_hz = 2\nout = "o/r.json"\n[inner]\ndepth_m = 3\n')
    t = load_file(Top, p)
    assert t.out == p.parent / "o/r.json" and t.inner.depth_m == 3.0
    p.write_text("rate_hz = 2\nbogus = 1\n")
    with pytest.raises(InvalidConfigError, match=rf"^{p}: unknown key 'bogus'"):
        load_file(Top, p)


# ------------------------------------------------------------------ every loader uses it


def _gains_text() -> str:
    return (ROOT / "deploy/gains/paper50.toml").read_text()


def _with_key(text: str, section: str, line: str) -> str:
    """``text`` with ``line`` added as the first key of ``[section]``."""
    head = re.compile(rf"^\[{re.escape(section)}\][^\n]*\n", re.M)
    assert head.search(text), section
    return head.sub(lambda m: m.group(0) + line + "\n", text, count=1)


def _scenario(tmp_path, section, line, base="paper.toml"):
    p = tmp_path / "s.toml"
    p.write_text(_with_key((ROOT / "deploy/scenarios" / base).read_text(), section, line))
    return p


def _load_scenario(p):
    from gcs.scenario import load_scenario

    return load_scenario(p)


def _load_explore(p):
    from gcs.lab.explore import explore_config

    return explore_config(_load_scenario(p))


def _load_world(p):
    from sim.world import world_from_toml

    w = tomllib.loads(p.read_text())["world"]
    return world_from_toml({k: v for k, v in w.items() if k not in ("explore", "sensors")}, source=str(p))


def _fleet_config(tmp_path, section, line):
    text = (ROOT / "deploy/fleet-sim-map.toml").read_text()
    text = text.replace('scenario = "scenarios/', f'scenario = "{ROOT}/deploy/scenarios/')
    p = tmp_path / "fleet.toml"
    p.write_text(_with_key(text, section, line))
    return p


def _load_config(p):
    from gcs.io.config import load_config

    return load_config(p)


def _rules(tmp_path, section, line):
    p = tmp_path / "r.toml"
    p.write_text(_with_key((ROOT / "gcs/control/rules/leader.toml").read_text(), section, line))
    return p


def _load_rules(p):
    from gcs.control.fuzzy import load_rulebase

    return load_rulebase(p)


def _gains(tmp_path, section, line):
    p = tmp_path / "g.toml"
    p.write_text(_with_key(_gains_text(), section, line))
    return p


def _load_gains(p):
    from gcs.control.gains import load_gains

    return load_gains(p)


LOADERS = [
    ("scenario", lambda t: _scenario(t, "scenario", "nmae = 'x'"), _load_scenario, "scenario.nmae", "ScenarioError"),
    ("scenario path", lambda t: _scenario(t, "path", "radius = 3.0"), _load_scenario, "path.radius",
     "ScenarioError"),
    ("scenario vehicle", lambda t: _scenario(t, "vehicle", "wheel_base = 3.0"), _load_scenario,
     "vehicle.wheel_base", "ScenarioError"),
    ("scenario followers", lambda t: _scenario(t, "[followers]", "colour = 'red'"), _load_scenario,
     "followers[0].colour", "ScenarioError"),
    ("world", lambda t: _scenario(t, "world", "sise = 3.0", "map_small.toml"), _load_world, "world.sise",
     "WorldConfigError"),
    ("world rocks", lambda t: _scenario(t, "[world.rocks]", "colour = 'red'", "map_small.toml"), _load_world,
     "world.rocks[0].colour", "WorldConfigError"),
    ("world random", lambda t: _scenario(t, "world.random", "mines = 3", "explore_300.toml"), _load_world,
     "world.random.mines", "WorldConfigError"),
    ("explore", lambda t: _scenario(t, "world.explore", "lookahed_m = 3.0", "explore_300.toml"), _load_explore,
     "world.explore.lookahed_m", "ScenarioError"),
    ("explore sensors", lambda t: _scenario(t, "world.sensors", "fan_bemas = 3", "explore_300.toml"),
     _load_explore, "world.sensors.fan_bemas", "ScenarioError"),
    ("run fleet", lambda t: _fleet_config(t, "fleet", "tick_rate = 5.0"), _load_config, "fleet.tick_rate",
     "ConfigError"),
    ("run frame", lambda t: _fleet_config(t, "frame", "home_lat = 5.0"), _load_config, "frame.home_lat",
     "ConfigError"),
    ("run zenoh", lambda t: _fleet_config(t, "zenoh", "modee = 'peer'"), _load_config, "zenoh.modee",
     "ConfigError"),
    ("run map", lambda t: _fleet_config(t, "map", "cell_sise = 2.0"), _load_config, "map.cell_sise",
     "ConfigError"),
    ("run rovers", lambda t: _fleet_config(t, "[rovers]", "sysidd = 1"), _load_config, "rovers[0].sysidd",
     "ConfigError"),
    ("rules", lambda t: _rules(t, "universe", "pionts = 3"), _load_rules, "universe.pionts", "RuleFileError"),
    ("rules rows", lambda t: _rules(t, "rules", "row = []"), _load_rules, "rules.row", "RuleFileError"),
    ("gains", lambda t: _gains(t, "gains", "K_x = 0.1"), _load_gains, "gains.K_x", "GainsError"),
]


@pytest.mark.parametrize("name, write, load, key, error", LOADERS, ids=[x[0] for x in LOADERS])
def test_every_loader_rejects_an_unknown_key_naming_key_and_file(tmp_path, name, write, load, key, error):
    p = write(tmp_path)
    with pytest.raises(UserError) as e:
        load(p)
    assert type(e.value).__name__ == error and isinstance(e.value, InvalidConfigError)
    assert str(e.value).startswith(f"{p}: unknown key '{key}' (known: ")


@pytest.mark.parametrize("loader", [_load_scenario, _load_config, _load_rules, _load_gains])
def test_every_file_loader_names_file_and_line_of_bad_toml(tmp_path, loader):
    p = tmp_path / "bad.toml"
    p.write_text("[a]\nb = 1\nc == 2\n")
    with pytest.raises(InvalidConfigError) as e:
        loader(p)
    assert str(e.value).startswith(f"{p}: not valid TOML") and "line 3" in str(e.value)


def test_cli_turns_a_user_error_into_one_line_and_exit_2(tmp_path, capsys):
    from gcs.cli import main

    p = _scenario(tmp_path, "scenario", "nmae = 'x'")
    assert main(["simulate", "--scenario", str(p), "--out", str(tmp_path / "o"), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"gcs simulate: error: {p}: unknown key 'scenario.nmae'") and err.count("\n") == 1
