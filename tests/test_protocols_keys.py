"""Zenoh key space: one module builds every key; names are validated."""

from __future__ import annotations

import json

import pytest

from protocols import keys


def test_key_strings():
    assert keys.mavlink_up("demo", 3) == "fleet/demo/rover/3/mavlink/up"
    assert keys.mavlink_down("demo", 3) == "fleet/demo/rover/3/mavlink/down"
    assert keys.alive("demo", 255) == "fleet/demo/rover/255/alive"
    assert keys.status("demo") == "fleet/demo/status"
    assert keys.map_key("demo") == "fleet/demo/map"
    assert keys.all_alive("a-b_1") == "fleet/a-b_1/rover/*/alive"
    assert keys.all_mavlink_up("x") == "fleet/x/rover/*/mavlink/up"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "a b", "a$b", "é", "x" * 65, None, 3])
def test_bad_fleet_names_rejected_naming_the_value(bad):
    with pytest.raises(ValueError, match="invalid fleet name"):
        keys.mavlink_up(bad, 1)


@pytest.mark.parametrize("bad", [0, 256, -1, 1.0, True, "1", None])
def test_bad_sysids_rejected(bad):
    with pytest.raises(ValueError, match=f"invalid sysid {bad!r}"):
        keys.alive("f", bad)


@pytest.mark.parametrize("text, ok", [("1", 1), ("255", 255), ("01", None), ("0", None), ("256", None), ("x", None)])
def test_parse_sysid(text, ok):
    if ok is None:
        with pytest.raises(ValueError, match="invalid sysid"):
            keys.parse_sysid(text)
    else:
        assert keys.parse_sysid(text) == ok


@pytest.mark.parametrize("fn, channel", [(keys.mavlink_up, "mavlink/up"), (keys.mavlink_down, "mavlink/down"),
                                         (keys.alive, "alive")])
def test_parse_rover_key_inverts_builders(fn, channel):
    assert keys.parse_rover_key(fn("f1", 42)) == keys.RoverKey("f1", 42, channel)


@pytest.mark.parametrize("bad", ["fleet/f/rover/1", "fleet/f/rover/1/mavlink/sideways", "other/f/rover/1/alive",
                                 "fleet/f/rover/01/alive", "fleet/f/x/1/alive"])
def test_parse_rover_key_rejects_foreign_keys(bad):
    with pytest.raises(ValueError, match="key"):
        keys.parse_rover_key(bad)


def test_status_payload_is_versioned():
    raw = keys.encode_status({"fleet": "f", "time_s": 1.0, "rovers": []})
    obj = json.loads(raw)
    assert obj["schema"] == "fleet-status/1"
    assert keys.check_status_schema(raw)["fleet"] == "f"
    with pytest.raises(ValueError, match="schema"):
        keys.check_status_schema(json.dumps({"schema": "fleet-status/9"}))  # /2: the compact one
    with pytest.raises(ValueError, match="JSON"):
        keys.check_status_schema(b"\xff")
    with pytest.raises(ValueError):
        keys.encode_status({"x": float("nan")})
