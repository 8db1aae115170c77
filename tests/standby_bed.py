"""The hot-standby test bed (tests/test_standby.py, bench/standby.py): a Zenoh router, three
simulated rovers and `gcs run` ground stations with one config and a [standby] table, real
processes. The endpoints are parameters (the rovers' router, each ground station's), so the same
bed can run across network namespaces (tests/netns.py)."""

from __future__ import annotations

import json
import math
import queue
import signal
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from tests.helpers import Processes, secure_args, secure_toml

ROOT = Path(__file__).resolve().parents[1]
FLEET = "sec"  # a secure fleet of the session's fleet_secrets (tests/helpers.py)
HOME = (47.397742, 8.545594)
TIMEOUT_S = 3.0  # the rovers' setpoint timeout (ArduPilot's, sim.rover's)

SCENARIO = """[scenario]
name = "standby"
duration_s = 600.0
dt_s = 0.1
v_d = 3.0
seed = 1

[path]
kind = "line"
start = [0.0, 0.0]
heading_deg = 0.0
ref_lead = 10.0

[vehicle]
wheelbase = 2.0
max_steer_deg = 35.0
min_speed = 0.0
max_speed = 6.0
max_turn_rate = 0.5
max_accel = 2.0

[leader]
name = "leader"
start = [0.0, 0.0, 0.0]

[[followers]]
name = "right"
offset = [-20.0, -15.0]
start = [-20.0, -15.0, 0.0]

[[followers]]
name = "left"
offset = [-20.0, 15.0]
start = [-20.0, 15.0, 0.0]
"""


class Bed:
    """Router, rovers and ground stations of one fleet. ``rover_ep``: the endpoint the rovers and the
    watcher use; ``gcs_eps``: per ground station the endpoint it connects to (loopback: all one)."""

    def __init__(self, tmp: Path, secrets, stack: ExitStack, rover_ep: str, gcs_eps: dict[str, str],
                 scenario: str = SCENARIO, takeover_s: float = 1.0):
        self.tmp, self.secrets, self.rover_ep, self.gcs_eps = tmp, secrets, rover_ep, gcs_eps
        self.procs = Processes(stack, tmp, ROOT)
        self.stack, self.takeover_s = stack, takeover_s
        self.receipts = tmp / "receipts.csv"
        (tmp / "standby.toml").write_text(scenario)
        self.sessions: dict = {}

    def config(self, name: str) -> Path:
        cfg = self.tmp / f"fleet-{name}.toml"
        rovers = "".join(f'\n[[rovers]]\nrole = "{r}"\nurl = "zenoh://{FLEET}/{i + 1}"\n'
                         for i, r in enumerate(("leader", "right", "left")))
        cfg.write_text(f'[fleet]\nname = "{FLEET}"\nscenario = "standby.toml"\nstatus_rate_hz = 5.0\n'
                       f'audit_log = "commands-{name}.jsonl"\n'
                       f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                       f'[zenoh]\nmode = "client"\nconnect = ["{self.gcs_eps[name]}"]\n'
                       f'{secure_toml(self.secrets)}\n'
                       f'[standby]\ntakeover_s = {self.takeover_s}\nstate = "state-{name}.json"\ninstance = "gcs-{name}"\n'
                       f'{rovers}')
        return cfg

    def gcs(self, name: str, run: int = 0):
        cmd = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))",
               "run", "--config", str(self.config(name))]
        return self.procs.start(f"gcs-{name}-{run}", cmd)

    def rovers(self):
        cmd = [sys.executable, "-m", "sim.rover", "--fleet", FLEET, "--rate-hz", "20", "--home-lat", str(HOME[0]),
               "--home-lon", str(HOME[1]), "--zenoh-mode", "client", "--zenoh-connect", self.rover_ep,
               "--receipts", str(self.receipts), *secure_args(self.secrets, "sim")]
        for i, (x, y) in enumerate(((0, 0), (-20, -15), (-20, 15))):
            cmd += ["--sysid", str(i + 1), f"--start={x},{y},0"]
        return self.procs.start("rovers", cmd)

    def zenoh(self, role: str):
        """A Zenoh session of the test with ``role``'s credentials (watcher: status; gcs: puts to rovers)."""
        from fleetbase.zenoh_security import session_security
        from fleetbase.zenoh_session import open_zenoh

        if role not in self.sessions:
            self.sessions[role] = s = open_zenoh("client", [self.rover_ep], (), 10.0,
                                                 security=session_security(self.secrets, role, False, who="test"))
            self.stack.callback(s.close)
        return self.sessions[role]

    def watch_status(self) -> queue.SimpleQueue:
        from protocols import keys

        q: queue.SimpleQueue = queue.SimpleQueue()
        sub = self.zenoh("watcher").declare_subscriber(keys.status(FLEET), lambda s: q.put(
            (time.monotonic(), json.loads(s.payload.to_bytes()))))
        self.stack.callback(sub.undeclare)
        return q


class Statuses:
    """Every fleet status seen, by arrival time (monotonic)."""

    def __init__(self, q: queue.SimpleQueue):
        self.q, self.items = q, []

    def drain(self):
        while True:
            try:
                self.items.append(self.q.get_nowait())
            except queue.Empty:
                return self.items

    def active(self, instance: str, after: float = 0.0):
        """The first status after ``after`` whose ground station is ``instance``, active and in the mission."""
        for t, st in self.drain():
            sb = st.get("standby") or {}
            if t > after and sb.get("instance") == instance and sb.get("role") == "active" \
                    and st["mission"]["started"]:
                return t, st
        return None

    def rms(self, t0: float, t1: float) -> float:
        errs = [e for t, st in self.drain() if t0 <= t <= t1 and st.get("formation")
                for e in st["formation"]["error"] if e is not None]
        return float(np.sqrt(np.mean(np.square(errs)))) if errs else math.nan


def receipt_gaps(path: Path, t0: float, t1: float) -> dict[int, float]:
    """Per rover: the longest time between two setpoints it accepted within [t0, t1] (monotonic s)."""
    rows = np.loadtxt(path, delimiter=",", ndmin=2)
    out = {}
    for sysid in (1, 2, 3):
        rx = np.sort(rows[(rows[:, 0] == sysid) & (rows[:, 2] >= t0) & (rows[:, 2] <= t1), 2])
        out[sysid] = float(np.max(np.diff(np.r_[t0, rx, t1])))
    return out


def kill(p) -> float:
    t = time.monotonic()
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=10)
    return t


