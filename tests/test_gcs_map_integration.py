"""Integration: the map inside `gcs run` ([map]), real processes over a Zenoh router.

A router, one sim process with three sensor-carrying rovers (--world: a mine and a
rock on the leader's path), `gcs run` with [map] at a time factor. A subscriber in
this process (gcs.io.mapzenoh.MapSubscriber, built from the documented MAPWIRE
format) reconstructs the map and finds the mine and rock cells; fleet status carries
the map counters. Then `gcs run` is SIGKILLed and restarted: the map it serves
(read by a separate `gcs map watch --once` process) holds every cell this
subscriber had received before the kill. Every wait has a deadline; every process
is ended in finally. Run alone: ``pytest -m integration tests/test_gcs_map_integration.py``.
"""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from fleetbase.ports import free_port
from tests.helpers import INSECURE, INSECURE_TOML, Processes, secure_args, secure_toml, wait_for

from gcs.commands.demo import GAINS, GCS, HOME, stop_process
from protocols import keys

ROOT = Path(__file__).resolve().parents[1]
SCEN = ROOT / "deploy/scenarios/map_small.toml"
FACTOR = 5.0
MINE = (22.0, 30.0)
ROCK = (36.0, 30.0, 2.0)
pytestmark = pytest.mark.integration




def cells_near(layer, x, y, r):
    rows, cols = np.nonzero(layer)
    return np.hypot(cols + 0.5 - x, rows + 0.5 - y) <= r


def test_map_inside_gcs_run_published_and_survives_sigkill(tmp_path):
    from gcs.io.mapzenoh import MapSubscriber

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    state = tmp_path / "map_state.npz"
    cfg = tmp_path / "fleet.toml"
    rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://tm/{i + 1}"\n'
                     for i, n in enumerate(("leader", "right", "left")))
    cfg.write_text(f'[fleet]\nname = "tm"\nscenario = "{SCEN}"\ngains = "{GAINS}"\ntime_factor = {FACTOR}\n'
                   f'duration_s = 200.0\n[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                   f'[zenoh]\nmode = "client"\nconnect = ["{ep}"]\n{INSECURE_TOML}'
                   f'[map]\nstate = "{state}"\nsave_every_s = 0.2\n{rovers}')
    with ExitStack() as stack:
        procs = Processes(stack, tmp_path, ROOT)
        start = procs.start
        logs = procs.log

        procs.router(ep)
        start("sim", [sys.executable, "-m", "sim.rover", "--fleet", "tm", "--sysid", "1", "--sysid", "2", "--sysid", "3",
                      "--start=8,30,0", "--start=3,24,0", "--start=3,36,0", "--world", str(SCEN),
                      "--time-factor", str(FACTOR), "--rate-hz", str(round(10 * FACTOR)),
                      "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level", "WARNING",
                      "--zenoh-mode", "client", "--zenoh-connect", ep, *INSECURE])
        gcs = start("gcs", [*GCS, "run", "--config", str(cfg)])
        sub = MapSubscriber("tm", connect=[ep])
        stack.callback(sub.close)
        status_q: queue.SimpleQueue = queue.SimpleQueue()
        st_sub = sub.session.declare_subscriber(keys.status("tm"), lambda s: status_q.put(s.payload.to_bytes()))
        stack.callback(st_sub.undeclare)

        def found():
            assert gcs.poll() is None, logs("gcs")
            sub.poll(0.05)
            if sub.rock is None:
                return False
            return cells_near(sub.mine, *MINE, 1.5).any() and cells_near(sub.rock, *ROCK[:2], ROCK[2] + 1.5).any()

        wait_for(found, 25, "the mine and rock cells in the reconstructed map")
        # every rock cell is at the rock (noise-free fan), the only mine cell at the mine
        assert cells_near(sub.rock, *ROCK[:2], ROCK[2] + 1.5).all()
        assert cells_near(sub.mine, *MINE, 1.5).all()
        assert sub.swept.sum() > 0

        def map_status():
            while True:
                try:
                    st = keys.check_status_schema(status_q.get_nowait())
                except queue.Empty:
                    return None
                if st.get("map", {}).get("mine_cells", 0) > 0:
                    return st["map"]
        ms = wait_for(map_status, 10, "fleet status with map counters")
        assert {"seq", "rejected", "ignored", "deltas_published", "saves"} <= set(ms)
        assert isinstance(ms["rejected"], dict) and ms["deltas_published"] > 0

        # SIGKILL: nothing published may be lost
        sub.poll(0.2)
        gcs.send_signal(signal.SIGKILL)
        gcs.wait(10)
        while sub.poll(0.2):  # drain what was already on its way
            pass
        seen = (sub.rock.copy(), sub.mine.copy(), sub.swept.copy(), sub.seq)
        assert seen[3] > 0

        gcs2 = start("gcs2", [*GCS, "run", "--config", str(cfg)])
        dump = tmp_path / "watch.npz"

        def watched():
            assert gcs2.poll() is None, logs("gcs2")
            r = subprocess.run([*GCS, "map", "watch", "--fleet", "tm", "--connect", ep, *INSECURE, "--once", "--dump", str(dump)],
                               cwd=ROOT, capture_output=True, text=True, timeout=30)
            return r.returncode == 0 and dump.exists()
        wait_for(watched, 30, "`gcs map watch --once` to get the restarted GCS's snapshot")
        with np.load(dump) as z:
            rock, mine, swept, seq = z["rock"], z["mine"], z["swept"], int(z["seq"])
        assert "map: reloaded" in logs("gcs2")
        assert seq >= seen[3]
        for name, before, after in (("rock", seen[0], rock), ("mine", seen[1], mine), ("swept", seen[2], swept)):
            lost = int((before.astype(bool) & ~after.astype(bool)).sum())
            assert lost == 0, f"{lost} published {name} cells missing after SIGKILL + restart"
        stop_process(gcs2)
        assert gcs2.returncode == 0, logs("gcs2")


def test_avoid_keeps_the_leader_off_the_mapped_rock(tmp_path, fleet_secrets):
    """[map] avoid = true: the leader, driving straight at the rock, is pushed around it once the rock is in
    the map (without avoid it drives through: its path is y = 30, the rock's centre line). Secure setup:
    router with TLS + auth + ACL, sim with the ``sim`` credential, gcs run ``gcs``, this test ``watcher``."""
    from fleetbase.zenoh_security import load_role
    from fleetbase.zenoh_session import open_zenoh

    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    cfg = tmp_path / "fleet.toml"
    rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://ta/{i + 1}"\n'
                     for i, n in enumerate(("leader", "right", "left")))
    cfg.write_text(f'[fleet]\nname = "ta"\nscenario = "{SCEN}"\ngains = "{GAINS}"\ntime_factor = {FACTOR}\n'
                   f'duration_s = 200.0\nstatus_rate_hz = 20.0\n'
                   f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                   f'[zenoh]\nmode = "client"\nconnect = ["{ep}"]\n{secure_toml(fleet_secrets)}'
                   f'[map]\npublish = false\navoid = true\navoid_rebuild_s = 0.1\n{rovers}')
    with ExitStack() as stack:
        procs = Processes(stack, tmp_path, ROOT)
        start = procs.start

        procs.router(ep, fleet_secrets)
        start("sim", [sys.executable, "-m", "sim.rover", "--fleet", "ta", "--sysid", "1", "--sysid", "2", "--sysid", "3",
                      "--start=8,30,0", "--start=3,24,0", "--start=3,36,0", "--world", str(SCEN),
                      "--time-factor", str(FACTOR), "--rate-hz", str(round(10 * FACTOR)),
                      "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level", "WARNING",
                      "--zenoh-mode", "client", "--zenoh-connect", ep, *secure_args(fleet_secrets, "sim")])
        gcs = start("gcs", [*GCS, "run", "--config", str(cfg)])
        session = open_zenoh("client", [ep], (), 10.0, security=load_role(fleet_secrets, "watcher"))
        stack.callback(session.close)
        q: queue.SimpleQueue = queue.SimpleQueue()
        sub = session.declare_subscriber(keys.status("ta"), lambda s: q.put(s.payload.to_bytes()))
        stack.callback(sub.undeclare)
        track = []
        last = {}

        def past_the_rock():
            assert gcs.poll() is None, (tmp_path / "gcs.log").read_text()
            while True:
                try:
                    st = keys.check_status_schema(q.get_nowait())
                except queue.Empty:
                    break
                pose = st["rovers"][0]["pose"]
                if pose is not None and st["mission"]["started"]:
                    track.append((pose["x"], pose["y"]))
                last.update(st.get("map", {}))
            return track and track[-1][0] > ROCK[0] + 6.0
        wait_for(past_the_rock, 30, "the leader past the rock")
        xy = np.array(track)
        clearance = np.hypot(xy[:, 0] - ROCK[0], xy[:, 1] - ROCK[1]) - ROCK[2]
        assert last["rock_cells"] > 0 and last["avoid_field_builds"] > 1
        assert clearance.min() > 0, f"leader inside the rock: min clearance {clearance.min():.2f}"
        print(f"min leader clearance to the rock {clearance.min():.2f} units over {len(xy)} status samples")
