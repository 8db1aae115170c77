"""Fault injection against a real `gcs run` (issue 11: storage faults, fault isolation, HOLD first).

Real processes and real files: one Zenoh router and one sim process with three sensor-carrying
rovers are shared by the whole module; each test starts its own `gcs run` on them (the rovers are
brought up again each time, as after a GCS restart). This process watches from the rovers' side:
it subscribes to every rover's up key (their HEARTBEATs: the mode they are in) and down key (the
setpoints that reach them), and to fleet status.

Storage faults use a small tmpfs (``mount -t tmpfs -o size=...``) or a read-only bind mount; both
need root: without it those tests are skipped with the reason. ``pytest -m faults`` runs this
file and tests/test_faults_units.py alone; they also run in the normal suite.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from contextlib import ExitStack, contextmanager
from pathlib import Path

import numpy as np
import pytest

from fleetbase.ports import free_port
from gcs.commands.demo import GAINS, GCS, HOME, stop_process
from protocols import keys
from protocols import profile as P
from protocols.codec import Heartbeat, MavCodec, PositionTargetLocalNed
from tests.helpers import INSECURE, INSECURE_TOML, Processes, wait_for

ROOT = Path(__file__).resolve().parents[1]
FACTOR = 5.0
FLEET = "tfault"
NAMES = ("leader", "right", "left")
SYSIDS = (1, 2, 3)
CHILD = [sys.executable, "-m", "tests.fault_child"]  # `gcs` with GCS_TEST_FAULTS injected (tests/fault_child.py)
pytestmark = [pytest.mark.faults, pytest.mark.integration]

# A long straight line through a 400 x 400 world, 4-unit map cells: every run of a few seconds maps new
# cells (the rovers keep driving east from wherever the previous run left them).
SCENARIO = """
[scenario]
name = "faults"
duration_s = 600.0
dt_s = 0.1
v_d = 2.0
seed = 1
[path]
kind = "line"
start = [0.0, 200.0]
heading_deg = 0.0
ref_lead = 6.0
[vehicle]
wheelbase = 0.5
max_steer_deg = 45.0
max_speed = 4.0
max_turn_rate = 1.5
[leader]
name = "leader"
start = [8.0, 200.0, 0.0]
[[followers]]
name = "right"
offset = [-5.0, -6.0]
start = [3.0, 194.0, 0.0]
[[followers]]
name = "left"
offset = [-5.0, 6.0]
start = [3.0, 206.0, 0.0]
[world]
size = 400.0
mines = [[150.0, 200.0]]
"""


class RoverSide:
    """What reaches the rovers and what they report, from their own Zenoh keys."""

    def __init__(self, session) -> None:
        self.lock = threading.Lock()
        self.mode: dict[int, int] = {}
        self.mode_t: dict[int, float] = {}
        self.setpoints = dict.fromkeys(SYSIDS, 0)
        self.status: list[dict] = []
        self._up = {s: MavCodec(system_id=250, component_id=1, datagrams=True) for s in SYSIDS}
        self._down = {s: MavCodec(system_id=s, component_id=1, datagrams=True) for s in SYSIDS}
        self.subs = [session.declare_subscriber(keys.mavlink_up(FLEET, s), lambda x, _s=s: self._on_up(_s, x))
                     for s in SYSIDS]
        self.subs += [session.declare_subscriber(keys.mavlink_down(FLEET, s), lambda x, _s=s: self._on_down(_s, x))
                      for s in SYSIDS]
        self.subs.append(session.declare_subscriber(keys.status(FLEET), self._on_status))

    def _on_up(self, sysid, sample) -> None:
        for ev in self._up[sysid].feed(sample.payload.to_bytes()):
            if isinstance(ev, Heartbeat) and ev.sysid == sysid:
                with self.lock:
                    self.mode[sysid], self.mode_t[sysid] = ev.custom_mode, time.monotonic()

    def _on_down(self, sysid, sample) -> None:
        n = sum(isinstance(ev, PositionTargetLocalNed) for ev in self._down[sysid].feed(sample.payload.to_bytes()))
        with self.lock:
            self.setpoints[sysid] += n

    def _on_status(self, sample) -> None:
        st = keys.check_status_schema(sample.payload.to_bytes())
        with self.lock:
            self.status.append(st)
            del self.status[:-5]

    def last_status(self) -> dict | None:
        with self.lock:
            return self.status[-1] if self.status else None

    def counts(self) -> dict[int, int]:
        with self.lock:
            return dict(self.setpoints)

    def in_hold_since(self, t: float) -> bool:
        """Every rover's heartbeat, sent after monotonic time ``t``, reports HOLD."""
        with self.lock:
            return all(self.mode_t.get(s, -1) > t and self.mode.get(s) == int(P.RoverMode.HOLD) for s in SYSIDS)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    from fleetbase.zenoh_session import open_zenoh

    tmp = tmp_path_factory.mktemp("faults")
    scen = tmp / "faults.toml"
    scen.write_text(SCENARIO)
    ep = f"tcp/127.0.0.1:{free_port()}"
    with ExitStack() as stack:
        procs = Processes(stack, tmp, ROOT)
        procs.router(ep)
        procs.start("sim", [sys.executable, "-m", "sim.rover", "--fleet", FLEET, *[a for s in SYSIDS for a in ("--sysid", str(s))],
                            "--start=8,200,0", "--start=3,194,0", "--start=3,206,0", "--world", str(scen),
                            "--time-factor", str(FACTOR), "--rate-hz", str(round(10 * FACTOR)),
                            "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level", "WARNING",
                            "--zenoh-mode", "client", "--zenoh-connect", ep, *INSECURE])
        session = open_zenoh("client", [ep], (), 10.0)
        stack.callback(session.close)
        side = RoverSide(session)
        for s in side.subs:
            stack.callback(s.undeclare)
        yield {"ep": ep, "scenario": scen, "procs": procs, "side": side, "tmp": tmp}


def config(tmp: Path, fl, *, state: Path | None = None, tlog: Path | None = None, publish: bool = True,
           extra: str = "") -> Path:
    rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://{FLEET}/{s}"\n' for n, s in zip(NAMES, SYSIDS))
    cfg = tmp / "fleet.toml"
    cfg.write_text(
        f'[fleet]\nname = "{FLEET}"\nscenario = "{fl["scenario"]}"\ngains = "{GAINS}"\ntime_factor = {FACTOR}\n'
        f'status_rate_hz = 5.0\n' + (f'tlog = "{tlog}"\n' if tlog else "") +
        f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
        f'[zenoh]\nmode = "client"\nconnect = ["{fl["ep"]}"]\n{INSECURE_TOML}'
        f'[map]\ncell_size = 4.0\nsave_every_s = 0.1\npublish = {"true" if publish else "false"}\n'
        + (f'state = "{state}"\n' if state else "") +
        f'[limits]\nretry_min_s = 0.2\nretry_max_s = 0.5\n{extra}\n{rovers}')
    return cfg


def start_gcs(fl, name: str, cfg: Path, faults: str = ""):
    env = dict(os.environ, GCS_TEST_FAULTS=faults) if faults else None
    with fl["side"].lock:
        fl["side"].status.clear()  # only this run's status counts
    return fl["procs"].start(name, [*(CHILD if faults else GCS), "run", "--config", str(cfg)], env=env)


def status_where(fl, gcs, pred, timeout_s: float, what: str) -> dict:
    def check():
        assert gcs.poll() is None, f"gcs run ended (code {gcs.returncode}) waiting for {what}"
        st = fl["side"].last_status()
        return st if st is not None and pred(st) else None
    return wait_for(check, timeout_s, what)


def in_mission(st) -> bool:
    return st["mission"]["started"] and (st["mission"]["t_s"] or 0) > 1.0


def alarm(st, part: str) -> dict | None:
    return next((a for a in st.get("faults", {}).get("alarms", []) if a["part"] == part), None)


def setpoints_keep_coming(fl, gcs, n: int = 10) -> None:
    """Every rover receives at least ``n`` more setpoints (counted at the rovers' down keys)."""
    side = fl["side"]
    c0 = side.counts()
    wait_for(lambda: gcs.poll() is None and all(side.counts()[s] >= c0[s] + n for s in SYSIDS), 10,
             f"{n} more setpoints at every rover")
    assert gcs.poll() is None


def stop_and_check_hold(fl, gcs, name: str) -> None:
    """SIGTERM: the GCS exits 0 and every rover's own heartbeat reports HOLD (not merely stopped by its
    3 s setpoint timeout, which leaves it in GUIDED)."""
    t = time.monotonic()
    gcs.send_signal(signal.SIGTERM)
    wait_for(lambda: fl["side"].in_hold_since(t), 10, "every rover's heartbeat in HOLD after SIGTERM")
    assert gcs.wait(15) == 0, fl["procs"].log(name)


@contextmanager
def mounted(*cmds):
    """Run the mount commands (root only); skip the test with the reason if mounting is not permitted;
    every mount point is unmounted at the end."""
    points = []
    try:
        for cmd in cmds:
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode != 0:
                pytest.skip(f"cannot mount ({' '.join(cmd)}): {r.stderr.strip() or r.returncode}")
            points.append(cmd[-1])
        yield
    finally:
        for p in reversed(points):
            subprocess.run(["umount", "-l", p], capture_output=True)


def remount(d: Path, mode: str) -> None:
    """``mount -o remount,bind,MODE d``; the kernel refuses a remount read-only while a file there is open for
    writing ("mount point is busy": the GCS may be in the middle of a map save), so that is tried again."""
    for _ in range(100):
        r = subprocess.run(["mount", "-o", f"remount,bind,{mode}", str(d)], capture_output=True, text=True)
        if r.returncode == 0:
            return
        if "busy" not in r.stderr:
            break
        time.sleep(0.05)
    raise AssertionError(f"remount {mode} of {d}: {r.stderr.strip() or r.returncode}")


def fill(directory: Path) -> Path:
    """Another process's file takes all the space left on ``directory``'s file system."""
    filler = directory / "filler"
    with open(filler, "wb", buffering=0) as f:
        for size in (4096, 512, 1):
            try:
                while True:
                    f.write(b"\0" * size)
            except OSError:
                pass
    return filler


def test_map_dir_fills_up_mid_run(fleet, tmp_path):
    mnt = tmp_path / "mapfs"
    mnt.mkdir()
    with mounted(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)]):
        state = mnt / "map.npz"
        gcs = start_gcs(fleet, "gcs-full", config(tmp_path, fleet, state=state))
        st = status_where(fleet, gcs, lambda s: in_mission(s) and s["map"]["saves"] >= 3, 30, "mission with map saves")
        filler = fill(mnt)
        st = status_where(fleet, gcs, lambda s: alarm(s, "map.save") is not None, 10, "the map.save alarm")
        assert "No space left" in alarm(st, "map.save")["cause"] and st["map"]["saving"] == "paused"
        setpoints_keep_coming(fleet, gcs)
        from gcs.mapping.store import load_map
        kept = load_map(state)  # the last good file is intact
        assert 0 < kept.seq <= fleet["side"].last_status()["map"]["seq"]
        filler.unlink()  # space again: saving resumes by itself, the outage is recorded
        st = status_where(fleet, gcs, lambda s: alarm(s, "map.save") is None and any(
            o["part"] == "map.save" for o in s["faults"]["outages"]), 10, "map saving to resume")
        assert st["map"]["saving"] == "ok" and st["map"]["save_failures"] >= 1
        stop_and_check_hold(fleet, gcs, "gcs-full")
        final = load_map(state)
        assert final.seq > kept.seq  # everything in memory was saved after the gap


def test_map_dir_remounted_read_only_mid_run(fleet, tmp_path):
    d = tmp_path / "mapdir"
    d.mkdir()
    with mounted(["mount", "--bind", str(d), str(d)]):
        state = d / "map.npz"
        gcs = start_gcs(fleet, "gcs-ro", config(tmp_path, fleet, state=state))
        try:
            status_where(fleet, gcs, lambda s: in_mission(s) and s["map"]["saves"] >= 3, 30, "mission with map saves")
            remount(d, "ro")
            st = status_where(fleet, gcs, lambda s: alarm(s, "map.save") is not None, 10, "the map.save alarm")
            assert "Read-only" in alarm(st, "map.save")["cause"]
            setpoints_keep_coming(fleet, gcs)
            from gcs.mapping.store import load_map
            kept = load_map(state)
            remount(d, "rw")
            status_where(fleet, gcs, lambda s: alarm(s, "map.save") is None and s["map"]["saving"] == "ok", 10,
                         "map saving to resume after remount rw")
            stop_and_check_hold(fleet, gcs, "gcs-ro")
            assert load_map(state).seq > kept.seq
        finally:  # a failure here must not leave this GCS commanding the fleet the next tests share
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait(10)


def test_tlog_disk_full_control_continues_and_hold_reaches_every_rover(fleet, tmp_path):
    mnt = tmp_path / "tlogfs"
    mnt.mkdir()
    with mounted(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(mnt)]):
        gcs = start_gcs(fleet, "gcs-tlog", config(tmp_path, fleet, tlog=mnt / "fleet.tlog", publish=False))
        st = status_where(fleet, gcs, lambda s: in_mission(s) and alarm(s, "tlog") is not None, 30,
                          "the tlog alarm during the mission")
        assert "No space left" in alarm(st, "tlog")["cause"] and st["bounds"]["tlog"]["paused"]
        setpoints_keep_coming(fleet, gcs)
        stop_and_check_hold(fleet, gcs, "gcs-tlog")
        from gcs.io.tlog import read_tlog
        files = sorted(mnt.glob("fleet*.tlog"))  # the current file and the segment that ended at the gap
        assert sum(len(read_tlog(p)) for p in files) > 0  # what was written before the disk filled still reads
        log = fleet["procs"].log("gcs-tlog")
        assert "HOLD confirmed by 3 of 3" in log, log


def test_exception_in_the_map_service_fleet_control_continues(fleet, tmp_path):
    gcs = start_gcs(fleet, "gcs-boom", config(tmp_path, fleet), faults="map.update,map.rovers")
    st = status_where(fleet, gcs, lambda s: in_mission(s) and alarm(s, "map.update") and alarm(s, "map.rovers"), 30,
                      "map.update and map.rovers alarms during the mission")
    assert "injected fault" in alarm(st, "map.update")["cause"]
    t0 = st["mission"]["t_s"]
    setpoints_keep_coming(fleet, gcs, n=20)
    st = fleet["side"].last_status()
    assert st["mission"]["t_s"] > t0 and all(r["phase"] == "ACTIVE" for r in st["rovers"])
    stop_and_check_hold(fleet, gcs, "gcs-boom")
    log = fleet["procs"].log("gcs-boom")
    assert log.count("map.update failed") == 1, "logged once per kind, then counted"
    assert st["faults"]["errors"]["map.update"]["errors"] + st["faults"]["errors"]["map.update"]["skipped"] > 1


# ------------------------------------------------------------------ refused at start (no fleet needed)


def run_refused(tmp_path, cfg: Path, *args) -> str:
    """`gcs run` refuses to start: exit code 2 and one error line, no traceback (a process with a
    deadline: the old code started the service on a bad file and ran on)."""
    r = subprocess.run([*GCS, "run", "--config", str(cfg), *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr)
    # the run's own log, and the INSECURE warning these test configs ask for, are not the error
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and " INFO " not in ln and " INSECURE: " not in ln]
    assert len(lines) == 1 and lines[0].startswith("gcs run: error: ") and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def offline_config(tmp_path, state: Path) -> Path:
    """Peer mode on its own port, no publisher: a run that reaches the network would not fail with 2."""
    scen = tmp_path / "faults.toml"
    scen.write_text(SCENARIO)
    rovers = "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://{FLEET}/{s}"\n' for n, s in zip(NAMES, SYSIDS))
    cfg = tmp_path / "fleet.toml"
    cfg.write_text(f'[fleet]\nname = "{FLEET}"\nscenario = "{scen}"\n[zenoh]\nmode = "peer"\n'
                   f'listen = ["tcp/127.0.0.1:{free_port()}"]\n{INSECURE_TOML}[map]\ncell_size = 4.0\npublish = false\n'
                   f'state = "{state}"\n{rovers}')
    return cfg


def good_state(path: Path, **change):
    from gcs.mapping import GridSpec, OccupancyMap
    from gcs.mapping.store import save_map

    m = OccupancyMap(GridSpec(400.0, 4.0))
    m.rock[10, 10] = 1
    m.seq = 3
    save_map(path, m)
    if change:
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
        d.update(change)
        with open(path, "wb") as f:
            np.savez_compressed(f, **d)


def test_map_dir_read_only_at_start_is_refused_with_one_line(tmp_path):
    d = tmp_path / "ro"
    d.mkdir()
    good_state(d / "map.npz")
    with mounted(["mount", "--bind", str(d), str(d)]):
        subprocess.run(["mount", "-o", "remount,bind,ro", str(d)], check=True)
        cfg = offline_config(tmp_path, d / "map.npz")
        line = run_refused(tmp_path, cfg)
        assert str(d / "map.npz") in line and "Read-only" in line
        line = run_refused(tmp_path, cfg, "--fresh-map")
        assert "cannot move" in line and "Read-only" in line
        assert sorted(p.name for p in d.iterdir()) == ["map.npz"]  # nothing lost, nothing half-written


def test_truncated_or_byte_flipped_map_state_is_refused_with_one_line(tmp_path):
    state = tmp_path / "map.npz"
    good_state(state)
    blob = state.read_bytes()
    cfg = offline_config(tmp_path, state)
    state.write_bytes(blob[: len(blob) // 2])
    line = run_refused(tmp_path, cfg)
    assert str(state) in line and "damaged" in line
    flipped = bytearray(blob)
    flipped[len(blob) // 3] ^= 0xFF  # inside the compressed layers
    state.write_bytes(bytes(flipped))
    line = run_refused(tmp_path, cfg)
    assert str(state) in line and "damaged" in line and "--fresh-map" in line


@pytest.mark.parametrize("change, says", [
    ({"rock": np.full((100, 100), 7, np.uint8)}, "layer rock holds 7"),
    ({"seq": np.int64(-5)}, "'seq' = -5"),
    ({"mine": np.zeros((100, 100), np.float64)}, "layer mine has dtype float64"),
    ({"swept": np.zeros((50, 100), np.uint8)}, "layer swept has shape (50, 100)"),
])
def test_valid_file_with_bad_values_is_refused(tmp_path, change, says):
    state = tmp_path / "map.npz"
    good_state(state, **change)
    line = run_refused(tmp_path, offline_config(tmp_path, state))
    assert str(state) in line and says in line, line


def test_fresh_map_moves_a_bad_state_aside_never_deletes_it(tmp_path):
    state = tmp_path / "map.npz"
    good_state(state, rock=np.full((100, 100), 7, np.uint8))
    bad = state.read_bytes()
    cfg = offline_config(tmp_path, state)
    with ExitStack() as stack:
        gcs = Processes(stack, tmp_path, ROOT).start("gcs-fresh", [*GCS, "run", "--config", str(cfg), "--fresh-map"])
        wait_for(lambda: list(tmp_path.glob("map.npz.bad-*")) and state.exists(), 30, "the bad state moved aside")
        stop_process(gcs)
    (aside,) = tmp_path.glob("map.npz.bad-*")
    assert aside.read_bytes() == bad
    from gcs.mapping.store import load_map
    assert load_map(state).seq == 0
