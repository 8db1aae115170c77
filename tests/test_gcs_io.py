"""gcs.io without a network: the fleet config, the tlog, CLI exit codes (connection
URLs: tests/test_fleetbase_urls.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from fleetbase.urls import ZenohUrl
from gcs.io.config import ConfigError, config_from_dict
from gcs.io.tlog import FrameSplitter, TlogWriter, read_tlog
from protocols.codec import Heartbeat, MavCodec

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))"]


def base_config():
    return {
        "fleet": {"name": "f", "scenario": "s.toml"},
        "zenoh": {"mode": "peer", "connect": ["tcp/127.0.0.1:7447"]},
        "rovers": [{"role": "leader", "url": "zenoh://f/1"}, {"role": "right", "url": "udp://1.2.3.4:5", "sysid": 2}],
    }


def test_config_ok():
    cfg = config_from_dict(base_config(), Path("/x/fleet.toml"))
    assert cfg.scenario == Path("/x/s.toml") and [r.sysid for r in cfg.rovers] == [1, 2]
    assert cfg.tick_rate_hz == 10.0 and cfg.lost_timeout_s == 3.0


@pytest.mark.parametrize("edit, message", [
    (lambda c: c["fleet"].update(tick_rate=5), "unknown key 'fleet.tick_rate'"),
    (lambda c: c.update(extra={}), "unknown key 'extra'"),
    (lambda c: c["rovers"][0].update(colour="red"), "unknown key 'rovers[0].colour'"),
    (lambda c: c["rovers"][1].pop("sysid"), "missing key 'rovers[1].sysid'"),
    (lambda c: c["rovers"][1].update(url="ftp://x"), "key 'rovers[1].url'"),
    (lambda c: c["rovers"].append({"role": "x", "url": "zenoh://g/3", "sysid": 4}), "contradicts url"),
    (lambda c: c.update(rover_range=[{"fleet": "g", "count": 256, "role_prefix": "f"}]), "split the rovers"),
    (lambda c: c.update(rover_range=[{"fleet": "g", "count": 2}]), "missing key 'rover_range[0].role_prefix'"),
    (lambda c: c.update(rover_range=[{"fleet": "g", "count": 0, "role_prefix": "f"}]), "must be >= 1"),
    (lambda c: c.update(rover_range=[{"fleet": "g", "count": 1, "role_prefix": "f", "size": 3}]),
     "unknown key 'rover_range[0].size'"),
    (lambda c: c.update(rover_range=[{"fleet": "f", "count": 1, "role_prefix": "f", "first_sysid": 2}]),
     "share a sysid"),
    (lambda c: c["rovers"][1].update(sysid=1), "share a sysid"),
    (lambda c: c["fleet"].update(tick_rate_hz=0), "key 'fleet.tick_rate_hz' must be > 0, got 0"),
    (lambda c: c["fleet"].update(name="a b"), "key 'fleet.name': invalid fleet name 'a b'"),
    (lambda c: c["zenoh"].update(connect=["localhost"]), "key 'zenoh.connect': Zenoh endpoint 'localhost'"),
    (lambda c: c["rovers"][0].update(sysid="1"), "key 'rovers[0].sysid' must be an integer, got '1'"),
    (lambda c: c.pop("zenoh"), "need a [zenoh] section"),
    (lambda c: c["zenoh"].update(mode="router"), 'key \'zenoh.mode\' must be one of "peer", "client", got \'router\''),
])
def test_config_errors_name_key_and_file(edit, message):
    c = base_config()
    edit(c)
    with pytest.raises(ConfigError) as e:
        config_from_dict(c, Path("/x/fleet.toml"))
    assert message in str(e.value) and "/x/fleet.toml" in str(e.value)


def test_rover_range_and_other_zenoh_fleets_are_sysid_spaces_of_their_own():
    c = base_config()
    c["rover_range"] = [{"fleet": "b0", "count": 255, "role_prefix": "f", "first_index": 1},
                        {"fleet": "b1", "first_sysid": 1, "count": 3, "role_prefix": "f", "first_index": 256}]
    c["rovers"].append({"role": "g1", "url": "zenoh://g/1"})  # another fleet: sysid 1 again is fine
    cfg = config_from_dict(c, Path("/x/fleet.toml"))
    assert len(cfg.rovers) == 2 + 1 + 255 + 3
    by_role = {r.role: r for r in cfg.rovers}
    assert by_role["f1"].url == ZenohUrl("b0", 1) and by_role["f255"].sysid == 255 and by_role["f1"].network == "b0"
    assert by_role["f256"].url == ZenohUrl("b1", 1) and by_role["f258"].url == ZenohUrl("b1", 3)
    # the config's own fleet and direct links share the default space
    assert by_role["leader"].network == "" and by_role["right"].network == "" and by_role["g1"].network == "g"


def test_deploy_configs_load():
    from gcs.io.config import load_config

    for name in ("fleet-sim.toml", "fleet-ardupilot.toml"):
        cfg = load_config(ROOT / "deploy" / name)
        assert cfg.scenario.exists() and len(cfg.rovers) == 3


def test_gcs_run_bad_config_exits_2(tmp_path):
    bad = tmp_path / "fleet.toml"
    bad.write_text('[fleet]\nname = "f"\nscenario = "s.toml"\nspeed = 3\n')
    r = subprocess.run([*GCS, "run", "--config", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown key 'fleet.speed'" in r.stderr and str(bad) in r.stderr
    r = subprocess.run([*GCS, "bridge", "--mavlink", "udp:nohost", "--fleet", "f",
                        "--sysid", "1"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "'udp:nohost'" in r.stderr


def test_splitter_and_tlog_roundtrip(tmp_path):
    rover = MavCodec(system_id=3, component_id=1)
    frames = [rover.rover_heartbeat(mode=4, armed=False), rover.statustext(severity=6, text="hi"),
              rover.attitude(time_boot_ms=1, roll_rad=0, pitch_rad=0, yaw_rad=1, roll_rate_rad_s=0,
                             pitch_rate_rad_s=0, yaw_rate_rad_s=0)]
    blob = b"".join(frames)
    assert FrameSplitter().split(b"\x00junk" + blob) == frames
    s = FrameSplitter(stream=True)
    got = s.split(blob[:7]) + s.split(blob[7:30]) + s.split(blob[30:])
    assert got == frames
    w = TlogWriter(tmp_path / "a.tlog")
    w.write(frames, 1700000000.5)
    w.close()
    recs = read_tlog(tmp_path / "a.tlog")
    assert [f for _, f in recs] == frames and recs[0][0] == 1700000000500000
    gcs = MavCodec(system_id=255, component_id=190, datagrams=True)
    assert isinstance(gcs.feed(recs[0][1])[0], Heartbeat)
