"""`gcs status` and `gcs router`: a real `gcs router` process on loopback, a real Zenoh publisher of
fleet-status/1 payloads (scouting off, explicit endpoints), `gcs status --once [--json]` as a process."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from gcs.commands.status import COLUMNS, render_table, rover_row
from fleetbase.ports import free_port
from tests.helpers import INSECURE, INSECURE_TOML, wait_for

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))"]


def _status(fleet: str, seq: int) -> dict:
    """A fleet-status/1 payload shaped like `gcs run`'s (gcs.fleet status + what gcs.io.service adds)."""
    rover = {"sysid": 1, "name": "leader", "slot": 0, "url": f"zenoh://{fleet}/1", "phase": "ACTIVE",
             "link": "up", "heartbeat_age_s": 0.2, "mode": 15, "mode_name": "GUIDED", "armed": True,
             "pose": {"x": 10.0, "y": 2.5, "theta_deg": 3.0, "v": 4.25, "age_s": 0.05},
             "drops": {"bad_crc": 2, "dropped": 3}, "transport": ""}
    lost = dict(rover, sysid=2, name="right", slot=1, url=f"zenoh://{fleet}/2", phase="LOST", link="lost",
                heartbeat_age_s=None, mode=None, mode_name=None, armed=False, pose=None,
                drops={"dropped": 0}, alarms=["link lost"])
    return {"fleet": fleet, "time_s": 12.5 + seq, "mission": {"started": True, "t_s": 7.0 + seq, "duration_s": 800.0},
            "rovers": [rover, lost], "duplicates": {}, "counts": {}, "seq": seq,
            "tick": {"rate_hz": 10.0, "ticks": 70 + seq, "late": 0, "last_ms": 1.0}}


def test_table_has_one_row_per_rover_and_dashes_for_absent_fields():
    txt = render_table(_status("t", 0))
    head, cols, lead, right = txt.splitlines()
    assert head.startswith("fleet t  time 12.50 s  mission 7.0 / 800 s") and "ticks 70" in head
    assert cols.split()[:3] == ["rover", "sysid", "phase"]
    assert lead.split() == ["leader", "1", "ACTIVE", "up", "GUIDED", "yes", "4.25", "0.05", "3", "-"]
    assert right.split() == ["right", "2", "LOST", "lost", "-", "no", "-", "-", "0", "link", "lost"]
    assert len(rover_row({})) == len(COLUMNS) and set(rover_row({})) == {"-"}
    assert "mission not started" in render_table({"fleet": "t", "rovers": []})
    # the fleet's alarms (gcs run puts them at the top level, by rover name) show in their rover's row
    st = _status("t", 0) | {"alarms": [{"rover": "leader", "cause": "STALE: no position", "since_s": 1.0}]}
    assert render_table(st).splitlines()[2].endswith("STALE: no position")


@pytest.fixture
def router():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    p = subprocess.Popen([*GCS, "router", "--listen", ep, *INSECURE, "--log-level", "WARNING"], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready", p.stderr.read()
        yield ep, p
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            p.wait(15)


class Publisher:
    """Publishes a fresh status on fleet/<fleet>/status every 50 ms from a thread, through the router."""

    def __init__(self, fleet: str, ep: str):
        import zenoh

        from protocols import keys
        from fleetbase.zenoh_session import zenoh_config

        self.session = wait_for(lambda: _try_open(zenoh, zenoh_config("client", [ep])), 30, "publisher session")
        self.pub = self.session.declare_publisher(keys.status(fleet))
        self.sent: list[bytes] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(fleet, keys), daemon=True)
        self.thread.start()

    def _run(self, fleet, keys):
        seq = 0
        while not self.stop.wait(0.05):   # the publishing period, not a wait for an outcome
            payload = keys.encode_status(_status(fleet, seq))
            self.sent.append(payload)
            self.pub.put(payload)
            seq += 1

    def close(self):
        self.stop.set()
        self.thread.join(10)
        self.session.close()


def _try_open(zenoh, cfg):
    try:
        return zenoh.open(cfg)
    except Exception:
        return None


@pytest.mark.integration
def test_status_once_json_and_table_through_a_real_router(router):
    ep, proc = router
    pub = Publisher("zs", ep)
    try:
        r = subprocess.run([*GCS, "status", "--fleet", "zs", "--connect", ep, *INSECURE, "--once", "--json",
                            "--timeout-s", "20"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        lines = r.stdout.strip().splitlines()
        assert len(lines) == 1
        got = json.loads(lines[0])
        assert got["schema"] == "fleet-status/1" and got["fleet"] == "zs"
        assert lines[0].encode() in [s.strip() for s in pub.sent]       # the raw payload, unchanged
        assert got == {**_status("zs", got["seq"]), "schema": "fleet-status/1"}
        t = subprocess.run([*GCS, "status", "--fleet", "zs", "--connect", ep, *INSECURE, "--once", "--timeout-s", "20"],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert t.returncode == 0, t.stderr
        rows = t.stdout.strip().splitlines()
        assert rows[0].startswith("fleet zs") and rows[1].split()[0] == "rover"
        assert [r.split()[0] for r in rows[2:]] == ["leader", "right"]
    finally:
        pub.close()
    assert proc.poll() is None, "the router ended early"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(15) == 0


@pytest.mark.integration
def test_status_without_a_publisher_says_so_and_exits_1(router):
    ep, _ = router
    r = subprocess.run([*GCS, "status", "--fleet", "nobody", "--connect", ep, *INSECURE, "--once", "--timeout-s", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert "no status on fleet/nobody/status within 1 s" in r.stderr and "Traceback" not in r.stderr
    assert r.stdout == ""


def test_status_without_a_router_exits_1_in_one_line():
    ep = f"tcp/127.0.0.1:{free_port()}"
    r = subprocess.run([*GCS, "status", "--connect", ep, *INSECURE, "--once", "--timeout-s", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "could not open a Zenoh session" in r.stderr and ep in r.stderr


@pytest.mark.parametrize("args,needle", [(["--fleet", "a/b"], "fleet"), (["--timeout-s", "0"], "--timeout-s")])
def test_status_bad_arguments_exit_2(args, needle):
    r = subprocess.run([*GCS, "status", *args, "--once"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr


@pytest.mark.integration
def test_status_of_a_real_gcs_run(router, tmp_path):
    """`gcs run` with three sim rovers over the router; `gcs status --json` (live) until every rover is
    ACTIVE, then `gcs status --once` prints their rows."""
    import math

    from gcs.commands.demo import GAINS, HOME, SCENARIO, stop_process
    from gcs.scenario import load_scenario

    ep, _ = router
    sc = load_scenario(SCENARIO)
    factor = 10.0
    rov = [sys.executable, "-m", "sim.rover", "--fleet", "rs", "--time-factor", str(factor), "--rate-hz", "100",
           "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level", "WARNING",
           "--zenoh-mode", "client", "--zenoh-connect", ep, *INSECURE]
    for s, r in enumerate(sc.robots, start=1):
        x, y, th = r.start
        rov += ["--sysid", str(s), f"--start={x},{y},{math.degrees(th)}"]
    cfg = tmp_path / "fleet.toml"
    cfg.write_text(f'[fleet]\nname = "rs"\nscenario = "{SCENARIO}"\ngains = "{GAINS}"\ntime_factor = {factor}\n'
                   f'duration_s = 600.0\n[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                   f'[zenoh]\nmode = "client"\nconnect = ["{ep}"]\n{INSECURE_TOML}'
                   + "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://rs/{i}"\n' for i, n in enumerate(sc.names, 1)))
    procs = []
    try:
        with open(tmp_path / "rovers.log", "w") as rl, open(tmp_path / "gcs.log", "w") as gl:
            procs.append(subprocess.Popen(rov, cwd=ROOT, stderr=rl))
            procs.append(subprocess.Popen([*GCS, "run", "--config", str(cfg)], cwd=ROOT, stderr=gl))
        watch = subprocess.Popen([*GCS, "status", "--fleet", "rs", "--connect", ep, *INSECURE, "--json", "--timeout-s", "60"],
                                 cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(watch)
        seen = []

        def all_active():
            line = watch.stdout.readline()      # the watcher prints ~2 lines a second; ends on exit
            if not line:
                raise AssertionError(f"gcs status ended: {watch.wait(10)} {watch.stderr.read()}")
            st = json.loads(line)
            seen.append(st)
            # ACTIVE comes with the arm command's ACK; "armed" with the vehicle's next heartbeat (a status
            # published between the two says ACTIVE, not armed: seen once in CI)
            return all(r["phase"] == "ACTIVE" and r["armed"] and r["pose"] is not None for r in st["rovers"])

        wait_for(all_active, 120, "every rover ACTIVE, armed and with a pose in the published status")
        st = seen[-1]
        assert st["schema"] == "fleet-status/1" and st["fleet"] == "rs"
        assert [r["name"] for r in st["rovers"]] == list(sc.names) and st["mission"]["started"]
        assert [r["link"] for r in st["rovers"]] == ["up"] * 3, st["rovers"]
        t = subprocess.run([*GCS, "status", "--fleet", "rs", "--connect", ep, *INSECURE, "--once", "--timeout-s", "30"],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert t.returncode == 0, t.stderr
        rows = [r.split() for r in t.stdout.strip().splitlines()[2:]]
        assert [r[:4] for r in rows] == [[n, str(i), "ACTIVE", "up"] for i, n in enumerate(sc.names, 1)]
    finally:
        for p in reversed(procs):
            stop_process(p)
