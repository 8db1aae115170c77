"""The web station without a network: StationView's frames (compact, only what changed, restarts),
the map rebuilt from a snapshot and deltas, the formation part of status, and the shell's guards
(commands the page may send, --listen)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gcs.web.view import StationView, rle, unrle
from protocols import mapwire as mw


def status(time_s, xs, phase="ACTIVE", names=("leader", "right", "left"), alarms=()):
    return {"time_s": time_s, "mission": {"started": True, "t_s": time_s, "duration_s": 100.0}, "alarms": list(alarms),
            "rovers": [{"name": n, "sysid": i + 1, "phase": phase, "link": "up", "mode_name": "GUIDED", "armed": True,
                        "pose": {"x": x, "y": 0.0, "theta_deg": 0.0, "v": 1.0}, "pose_age_s": 0.1,
                        "drops": {"dropped": 0}} for i, (n, x) in enumerate(zip(names, xs))],
            "formation": {"leader": 0, "order": [0, 1, 2], "offsets": [[0, -5, -5], [0, -6, 6]],
                          "error": [None, 0.5, 0.25], "path": [[0, 10], [0, 0]]}}


def test_rle_round_trip():
    a = np.array([0, 0, 4, 4, 4, 6, 0, 0, 0, 2], dtype=np.uint8)
    assert rle(a) == [0, 2, 4, 3, 6, 1, 0, 3, 2, 1]
    assert np.array_equal(unrle(rle(a)), a)
    assert rle(np.zeros(0)) == []


def test_frames_send_only_what_changed():
    v = StationView("f")
    v.on_status(status(1.0, [0, 1, 2]), 10.0)
    full = v.full(10.0)
    assert full["names"] == ["leader", "right", "left"] and full["rows"][0][0] == "ACTIVE"
    f1 = v.frame(10.0)
    assert f1["x"] == [0, 1, 2] and set(f1["rows"]) == {0, 1, 2} and f1["ferr"] == [None, 0.5, 0.25]
    assert "path" in f1 and "formation" in f1
    assert v.frame(10.1) is None  # nothing new, heartbeat not due
    assert v.frame(11.2) == {"t": "u", "age": 1.2, "restarts": 0}  # the heartbeat: only the status age
    v.on_status(status(1.2, [0.5, 1.5, 2.5]), 11.3)
    f2 = v.frame(11.3)
    assert f2["x"] == [0.5, 1.5, 2.5] and "rows" not in f2 and "path" not in f2 and "formation" not in f2
    st = status(1.4, [1, 2, 3])
    st["rovers"][2]["phase"] = "HELD"
    st["rovers"][2]["reason"] = "held by the operator"
    v.on_status(st, 11.5)
    assert v.frame(11.5)["rows"] == {2: ("HELD (held by the operator)", "up", "GUIDED", True, 0, "")}


def test_alarmed_rover_row_is_marked():
    v = StationView("f")
    v.on_status(status(1.0, [0, 1, 2], alarms=[{"rover": "right", "cause": "stale pose", "since_s": 0.5}]), 1.0)
    rows = v.frame(1.0)["rows"]
    assert rows[1][-1] == "alarm" and rows[0][-1] == ""


def test_restart_is_a_full_frame_and_asks_for_the_map():
    v = StationView("f")
    v.on_status(status(50.0, [0, 1, 2]), 1.0)
    v.frame(1.0)
    v.want_snapshot = False
    v.on_status(status(0.5, [0, 1, 2]), 2.0)  # the clock went back: a new gcs run
    f = v.frame(2.0)
    assert f["t"] == "full" and f["restart"] and f["restarts"] == 1 and v.want_snapshot


def test_map_from_snapshot_and_deltas_with_gap():
    v = StationView("f")
    z = np.zeros((4, 5), dtype=np.uint8)
    rock = z.copy()
    rock[0, 1] = 1
    snap = mw.decode_snapshot(mw.encode_snapshot(3, 1.0, 0.0, 0.0, rock, z, z))
    assert v.on_map(mw.decode_delta(mw.encode_delta(1, (4, 5), [0], [0], [4]))) == "gap"  # no map yet
    assert v.on_map(snap) == "ok"
    m = v.frame(0.0)["map"]
    assert (m["rows"], m["cols"], m["seq"]) == (4, 5, 3) and unrle(m["rle"])[1] == mw.BIT_ROCK
    assert v.on_map(mw.decode_delta(mw.encode_delta(4, (4, 5), [2], [3], [mw.BIT_MINE]))) == "ok"
    assert v.on_map(mw.decode_delta(mw.encode_delta(4, (4, 5), [2], [4], [mw.BIT_MINE]))) == "ok"  # old: ignored
    assert v.frame(0.1)["cells"] == [[13], [mw.BIT_MINE]]
    assert v.on_map(mw.decode_delta(mw.encode_delta(6, (4, 5), [1], [1], [1]))) == "gap"
    assert v.cells[13] == mw.BIT_MINE and v.cells[14] == 0


def test_frame_for_1000_rovers_is_compact():
    names = [f"r{i}" for i in range(1000)]
    v = StationView("big")
    st = status(1.0, list(np.arange(1000.0)), names=names)
    st["formation"]["error"] = [None] + [0.123] * 999
    v.on_status(st, 0.0)
    v.frame(0.0)
    st2 = status(1.2, list(np.arange(1000.0) + 0.25), names=names)
    st2["formation"]["error"] = [None] + [0.125] * 999
    v.on_status(st2, 0.2)
    n = len(json.dumps(v.frame(0.2), separators=(",", ":")))
    full_status = len(json.dumps(st2))
    assert n < full_status / 4, (n, full_status)


def test_formation_status_slots_and_errors():
    from types import SimpleNamespace

    from gcs.control.path import LinePath
    from gcs.fleet.formation_status import formation_status

    f = SimpleNamespace(offsets_x=np.array([0.0, -5.0, -5.0]), offsets_y=np.array([0.0, -6.0, 6.0]))
    mission = SimpleNamespace(kind="formation", controller=SimpleNamespace(formation=f), roles=None,
                              path=LinePath(0.0, 30.0, 0.0), v_d=2.0)
    fleet = SimpleNamespace(mission=mission, n=3, have_pose=np.array([True, True, False]),
                            x=np.array([10.0, 5.0, 0.0]), y=np.array([30.0, 25.0, 0.0]), th=np.zeros(3))
    st = formation_status(fleet)
    assert st["leader"] == 0 and st["order"] == [0, 1, 2]
    assert st["error"] == [None, 1.0, None]  # right's slot is (5, 24); left has no pose
    assert len(st["path"][0]) == 49 and set(st["path"][1]) == {30.0}
    mission.kind = "explore"
    assert formation_status(fleet) is None


def test_the_page_sends_only_operator_commands():
    from gcs.io.web import command_payload

    assert json.loads(command_payload({"cmd": "hold", "rover": 2})) == {"v": 1, "cmd": "hold", "rover": 2}
    assert json.loads(command_payload({"v": 7, "cmd": "pause"})) == {"v": 1, "cmd": "pause"}
    for bad in ({"cmd": "leader-loss", "policy": "hold"}, {"rover": 1}, "pause", {"cmd": "speed", "x": "a" * 5000}):
        with pytest.raises(ValueError):
            command_payload(bad)


def test_listen_is_loopback_unless_allowed():
    from gcs.commands.web import parse_listen
    from gcs.errors import UsageError

    assert parse_listen("127.0.0.1:8080", False) == ("127.0.0.1", 8080)
    assert parse_listen("[::1]:8081", False) == ("::1", 8081)
    with pytest.raises(UsageError, match="--allow-remote"):
        parse_listen("0.0.0.0:8080", False)
    assert parse_listen("192.168.1.10:8080", True) == ("192.168.1.10", 8080)
    with pytest.raises(UsageError, match="HOST:PORT"):
        parse_listen("8080", False)


def test_static_files_are_package_data():
    from gcs.io.web import static_files

    files = static_files()
    assert {"index.html", "app.js", "style.css"} <= set(files)
    html = files["index.html"][0].decode()
    assert "http://" not in html and "https://" not in html  # no CDN: every asset from this server


def test_a_read_only_station_refuses_commands_itself():
    import asyncio

    from gcs.io.web import WebStation

    class NoSession:
        def get(self, *a, **k):
            raise AssertionError("a read-only station must not query the command key")

    st = WebStation(NoSession(), StationView("f", read_only=True, role="watcher"), host="127.0.0.1", port=1,
                    role="watcher")
    reply = asyncio.run(st.command({"cmd": "pause"}))
    assert not reply["ok"] and "read-only" in reply["reason"] and "watcher" in reply["reason"]
