"""Hot standby (gcs.io.standby, fleetbase.fence): the election and the fence in memory, then one
fleet over the wire: router, three simulated rovers, two `gcs run` with one config.

The wire test runs on loopback; its endpoints are parameters of :class:`Bed` (the rovers' router,
each ground station's), so the same checks can run across network namespaces (tests/netns.py).
"""

from __future__ import annotations

import json
import math
import queue
import re
import signal
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pytest

from fleetbase.fence import Fence, decode_token, encode_token
from fleetbase.ports import free_port
from gcs.io.standby import ACTIVE, STANDBY, Election
from tests.helpers import Processes, secure_args, secure_toml, wait_for

ROOT = Path(__file__).resolve().parents[1]
FLEET = "sec"  # a secure fleet of the session's fleet_secrets (tests/helpers.py)
HOME = (47.397742, 8.545594)
TIMEOUT_S = 3.0  # the rovers' setpoint timeout (ArduPilot's, sim.rover's)


# ------------------------------------------------------------------ in memory

def test_fence_obeys_the_highest_epoch_only():
    f = Fence()
    assert f.accept(1, None)  # no pair has spoken: a plain ground station is obeyed
    a, b = encode_token(5, "gcs-a"), encode_token(6, "gcs-b")
    assert f.accept(1, a) and f.accept(1, b)
    assert not f.accept(1, a)  # the old active, still sending: dropped
    assert not f.accept(1, None)  # and nobody without a token any more
    assert not f.accept(1, b"junk")
    assert f.accept(1, b) and f.accept(2, a)  # per vehicle
    assert f.counts == {"stale_epoch": 1, "no_epoch": 1, "bad_token": 1, "epoch_changes": 1}
    assert decode_token(encode_token(6, "b")) == (6, "b")
    # two claims of the same epoch are ordered by the instance name, the same at every rover
    g = Fence()
    assert g.accept(1, encode_token(7, "b")) and not g.accept(1, encode_token(7, "a"))


def test_election_table():
    e = Election("b", takeover_s=1.0, started_s=0.0)
    e.token(5, "a", True)
    e.state_seen(5, "a", 0.5)
    assert e.decide(0.9, 0) is None  # start-up: waiting for the history
    assert e.decide(1.4, 0) is None  # an active with a token, its state 0.9 s old
    assert e.decide(1.6, 0) == ACTIVE and e.epoch == 6  # quiet for takeover_s: a hung or cut-off active
    assert e.decide(1.7, 0) is None
    e.state_seen(6, "a", 1.8)  # the old one, back, claimed the same epoch: "b" > "a", b stays
    assert e.decide(1.8, 0) is None
    e.state_seen(7, "c", 1.9)  # a newer one: step down at once
    assert e.decide(1.9, 0) == STANDBY and e.stepdowns == 1
    e.token(5, "a", False)
    e.token(7, "c", False)  # the newer one's token vanishes (a SIGKILL): take over without waiting
    assert e.decide(2.0, 0) == ACTIVE and e.epoch == 8
    f = Election("x", takeover_s=1.0, started_s=0.0)  # alone: active after the start-up wait
    assert f.decide(0.5, 123) is None and f.decide(1.0, 123) == ACTIVE and f.epoch == 123  # wall-clock ms


# ------------------------------------------------------------------ over the wire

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

    def __init__(self, tmp: Path, secrets, stack: ExitStack, rover_ep: str, gcs_eps: dict[str, str]):
        self.tmp, self.secrets, self.rover_ep, self.gcs_eps = tmp, secrets, rover_ep, gcs_eps
        self.procs = Processes(stack, tmp, ROOT)
        self.stack = stack
        self.receipts = tmp / "receipts.csv"
        (tmp / "standby.toml").write_text(SCENARIO)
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
                       f'[standby]\ntakeover_s = 1.0\nstate = "state-{name}.json"\ninstance = "gcs-{name}"\n'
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


@pytest.fixture(scope="module")
def bed(tmp_path_factory, fleet_secrets):
    tmp = tmp_path_factory.mktemp("standby")
    ep = f"tls/127.0.0.1:{free_port()}"
    with ExitStack() as stack:
        b = Bed(tmp, fleet_secrets, stack, ep, {"a": ep, "b": ep})
        b.procs.router(ep, fleet_secrets)
        b.rover_proc = b.rovers()
        b.active = None  # the active ground station a test leaves behind (the next one goes on from it)
        yield b


def _kill(p) -> float:
    t = time.monotonic()
    p.send_signal(signal.SIGKILL)
    p.wait(timeout=10)
    return t


@pytest.mark.integration
def test_sigkill_of_the_active_the_standby_takes_over_before_any_rover_stops(bed):
    st = Statuses(bed.watch_status())
    a = bed.gcs("a")
    wait_for(lambda: st.active("gcs-a"), 30.0, "gcs-a active in the mission")
    b = bed.gcs("b")
    wait_for(lambda: "waiting" in bed.procs.log("gcs-b-0"), 20.0, "gcs-b up as standby")
    time.sleep(2.0)  # noqa: the mission runs on (a measurement window, not a wait for an outcome)
    assert "takes over" not in bed.procs.log("gcs-b-0")  # an active exists: b stays standby
    t_kill1 = _kill(a)
    t1, st1 = wait_for(lambda: st.active("gcs-b", t_kill1), 10.0, "gcs-b active after the SIGKILL of gcs-a")
    time.sleep(2.0)  # noqa: measurement window after the takeover
    a2 = bed.gcs("a", run=1)  # the ex-active returns: as standby
    wait_for(lambda: "waiting" in bed.procs.log("gcs-a-1"), 20.0, "gcs-a back")
    time.sleep(1.5)  # noqa: longer than takeover_s: it would have taken over by now
    assert "takes over" not in bed.procs.log("gcs-a-1")
    t_kill2 = _kill(b)
    t2, st2 = wait_for(lambda: st.active("gcs-a", t_kill2), 10.0, "gcs-a active again after the SIGKILL of gcs-b")
    time.sleep(2.0)  # noqa: measurement window
    bed.active = a2
    # the mission went on: same mission time line, not a new mission
    assert st2["mission"]["t_s"] > st1["mission"]["t_s"] > 3.0
    wait_for(lambda: bed.receipts.exists() and bed.receipts.stat().st_size > 0, 5.0, "receipts")
    time.sleep(1.2)  # noqa: the rovers flush their receipts every second
    gaps1 = receipt_gaps(bed.receipts, t_kill1 - 2.0, t1 + 2.0)
    gaps2 = receipt_gaps(bed.receipts, t_kill2 - 2.0, t2 + 2.0)
    rms = {"before": st.rms(t_kill1 - 2.0, t_kill1), "takeover1": st.rms(t_kill1, t_kill1 + 2.0),
           "takeover2": st.rms(t_kill2, t_kill2 + 2.0)}
    result = {"takeover1_s": round(t1 - t_kill1, 3), "takeover2_s": round(t2 - t_kill2, 3),
              "max_gap1_s": gaps1, "max_gap2_s": gaps2, "rms": rms}
    print("standby:", json.dumps(result))
    assert max(gaps1.values()) < TIMEOUT_S and max(gaps2.values()) < TIMEOUT_S, result
    assert "target not received" not in bed.procs.log("gcs-b-0") + bed.procs.log("gcs-a-1"), result


@pytest.mark.integration
def test_a_hung_active_is_replaced_fenced_off_and_steps_down(bed):
    """SIGSTOP of the active (hung, or cut off: its token stays until the router's lease ends):
    the standby takes over after takeover_s of silence, with a newer epoch; on SIGCONT the old
    active still believes it is active and sends with its old epoch until it hears the new
    one: the rovers drop those samples (fence, counted: next test), it steps down."""
    a = bed.active
    assert a is not None and a.poll() is None, "needs the active left by the SIGKILL test"
    st = Statuses(bed.watch_status())
    bed.b_proc = bed.gcs("b", run=1)
    wait_for(lambda: "waiting" in bed.procs.log("gcs-b-1"), 20.0, "gcs-b up as standby")
    time.sleep(2.0)  # noqa: measurement window before the fault
    t_stop = time.monotonic()
    a.send_signal(signal.SIGSTOP)
    try:
        t1, _ = wait_for(lambda: st.active("gcs-b", t_stop), 10.0, "gcs-b active while gcs-a hangs")
        time.sleep(2.0)  # noqa: measurement window after the takeover
    finally:
        a.send_signal(signal.SIGCONT)
    wait_for(lambda: "steps down" in bed.procs.log("gcs-a-1"), 10.0, "gcs-a stepping down after SIGCONT")
    # a partitioned old active that never hears the new one goes on sending with its old epoch: put
    # such samples ourselves (what they carry does not matter: the fence drops them before decoding)
    from fleetbase.fence import encode_token as token
    from protocols import keys

    z = bed.zenoh("gcs")
    bed.stale_put = [(s, token(1, "gcs-partitioned")) for s in (1, 2, 3)]
    for sysid, tok in bed.stale_put:
        z.put(keys.mavlink_down(FLEET, sysid), b"stale", attachment=tok)
    time.sleep(1.5)  # noqa: the returned ex-active stays standby meanwhile
    assert "takes over" not in bed.procs.log("gcs-a-1").split("steps down", 1)[1]
    gaps = receipt_gaps(bed.receipts, t_stop - 2.0, t1 + 2.0)
    result = {"takeover_s": round(t1 - t_stop, 3), "max_gap_s": gaps, "rms_before": st.rms(t_stop - 2.0, t_stop),
              "rms_takeover": st.rms(t_stop, t_stop + 2.0)}
    print("standby hang:", json.dumps(result))
    assert max(gaps.values()) < TIMEOUT_S, result
    bed.standby_of_b = a


@pytest.mark.integration
def test_both_killed_a_restarted_one_resumes_the_mission_from_its_file(bed):
    """Both ground stations SIGKILLed; one restarted alone resumes the same mission from its state
    file (kept current while it was standby), not a new one. Then the rovers' own counters over the
    whole module: the only setpoint timeouts are the three of this deliberate outage of both, and
    the fence dropped the hung active's samples of the previous test."""
    from gcs.commands.demo import stop_process

    st = Statuses(bed.watch_status())
    wait_for(lambda: st.active("gcs-b"), 10.0, "gcs-b active")
    t_before = max(s["mission"]["t_s"] for _, s in st.drain() if s["mission"]["t_s"] is not None)
    _kill(bed.standby_of_b)
    t_kill = _kill(bed.b_proc)
    bed.gcs("a", run=2)
    t1, st1 = wait_for(lambda: st.active("gcs-a", t_kill), 30.0, "gcs-a active after the restart")
    log = bed.procs.log("gcs-a-2")
    assert "from the state file" in log, log[-2000:]
    assert st1["mission"]["t_s"] > t_before  # the same mission, on from where it was
    time.sleep(0.5)  # noqa: a status or two
    stop_process(bed.rover_proc)  # SIGTERM: the rovers log their counters
    rlog = bed.procs.log("rovers")
    m = re.search(r"setpoint timeouts (\d+); fence (\{.*\})", rlog)
    assert m, rlog[-2000:]
    fence = json.loads(m.group(2).replace("'", '"'))
    result = {"restart_to_active_s": round(t1 - t_kill, 3), "t_s_before": t_before, "t_s_after": st1["mission"]["t_s"],
              "rover_setpoint_timeouts": int(m.group(1)), "fence": fence}
    print("standby restart:", json.dumps(result))
    assert int(m.group(1)) == 3, result  # one per rover, in this outage of both; none at any takeover
    # every rover followed each of the four takeovers; the stale samples put in the hang test were dropped
    assert fence["epoch_changes"] >= 3 * 4 and fence["stale_epoch"] >= len(bed.stale_put), result


# ------------------------------------------------------------------ the [standby] table

def _cfg(tmp_path, extra: str, rovers: str = 'url = "zenoh://sec/1"'):
    from gcs.io.config import load_config

    (tmp_path / "standby.toml").write_text(SCENARIO)
    p = tmp_path / "fleet.toml"
    one = "".join(f'\n[[rovers]]\nrole = "{r}"\nurl = "zenoh://sec/{i + 1}"\n' for i, r in enumerate(("right", "left"), 1))
    p.write_text(f'[fleet]\nname = "sec"\nscenario = "standby.toml"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n'
                 f'[security]\ninsecure = true\n{extra}\n[[rovers]]\nrole = "leader"\n{rovers}\n{one}')
    return load_config(p)


@pytest.mark.parametrize("extra, rovers, message", [
    ("[standby]\ntakeover_s = 3.0", None, "standby.takeover_s"),
    ("[standby]\ninstance = \"a/b\"", None, "standby.instance"),
    ("[standby]\ntakeover = 1.0", None, "standby.takeover"),
    ("[standby]", 'url = "udp://127.0.0.1:14550"\nsysid = 1', "zenoh:// rovers only"),
    ("[standby]\n[map]\ncell_size = 1.0\narea_size = 100.0\npublish = false", None, "without \\[map\\]"),
])
def test_standby_config_errors_name_the_key(tmp_path, extra, rovers, message):
    from gcs.io.config import ConfigError

    with pytest.raises(ConfigError, match=message):
        _cfg(tmp_path, extra, *(() if rovers is None else (rovers,)))


def test_standby_config_defaults(tmp_path):
    cfg = _cfg(tmp_path, '[standby]\nstate = "s.json"')
    assert cfg.standby.takeover_s == 1.0 and cfg.standby.state == tmp_path / "s.json"
    assert _cfg(tmp_path, "").standby is None
