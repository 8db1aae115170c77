"""A 5000-rover bring-up against a slow, lossy fake fleet, in the fleet core alone (no I/O, fake
clock): it converges with a bounded number of requests and log lines (gcs.fleet.pacing).

The fake fleet is what the sims were at 5000 rovers on two cores (session 3): every frame the
rovers send (answers, heartbeats, positions) waits in one queue that drains ``capacity`` frames
per tick, so the more the GCS asks, the later everything comes back, heartbeats included; 2 % of
the frames are lost. The vehicles know 5 of the 13 parameters the bring-up asks for. Against the
bring-up without pacing (main before session 4: everything asked at once, every parameter asked
again at every retry, one INFO line per rover and transition) the answers come back ~8 s late,
every rover goes LOST and round again, and the checks below fail (run this file from a checkout
of main to see it).
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np
import pytest

from gcs.fleet.bringup import Action, Phase
from gcs.fleet.core import Fleet, FleetParams, RoverSlot
from protocols import profile as P
from protocols.codec import CommandAck, GlobalPosition, Heartbeat, ParamValue
from protocols.frames import WorldFrame

FRAME = WorldFrame(home_lat_deg=47.0, home_lon_deg=8.0)
N = 5000
PER_HOST = 250
KNOWN = {"MAV_SYSID": None, "MAV_GCS_SYSID": 255.0, "FS_GCS_ENABLE": 1.0, "WP_SPEED": 5.0, "ARMING_SKIPCHK": 0.0}
STREAMS = len(P.GCS_REQUESTED_INTERVALS_S)
N_PARAMS = 13


class SlowLossyFleet:
    """N rovers behind one queue of frames drained ``capacity`` per tick; ``loss`` of them dropped."""

    def __init__(self, slots, capacity: int, loss: float, seed: int) -> None:
        self.slots, self.capacity, self.loss = slots, capacity, loss
        self.rng = np.random.default_rng(seed)
        self.queue: deque = deque()
        n = len(slots)
        self.mode = np.zeros(n, dtype=np.int64)  # MANUAL
        self.armed = np.zeros(n, dtype=bool)
        self.posed = np.zeros(n, dtype=bool)
        self.hb_offset_ticks = self.rng.integers(0, 10, n)  # heartbeats at 1 Hz, spread over the ticks
        self.frames_in = 0  # frames the GCS sent

    def receive(self, sends) -> None:
        """The GCS's requests: their answers join the queue."""
        q = self.queue
        for s in sends:
            i, sysid = s.slot, self.slots[s.slot].sysid
            if s.action is Action.REQUEST_STREAMS:
                params = getattr(s, "params", None)  # (main's Send asks all of them)
                names = params if params is not None else tuple(f"P{k}" for k in range(N_PARAMS))
                self.frames_in += STREAMS + len(names)
                q.extend(("ack", i, P.MAV_CMD_SET_MESSAGE_INTERVAL) for _ in range(STREAMS))
                q.extend(("param", i, n) for n in (KNOWN if params is None else params) if n in KNOWN)
            elif s.action is Action.SET_GUIDED:
                self.frames_in += 1
                q.append(("guided", i, P.MAV_CMD_DO_SET_MODE))
            elif s.action is Action.ARM:
                self.frames_in += 1
                q.append(("arm", i, P.MAV_CMD_COMPONENT_ARM_DISARM))

    def step(self, tick: int):
        """One tick of the rovers: queue this tick's heartbeats, drain ``capacity`` frames."""
        due = np.flatnonzero(self.hb_offset_ticks == tick % 10)
        self.queue.extend(("hb", int(i), 0) for i in due)
        out = []
        drops = self.rng.random(min(self.capacity, len(self.queue))) < self.loss
        for lost in drops:
            kind, i, arg = self.queue.popleft()
            sysid = self.slots[i].sysid
            if kind == "guided":
                self.mode[i] = P.RoverMode.GUIDED
            elif kind == "arm":
                self.armed[i] = self.mode[i] == P.RoverMode.GUIDED
            if lost:
                continue
            if kind == "hb":
                base = P.MAV_MODE_FLAG_SAFETY_ARMED if self.armed[i] else 0
                out.append((i, Heartbeat(sysid, 1, P.MAV_TYPE_GROUND_ROVER, P.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                         int(self.mode[i]), 4)))
                if not self.posed[i]:  # one position is enough: stale_timeout_s is off here
                    self.posed[i] = True
                    out.append((i, GlobalPosition(sysid, 1, 1000, 47.0, 8.0 + 1e-5 * i, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                  0.0)))
            elif kind == "param":
                value = float(sysid) if KNOWN[arg] is None else KNOWN[arg]
                out.append((i, ParamValue(sysid, 1, arg, value, 9, 1000, 0)))
            else:
                out.append((i, CommandAck(sysid, 1, arg, int(P.MavResult.ACCEPTED), P.GCS_SYSTEM_ID, 0)))
        return out


class Lines(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.count = 0

    def emit(self, record) -> None:
        self.count += 1


@pytest.fixture(scope="module")
def bringup():
    slots = [RoverSlot(f"r{i}", i % PER_HOST + 1, f"zenoh://b{i // PER_HOST}/{i % PER_HOST + 1}"
                       f"?host=b{i // PER_HOST}", f"b{i // PER_HOST}") for i in range(N)]
    fleet = Fleet(slots, controller=None, path=None, ref_lead=0.0, v_d=1.0, limit=None, frame=FRAME,
                  params=FleetParams(lost_timeout_s=3.0, retry_s=1.0, stale_timeout_s=None))
    rovers = SlowLossyFleet(slots, capacity=1500, loss=0.02, seed=15)
    lines = Lines()
    logger = logging.getLogger("gcs.fleet")
    logger.addHandler(lines)
    level = logger.level
    logger.setLevel(logging.INFO)
    active_at, lost_total, was_lost = None, 0, np.zeros(N, dtype=bool)
    lost_code = list(Phase).index(Phase.LOST)
    try:
        for tick in range(900):  # 90 s of fleet clock
            now_s = 0.1 * tick
            rovers.receive(fleet.on_events([(i, ev, now_s) for i, ev in rovers.step(tick)]))
            rovers.receive(fleet.supervise(now_s))
            lost = fleet.phase == lost_code
            lost_total += int(np.count_nonzero(lost & ~was_lost))
            was_lost = lost
            if active_at is None and all(fleet.phase_of(i) is Phase.ACTIVE for i in (0, N - 1)) and \
                    (fleet.phase == list(Phase).index(Phase.ACTIVE)).all():
                active_at = now_s
                break
    finally:
        logger.removeHandler(lines)
        logger.setLevel(level)
    print({"active_at_s": active_at, "frames": rovers.frames_in, "lines": lines.count, "lost": lost_total})
    return {"active_at_s": active_at, "frames": rovers.frames_in, "lines": lines.count, "lost": lost_total,
            "fleet": fleet}


def test_5000_rovers_come_up_within_a_minute_without_losing_any(bringup):
    assert bringup["active_at_s"] is not None and bringup["active_at_s"] < 60.0, bringup
    # answers queued behind the bring-up never make a rover LOST: only three heartbeats lost in a row do
    # (2 % loss: ~1 expected in this run); without pacing every rover goes LOST
    assert bringup["lost"] <= 5, bringup


def test_requests_stay_within_a_quarter_above_one_round(bringup):
    """One round: 4 streams + 13 parameters + GUIDED + arm per rover. Retries ask only what is missing
    (the 5 parameters the vehicles do not have: 3 times at most)."""
    one_round = N * (STREAMS + N_PARAMS + 2)
    assert bringup["frames"] <= 1.25 * one_round, (bringup["frames"], one_round)


def test_log_lines_are_per_fleet_not_per_rover(bringup):
    assert bringup["lines"] <= 500, bringup["lines"]  # old: one INFO line per rover and transition (> 20,000)


# ------------------------------------------------------------ the pacing's parts, one by one

def _one_rover_fleet(**pacing):
    from gcs.fleet.pacing import PacingParams

    slots = [RoverSlot("r0", 1, "zenoh://b0/1?host=b0", "b0")]
    return Fleet(slots, controller=None, path=None, ref_lead=0.0, v_d=1.0, limit=None, frame=FRAME,
                 params=FleetParams(lost_timeout_s=30.0, retry_s=1.0, stale_timeout_s=None,
                                    pacing=PacingParams(**pacing)))


def _hb(mode=0, base=0):
    return Heartbeat(1, 1, P.MAV_TYPE_GROUND_ROVER, P.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, 4)


def test_a_rover_that_never_answers_backs_off_exponentially_with_seeded_jitter():
    def retry_times(seed):
        f = _one_rover_fleet(seed=seed)
        assert [s.action for s in f.on_event(0, _hb(), 0.0)] == [Action.REQUEST_STREAMS]  # at once
        out, t = [], 0.0
        while len(out) < 6:
            t = round(t + 0.1, 1)
            f.on_event(0, _hb(), t)  # heartbeats, but no answer to the requests
            if any(s.action is Action.REQUEST_STREAMS for s in f.supervise(t)):
                out.append(t)
        return np.diff([0.0] + out)

    gaps = retry_times(1)
    low = np.array([1, 2, 4, 8, 8, 8], dtype=float)
    assert np.all(gaps >= low - 1e-9) and np.all(gaps <= 1.25 * low + 0.1 + 1e-9), gaps
    np.testing.assert_array_equal(gaps, retry_times(1))  # deterministic for a seed
    assert not np.array_equal(gaps, retry_times(2))


def test_a_retry_asks_only_the_parameters_not_answered_and_each_at_most_param_tries_times():
    from gcs.fleet.vehicle import REQUESTED

    f = _one_rover_fleet(param_tries=2)
    first = f.on_event(0, _hb(), 0.0)
    assert first[0].params is None  # a fresh bring-up asks all of them
    for name in ("MAV_SYSID", "FS_GCS_ENABLE"):
        f.on_event(0, ParamValue(1, 1, name, 1.0, 9, 100, 0), 0.2)
    t, asked = 0.0, []
    while len(asked) < 3:
        t = round(t + 0.1, 1)
        f.on_event(0, _hb(), t)
        asked += [s.params for s in f.supervise(t) if s.action is Action.REQUEST_STREAMS]
    missing = tuple(n for n in REQUESTED if n not in ("MAV_SYSID", "SYSID_THISMAV", "FS_GCS_ENABLE"))
    assert asked == [missing, (), ()]  # the old name answered by the new one; twice in all, then no more


def test_the_queue_serves_rover_hosts_round_robin():
    from gcs.fleet.pacing import Pacer, PacingParams

    pacer = Pacer([0] * 100 + [1] * 2, PacingParams(frames_per_tick=10))
    granted = [i for i in range(102) if pacer.want(i)]
    assert granted == list(range(10))  # the first tick's tokens
    pacer.refill()
    assert pacer.release() == [10, 100, 11, 101, 12, 13, 14, 15, 16, 17]  # host 1 is not behind host 0's 90


def test_rover_alarm_lines_share_the_fleet_budget_and_the_router_alarm_never_does(caplog):
    from gcs.fleet.alarms import Alarms
    from gcs.fleet.pacing import LineBudget

    alarms = Alarms([f"r{i}" for i in range(5)], [True] * 5, lines=LineBudget(2))
    with caplog.at_level(logging.DEBUG, logger="gcs.fleet.alarms"):
        for i in range(5):
            alarms.set(f"lost{i}", f"r{i}", "LOST", 1.0)
        alarms.set("router", "router", "Zenoh router lost", 1.0)
    loud = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert loud == ["ALARM r0: LOST (since t=1.0 s fleet clock)", "ALARM r1: LOST (since t=1.0 s fleet clock)",
                    "ALARM router: Zenoh router lost (since t=1.0 s fleet clock)"]
    assert len(alarms.alarms()) == 6  # the status lists every one
