"""Telemetry checks and alarms with real processes (router, three sim rovers, `gcs run`),
one fleet shared by the whole module, in file order:

(a) a forged GLOBAL_POSITION_INT 200 m from the leader on the leader's up key (no
    signing) is rejected, counted, never becomes the leader's pose;
(b) a forged MINE_DETECTOR_SCAN placed with such a position does not enter the map;
(c) a follower's position stream switched off by a second client (SET_MESSAGE_INTERVAL,
    HEARTBEAT continues): STALE within stale_timeout_s + slack, held (its own
    LOCAL_POSITION_NED speed goes to 0), ACTIVE again when the stream resumes;
(d) the router killed: one "router lost" alarm in the log, no per-rover LOST alarm;
    the fleet comes back when the router restarts;
(e) the same forgeries against `gcs run` with [telemetry] plausibility = false get in
    (so (a) and (b) can fail).

The in-memory tests of each rule are in tests/test_plausibility.py.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import pytest

from fleetbase.ports import free_port
from gcs.commands.demo import GAINS, GCS, HOME, SCENARIO
from gcs.scenario import load_scenario
from protocols import keys
from protocols import profile as P
from protocols.codec import LocalPosition, MavCodec
from protocols.frames import WorldFrame
from tests.helpers import INSECURE, INSECURE_TOML, Processes, wait_for

ROOT = Path(__file__).resolve().parents[1]
SC = load_scenario(SCENARIO)
FRAME = WorldFrame(HOME[0], HOME[1])
FACTOR = 2.0
STALE_S = 0.5  # wall seconds (config)
pytestmark = [pytest.mark.integration, pytest.mark.faults]


class Fleet:
    """Router + sim rovers + `gcs run`, and a second Zenoh client (the attacker / observer)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp, self.stack = tmp, ExitStack()
        self.procs = Processes(self.stack, tmp, ROOT)
        self.port = free_port()
        self.ep = f"tcp/127.0.0.1:{self.port}"
        self.session = None
        self.gcs = None
        self.runs = 0

    def start(self) -> None:
        self.router = self.procs.router(self.ep)
        cmd = [sys.executable, "-m", "sim.rover", "--fleet", "tf", "--time-factor", str(FACTOR), "--rate-hz",
               str(round(10 * FACTOR)), "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level",
               "WARNING", "--zenoh-mode", "client", "--zenoh-connect", self.ep, *INSECURE]
        for s, r in enumerate(SC.robots, start=1):
            x, y, th = r.start
            cmd += ["--sysid", str(s), f"--start={x},{y},{math.degrees(th)}"]
        self.procs.start("rovers", cmd)
        from fleetbase.zenoh_session import open_zenoh

        self.session = open_zenoh("client", [self.ep], (), 10.0)
        self.stack.callback(self.session.close)
        self.status_q = self.subscribe(keys.status("tf"))

    def subscribe(self, key):
        q: queue.SimpleQueue = queue.SimpleQueue()
        sub = self.session.declare_subscriber(key, lambda s: q.put(s.payload.to_bytes()))
        self.stack.callback(sub.undeclare)
        return q

    def run_gcs(self, telemetry: str = "") -> None:
        if self.gcs is not None:
            self.gcs.terminate()
            self.gcs.wait(20)
        self.runs += 1
        cfg = self.tmp / f"fleet{self.runs}.toml"
        cfg.write_text(
            f'[fleet]\nname = "tf"\nscenario = "{SCENARIO}"\ngains = "{GAINS}"\ntime_factor = {FACTOR}\n'
            f'lost_timeout_s = 2.0\nstale_timeout_s = {STALE_S}\nstatus_rate_hz = 5.0\n'
            f'slow_telemetry_interval_s = 0.2\n'
            f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
            f'[zenoh]\nmode = "client"\nconnect = ["{self.ep}"]\n'
            f'[map]\narea_size = 4000.0\ncell_size = 10.0\norigin_x = -2000.0\norigin_y = -2000.0\npublish = false\n'
            f'{telemetry}{INSECURE_TOML}'
            + "".join(f'[[rovers]]\nrole = "{n}"\nurl = "zenoh://tf/{i}"\n' for i, n in enumerate(SC.names, 1)))
        self.gcs = self.procs.start(f"gcs{self.runs}", [*GCS, "run", "--config", str(cfg)])

    def status(self, pred, timeout_s: float, what: str) -> dict:
        def poll():
            while True:
                try:
                    st = keys.check_status_schema(self.status_q.get_nowait())
                except queue.Empty:
                    return None
                if pred(st):
                    return st
        return wait_for(poll, timeout_s, what)

    def all_active(self, timeout_s: float = 60.0) -> dict:
        return self.status(lambda st: [r["phase"] for r in st["rovers"]] == ["ACTIVE"] * 3 and st["mission"]["started"],
                           timeout_s, "every rover ACTIVE, mission started")

    def put_up(self, sysid: int, payload: bytes) -> None:
        self.session.put(keys.mavlink_up("tf", sysid), payload)

    def put_down(self, sysid: int, payload: bytes) -> None:
        self.session.put(keys.mavlink_down("tf", sysid), payload)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    f = Fleet(tmp_path_factory.mktemp("telemetry_faults"))
    try:
        f.start()
        f.run_gcs()
        yield f
    finally:
        f.stack.close()


FORGER = MavCodec(system_id=1, component_id=1, datagrams=True)  # claims to be the leader


def forged_position(x: float, y: float, ms: int = 0) -> bytes:
    lat, lon, yaw = FRAME.world_to_global(x, y, 0.0)
    return FORGER.global_position_int(time_boot_ms=ms, lat_deg=float(lat), lon_deg=float(lon), alt_m=0.0,
                                      relative_alt_m=0.0, vn_m_s=0.0, ve_m_s=0.0, vd_m_s=0.0, heading_rad=float(yaw))


def forged_mine() -> bytes:
    return FORGER.mine_detector_scan(time_boot_ms=0, detector_radius_m=2.0, detected=True, forward_m=1.0, right_m=0.0)


def attack(fleet: Fleet, with_mine: bool, n: int = 20, period_s: float = 0.02) -> tuple[float, float]:
    """n forged leader positions 200 m north of its pose (with a scan right after each, in the same
    datagram), one every period_s; returns the forged (x, y)."""
    st = fleet.all_active()
    lead = st["rovers"][0]["pose"]
    fx, fy = lead["x"], lead["y"] + 200.0
    for k in range(n):
        fleet.put_up(1, forged_position(fx, fy, 1000 * k) + (forged_mine() if with_mine else b""))
        time.sleep(period_s)  # the forger's stream rate, not a wait for an outcome
    return fx, fy


def test_a_forged_leader_position_is_rejected_counted_and_never_becomes_its_pose(fleet):
    fx, fy = attack(fleet, with_mine=False)
    st = fleet.status(lambda st: st["rovers"][0].get("rejected", {}).get("implausible_speed", 0) >= 15, 20,
                      "forged positions counted on the leader")
    lead = st["rovers"][0]
    assert math.hypot(lead["pose"]["x"] - fx, lead["pose"]["y"] - fy) > 150.0
    assert st["telemetry"]["rejected"]["implausible_speed"] >= 15
    assert any(a["rover"] == "leader" and "implausible" in a["cause"] and "since_wall" in a for a in st["alarms"])
    assert [r["phase"] for r in st["rovers"]] == ["ACTIVE"] * 3  # the formation carries on with the real leader
    print(f"forged positions rejected: {lead['rejected']}")


def test_a_forged_mine_report_placed_far_from_the_reporter_stays_out_of_the_map(fleet):
    attack(fleet, with_mine=True)
    st = fleet.status(lambda st: st["rovers"][0].get("rejected", {}).get("far_from_rover", 0) >= 15, 20,
                      "forged mine reports counted")
    assert st["map"]["mine_cells"] == 0


def test_a_rover_whose_position_stream_is_switched_off_goes_stale_is_held_and_recovers(fleet):
    fleet.all_active()
    up2 = fleet.subscribe(keys.mavlink_up("tf", 2))
    peek = MavCodec(system_id=254, component_id=1, datagrams=True)

    def speed():  # the rover's own word: LOCAL_POSITION_NED (still streamed)
        v = None
        while True:
            try:
                data = up2.get_nowait()
            except queue.Empty:
                return v
            for ev in peek.feed(data):
                if isinstance(ev, LocalPosition) and ev.sysid == 2:
                    v = math.hypot(ev.vn_m_s, ev.ve_m_s)

    wait_for(lambda: (speed() or 0.0) > 1.0, 10, "rover 2 driving")
    second = MavCodec(system_id=200, component_id=1, datagrams=True)  # another client than the GCS
    fleet.put_down(2, second.set_message_interval(target_system=2, message_id=P.MSG_ID_GLOBAL_POSITION_INT,
                                                  interval_s=None))
    t_off = time.monotonic()
    st = fleet.status(lambda st: st["rovers"][1]["phase"] == "STALE", STALE_S + 5.0, "rover 2 STALE")
    r = st["rovers"][1]
    assert r["link"] == "up" and "no accepted position" in r["reason"] and r["pose_age_s"] > STALE_S * FACTOR
    assert any(a["rover"] == SC.names[1] and "STALE" in a["cause"] for a in st["alarms"])
    t_stale = time.monotonic() - t_off
    wait_for(lambda: (v := speed()) is not None and v < 0.05, 15, "rover 2 held still (its own speed ~0)")
    assert fleet.status(lambda st: True, 5, "status")["rovers"][1]["phase"] == "STALE"  # not commanded meanwhile
    fleet.put_down(2, second.set_message_interval(target_system=2, message_id=P.MSG_ID_GLOBAL_POSITION_INT,
                                                  interval_s=0.1))
    fleet.status(lambda st: st["rovers"][1]["phase"] == "ACTIVE" and not any("STALE" in a["cause"]
                                                                             for a in st["alarms"]),
                 10, "rover 2 ACTIVE again, alarm cleared")
    print(f"STALE after {t_stale:.2f} s wall (stale_timeout_s {STALE_S})")


def test_router_lost_is_one_alarm_and_the_fleet_comes_back_when_it_restarts(fleet):
    fleet.all_active()
    log_name = f"gcs{fleet.runs}"
    before = len(fleet.procs.log(log_name).splitlines())
    fleet.router.kill()
    t_kill = time.monotonic()
    fleet.router.wait(10)
    try:
        wait_for(lambda: "Zenoh router lost" in "\n".join(fleet.procs.log(log_name).splitlines()[before:]), 15,
                 "the GCS log says router lost")
    except AssertionError:  # the next tests share this fleet: give them their router back
        fleet.router = fleet.procs.router(fleet.ep)
        raise
    print(f"router lost in the GCS log <= {time.monotonic() - t_kill:.2f} s after the kill")
    time.sleep(1.5 * 2.0)  # a window past the lost timeout (2 s) in which no other alarm may be raised
    while not fleet.status_q.empty():  # statuses from before the kill
        fleet.status_q.get_nowait()
    fleet.router = fleet.procs.router(fleet.ep)
    t_back = time.monotonic()
    fleet.status(lambda st: [r["phase"] for r in st["rovers"]] == ["ACTIVE"] * 3
                 and not any(a["rover"] == "router" or "LOST" in a["cause"] for a in st["alarms"]), 40,
                 "every rover ACTIVE again, the router alarm cleared")
    print(f"fleet ACTIVE again {time.monotonic() - t_back:.2f} s after the router restart")
    lines = fleet.procs.log(log_name).splitlines()[before:]
    alarms = [ln for ln in lines if "ALARM" in ln]
    assert len(alarms) == 1 and "ALARM router: Zenoh router lost" in alarms[0], alarms
    assert not any("no heartbeat within the lost timeout" in ln or "no HEARTBEAT for" in ln for ln in lines)


def test_with_the_checks_off_the_same_forgeries_get_in(fleet):
    fleet.run_gcs('[telemetry]\nplausibility = false\n')
    fleet.all_active()
    fx, fy = attack(fleet, with_mine=True, n=20, period_s=0.005)
    fleet.status_q = fleet.subscribe(keys.status("tf"))  # only statuses from now on
    # the real leader keeps reporting too: forge on (200 Hz) until a status shows the forged pose,
    # rather than hoping one of the few statuses inside a short burst catches it
    done = threading.Event()

    def forge():
        k = 20
        while not done.is_set():
            fleet.put_up(1, forged_position(fx, fy, 1000 * k) + forged_mine())
            k += 1
            time.sleep(0.005)  # the forger's stream rate, not a wait for an outcome

    forger = threading.Thread(target=forge, daemon=True)
    forger.start()

    def forged_pose(st):
        p = st["rovers"][0]["pose"]
        return p is not None and math.hypot(p["x"] - fx, p["y"] - fy) < 30.0

    try:
        st = fleet.status(forged_pose, 15, "the forged leader pose in the fleet state")
        assert st["telemetry"]["plausibility"] is False and st["telemetry"]["rejected"]["implausible_speed"] == 0
        fleet.status(lambda st: st["map"]["mine_cells"] > 0, 10, "the forged mine in the map")
    finally:
        done.set()
        forger.join(5)
