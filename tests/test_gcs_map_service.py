"""The [map] section of the fleet config, LiveMap (pure) and MapService (save before publish, reload)
without a network. (Sensor reports reach the map through the station, and avoidance is a stage of the
tick: tests/test_station.py.)"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from gcs.io.config import ConfigError, MapSettings, config_from_dict, load_config
from gcs.mapping import GridSpec, OccupancyMap
from gcs.mapping.live import R_FOREIGN_SYSID, LiveMap
from gcs.mapping.mavlink_adapter import R_NO_POSE, Pose
from gcs.mapping.store import load_map
from protocols import mapwire as mw
from protocols.codec import GlobalPosition, MineDetectorScan

ROOT = Path(__file__).resolve().parents[1]
BASE = {
    "fleet": {"name": "f", "scenario": str(ROOT / "deploy/scenarios/map_small.toml")},
    "zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:7447"]},
    "rovers": [{"role": "leader", "url": "zenoh://f/1"}, {"role": "right", "url": "zenoh://f/2"},
               {"role": "left", "url": "zenoh://f/3"}],
}


def cfg_with(map_tbl, drop_zenoh=False):
    d = dict(BASE, map=map_tbl)
    if drop_zenoh:
        d = {k: v for k, v in d.items() if k != "zenoh"}
        d["rovers"] = [{"role": r["role"], "url": f"udpin:127.0.0.1:{14550 + i}", "sysid": i + 1}
                       for i, r in enumerate(BASE["rovers"])]
    return config_from_dict(d, Path("/cfg/fleet.toml"))


def test_no_map_section_means_no_map():
    assert config_from_dict(dict(BASE), Path("/cfg/fleet.toml")).map is None
    assert load_config(ROOT / "deploy/fleet-sim.toml").map is None


def test_map_section_values_and_defaults():
    m = cfg_with({"area_size": 100, "cell_size": 0.5, "origin_x": -50.0, "origin_y": -50, "state": "s/map.npz",
                  "save_every_s": 0.25, "publish": True, "hit_threshold": 3}).map
    assert m == MapSettings(area_size=100.0, cell_size=0.5, origin_x=-50.0, origin_y=-50.0,
                            state=Path("/cfg/s/map.npz"), save_every_s=0.25, publish=True, hit_threshold=3)
    assert cfg_with({}).map == MapSettings()
    assert load_config(ROOT / "deploy/fleet-sim-map.toml").map.state.name == "map_state.npz"


@pytest.mark.parametrize("tbl, words", [
    ({"bogus": 1}, ["'map.bogus'", "/cfg/fleet.toml"]),
    ({"cell_size": 0}, ["'map.cell_size' must be > 0, got 0"]),
    ({"cell_size": math.nan}, ["'map.cell_size'"]),
    ({"area_size": -1.0}, ["'map.area_size'"]),
    ({"save_every_s": "1"}, ["'map.save_every_s' must be a number, got '1'"]),
    ({"publish": 1}, ["'map.publish' must be a boolean, got 1"]),
    ({"hit_threshold": 0}, ["'map.hit_threshold' must be >= 1, got 0"]),
    ({"state": 3}, ["'map.state' must be a path (string), got 3"]),
    ({"fresh": True}, ["unknown key 'map.fresh'"]),
    ({"area_size": 1e9, "cell_size": 1.0}, ["[map]", "65536"]),
])
def test_map_section_errors_name_key_and_file(tbl, words):
    with pytest.raises(ConfigError) as e:
        cfg_with(tbl)
    for w in words + ["/cfg/fleet.toml"]:
        assert w in str(e.value)


def test_publish_needs_zenoh():
    with pytest.raises(ConfigError, match="map.publish"):
        cfg_with({}, drop_zenoh=True)
    assert cfg_with({"publish": False}, drop_zenoh=True).map.publish is False


def test_gcs_run_bad_map_key_exits_2(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text((ROOT / "deploy/fleet-sim-map.toml").read_text().replace('scenario = "scenarios/',
                 f'scenario = "{ROOT}/deploy/scenarios/').replace("\n[map]", "\n[map]\ncell_sise = 2.0"))
    r = subprocess.run([sys.executable, "-m", "gcs.cli", "run", "--config", str(p)], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "map.cell_sise" in r.stderr and str(p) in r.stderr


# ---------------------------------------------------------------- LiveMap (pure)

def scan(sysid, fwd=0.5, right=0.0, detected=True):
    return MineDetectorScan(sysid, 1, 0, 1.5, detected, fwd if detected else math.nan, right if detected else math.nan)


def test_livemap_queues_one_delta_per_change_and_counts_rejections():
    live = LiveMap(OccupancyMap(GridSpec(20.0)))
    assert live.apply(scan(1), 1, Pose(5.0, 5.0, 0.0)) > 0
    assert live.apply(scan(1), 1, Pose(5.0, 5.0, 0.0)) == 0        # nothing new: no delta
    assert live.apply(scan(2), 1, Pose(9.0, 9.0, 0.0)) == 0        # another sysid on rover 1's link
    assert live.apply(scan(1), 1, None) == 0                        # pose unknown
    assert live.apply(GlobalPosition.__new__(GlobalPosition), 1, None) == 0  # not a sensor event
    assert live.map.rejected[R_FOREIGN_SYSID] == 1 and live.map.rejected[R_NO_POSE] == 1
    (d,) = [mw.decode_delta(b) for b in live.take_pending()]
    assert d.seq == live.map.seq == 1 and live.pending == 0
    assert live.map.mine[5, 5] == 1 and (5, 5) in set(zip(d.rows.tolist(), d.cols.tolist()))
    st = live.status()
    assert st["mine_cells"] == 1 and st["rejected"] == {R_FOREIGN_SYSID: 1, R_NO_POSE: 1} and st["reports"] == 4


# ---------------------------------------------------------------- MapService (files, fake publisher)

class FakePub:
    """Checks at each publish that the delta's cells are already in the saved state."""

    def __init__(self, state: Path):
        self.state, self.published, self.deltas_published, self.snapshots_served = state, [], 0, 0
        self.queries = 0

    def publish_delta(self, data):
        m = load_map(self.state)
        d = mw.decode_delta(data)
        v = m.rock[d.rows, d.cols] | (m.mine[d.rows, d.cols] << 1) | (m.swept[d.rows, d.cols] << 2)
        assert np.all((v & d.values) == d.values) and d.seq <= m.seq, "published before saved"
        self.published.append(d)
        self.deltas_published += 1

    def has_queries(self):
        return self.queries > 0

    def serve_queries(self, snapshot_fn, timeout_s=0.0):
        s = mw.decode_snapshot(snapshot_fn())
        self.queries = 0
        self.snapshots_served += 1
        return s

    def publish_rovers(self, *a):
        pass

    def close(self):
        pass


def service(tmp_path, **map_kw):
    from gcs.io.mapservice import MapService

    cfg = cfg_with({"publish": False}, drop_zenoh=True)
    cfg = replace(cfg, map=replace(cfg.map, state=tmp_path / "map.npz", **map_kw))
    fleet = SimpleNamespace(slots=[SimpleNamespace(sysid=i + 1, name=n) for i, n in enumerate("abc")],
                            x=np.array([10.0, 20.0, 30.0]), y=np.array([30.0, 30.0, 30.0]), th=np.zeros(3),
                            have_pose=np.array([True, True, False]))
    return MapService(cfg, SimpleNamespace(world={"size": 60.0}, source="s"), fleet), cfg


def report(svc, slot, ev):
    """A sensor report of link ``slot`` into the map with that rover's pose, as the station does."""
    f = svc.fleet
    pose = Pose(float(f.x[slot]), float(f.y[slot]), float(f.th[slot])) if f.have_pose[slot] else None
    svc.live.apply(ev, f.slots[slot].sysid, pose)


def test_mapservice_saves_before_publishing_throttled_and_reloads(tmp_path):
    svc, cfg = service(tmp_path, save_every_s=1.0)
    assert svc.map.grid == GridSpec(60.0)          # area from the scenario's [world] size
    svc.pub = pub = FakePub(cfg.map.state)
    report(svc, 0, scan(1))
    report(svc, 2, scan(3))                        # slot 2 has no pose yet
    svc.poll(100.0, 0.0)                            # first batch: saved, then published
    assert len(pub.published) == 1
    report(svc, 1, scan(2, fwd=1.0))
    svc.poll(100.5, 0.0)                            # within the throttle: held back
    assert len(pub.published) == 1 and svc.live.pending == 1
    pub.queries = 1                                 # a snapshot query forces the save + publish first
    svc.poll(100.6, 0.0)
    assert len(pub.published) == 2 and pub.snapshots_served == 1
    report(svc, 0, scan(1, right=1.0))
    svc.close()                                     # the last batch too
    assert len(pub.published) == 3
    assert svc.status()["rejected"] == {R_NO_POSE: 1}
    seq, T = svc.map.seq, svc.map.T.copy()

    svc2, _ = service(tmp_path)
    assert svc2.map.seq == seq and np.array_equal(svc2.map.T, T)
    svc3, _ = service(tmp_path, fresh=True)
    assert svc3.map.seq == 0 and svc3.map.T.sum() == 0 and load_map(cfg.map.state).seq == 0


def test_mapservice_rejects_a_saved_map_of_another_grid(tmp_path):
    svc, _ = service(tmp_path)
    svc.close()
    with pytest.raises(ConfigError, match="does not match"):
        service(tmp_path, cell_size=2.0)
