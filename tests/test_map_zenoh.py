"""Integration: `gcs explore` publishes the map on Zenoh; `gcs map watch` processes reconstruct T exactly;
a late joiner gets the snapshot first; SIGKILL of the GCS loses no published cell."""

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fleetbase.ports import free_port
from tests.helpers import INSECURE, INSECURE_TOML, wait_for

from gcs.mapping.store import load_map

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-m", "gcs.cli"]

SCEN = """
[scenario]
name = "zmap"
duration_s = 60.0
dt_s = 0.1
v_d = 2.0
seed = 3
[path]
kind = "line"
[vehicle]
wheelbase = 0.5
max_steer_deg = 45.0
max_speed = 4.0
max_turn_rate = 1.5
[leader]
start = [8.0, 12.0, 0.0]
[[followers]]
offset = [-5.0, -6.0]
start = [3.0, 6.0, 0.0]
[[followers]]
offset = [-5.0, 6.0]
start = [3.0, 18.0, 0.0]
[world]
size = 60.0
[world.random]
seed = 5
rock_density_per_km2 = 1500.0
rock_radius = [1.5, 3.0]
mine_count = 8
start_center = [6.0, 12.0]
start_radius = 9.0
[world.explore]
area = [0.0, 0.0, 60.0, 60.0]
max_time_s = 60.0
"""




def read_dump(p: Path):
    try:
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError):
        return None


def start(args, **kw):
    return subprocess.Popen(GCS + args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def stop(p):
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.mark.integration
def test_watchers_reconstruct_T_and_late_joiner_gets_snapshot(tmp_path):
    sc = tmp_path / "s.toml"
    sc.write_text(SCEN)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "out"
    gcs = start(["explore", "--scenario", str(sc), "--out", str(out), "--fleet", "zt", "--listen", ep, *INSECURE,
                 "--time-factor", "20", "--hold", "--no-figures"])
    procs = [gcs]
    try:
        early = tmp_path / "early.npz"
        procs.append(start(["map", "watch", "--fleet", "zt", "--connect", ep, *INSECURE, "--dump", str(early), "--no-term",
                            "--refresh-s", "0.1"]))
        wait_for(lambda: gcs.stdout.readline().startswith("holding") or gcs.poll() is not None, 120, "mission end")
        assert gcs.poll() is None, gcs.stderr.read()
        final = np.load(out / "map.npy")
        state = load_map(out / "map_state.npz")
        assert np.array_equal(final, state.T) and final.sum() > 0
        d = wait_for(lambda: (lambda x: x if x is not None and int(x["seq"]) == state.seq else None)(
            read_dump(early)), 30, "early watcher at the final seq")
        assert np.array_equal((d["rock"] | d["mine"]), final)
        assert np.array_equal(d["swept"], state.swept)
        late = tmp_path / "late.npz"
        w2 = start(["map", "watch", "--fleet", "zt", "--connect", ep, *INSECURE, "--dump", str(late), "--once"])
        procs.append(w2)
        assert w2.wait(30) == 0, w2.stderr.read()
        assert "fleet zt seq" in w2.stdout.read()
        d2 = read_dump(late)
        assert int(d2["seq"]) == state.seq and np.array_equal(d2["rock"] | d2["mine"], final)
        assert '"first": "snapshot"' in str(d2["stats"])
    finally:
        for p in procs:
            stop(p)


@pytest.mark.integration
def test_sigkill_loses_no_published_cell_and_restart_reloads(tmp_path):
    import zenoh

    from gcs.io.mapzenoh import zenoh_config
    from protocols import keys
    from protocols import mapwire as mw

    sc = tmp_path / "s.toml"
    sc.write_text(SCEN)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "out"
    gcs = start(["explore", "--scenario", str(sc), "--out", str(out), "--fleet", "zk", "--listen", ep, *INSECURE,
                 "--time-factor", "10", "--no-figures", "--save-every-s", "0.2"])
    seen = []
    s = None
    try:
        s = wait_for(lambda: _try_open(zenoh, zenoh_config([ep])), 30, "zenoh session")
        sub = s.declare_subscriber(keys.map_key("zk"), lambda smp: seen.append(smp.payload.to_bytes()))
        wait_for(lambda: len(seen) >= 20 or gcs.poll() is not None, 60, "20 deltas")
        gcs.send_signal(signal.SIGKILL)
        gcs.wait(10)
        got = list(seen)
        sub.undeclare()
    finally:
        if s is not None:
            s.close()
        stop(gcs)
    assert len(got) >= 20
    m = load_map(out / "map_state.npz")
    for data in got:
        d = mw.decode_delta(data)
        v = (m.rock[d.rows, d.cols] | (m.mine[d.rows, d.cols] << 1) | (m.swept[d.rows, d.cols] << 2))
        assert np.all((v & d.values) == d.values), f"delta seq {d.seq} not in the saved map"
        assert d.seq <= m.seq
    # restart: the saved map is reloaded and only grows
    r = subprocess.run(GCS + ["explore", "--scenario", str(sc), "--out", str(out), "--max-time-s", "3",
                              "--no-figures"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m2 = load_map(out / "map_state.npz")
    assert m2.seq >= m.seq and np.all(m2.T >= m.T) and np.all(m2.swept >= m.swept)


def _try_open(zenoh, cfg):
    try:
        return zenoh.open(cfg)
    except Exception:
        return None


def test_bad_scenario_exits_2(tmp_path):
    bad = tmp_path / "b.toml"
    bad.write_text(SCEN.replace("max_time_s = 60.0", "max_time_s = 60.0\nbogus = 1"))
    r = subprocess.run(GCS + ["explore", "--scenario", str(bad), "--out", str(tmp_path / "o")], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "bogus" in r.stderr and len(r.stderr.strip().splitlines()) == 1
