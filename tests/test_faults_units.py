"""Unit tests of the fault boundary and the bounded resources (issue 11): gcs.io.guard,
gcs.fleet.recording, gcs.io.tlog (rotation, cap, gaps), fleetbase.queues, the map state checks.
The real-process fault tests are tests/test_faults.py."""

from __future__ import annotations

import errno
import os
import queue
import signal
import subprocess
import sys
import textwrap
import tracemalloc

import numpy as np
import pytest

from fleetbase.queues import BoundedQueue
from gcs.fleet.recording import Recording
from gcs.io.guard import Guard
from gcs.io.tlog import TlogWriter, read_tlog

pytestmark = pytest.mark.faults

FRAME = bytes([0xFD, 9, 0, 0, 0, 1, 1, 0, 0, 0]) + bytes(9) + b"\x00\x00"  # a MAVLink 2 frame shape, 21 bytes


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# ------------------------------------------------------------------ guard

def test_guard_logs_once_per_kind_counts_alarms_backs_off_and_records_the_outage(caplog):
    clock, wall = Clock(), Clock()
    g = Guard(retry_min_s=1.0, retry_max_s=4.0, clock=clock, wall=wall)
    calls = []

    def save(fail):
        calls.append(fail)
        if fail:
            raise OSError(errno.ENOSPC, "No space left on device")
        return "saved"

    assert g.call("map.save", save, True) is None
    assert g.alarms()[0]["part"] == "map.save" and "No space left" in g.alarms()[0]["cause"]
    assert g.call("map.save", save, True) is None and len(calls) == 1      # backing off: skipped
    clock.t = 1.0
    g.call("map.save", save, True)                                          # retried, fails: backoff doubles
    clock.t = 2.5
    assert g.call("map.save", save, False) is None and len(calls) == 2     # 2 s backoff not over
    clock.t, wall.t = 3.0, 10.0
    assert g.call("map.save", save, False) == "saved"                       # works again: alarm closed
    assert g.alarms() == [] and g.outages_total == 1
    out = g.outages[0]
    assert out["part"] == "map.save" and out["errors"] == 2 and out["skipped"] == 2 and out["end_s"] == 10.0
    assert g.status()["errors"]["map.save"]["kinds"] == {"OSError[28]": 2}
    assert sum("map.save failed" in r.getMessage() for r in caplog.records) == 1   # logged once per kind


def test_guard_never_swallows_keyboard_interrupt_and_always_runs_shutdown_steps():
    clock = Clock()
    g = Guard(clock=clock)
    with pytest.raises(KeyboardInterrupt):
        g.call("status", lambda: (_ for _ in ()).throw(KeyboardInterrupt()))
    g.call("map", lambda: 1 / 0)
    assert g.call("map", lambda: "x") is None and g.call("map", lambda: "x", always=True) == "x"


# ------------------------------------------------------------------ recording

def test_recording_is_a_bounded_ring_that_reads_like_the_old_list():
    rec = Recording(capacity=100)
    r = 3
    for k in range(1000):
        x = np.full(r, float(k))
        rec.append(k * 0.1, x, x + 1, x + 2, x + 3, x + 4, float(k), -float(k))
    assert len(rec) == 100 and rec.dropped == 900
    t, x, y, th, v, w, rx, ry = rec.arrays()
    np.testing.assert_allclose(t, np.arange(900, 1000) * 0.1)              # oldest first: the last 100 ticks
    assert x.shape == (100, r) and x[0, 0] == 900 and w[-1, 0] == 1003 and rx[-1] == 999
    last = rec[-1]
    assert last[0] == pytest.approx(99.9) and last[1].tolist() == [999.0] * 3 and last[6:] == (999.0, -999.0)
    cols = list(zip(*rec))                                                  # the old readers' idiom
    assert len(cols) == 8 and len(cols[0]) == 100 and cols[0][0] == pytest.approx(90.0)


def test_recording_memory_stops_growing_when_full():
    rec = Recording(capacity=2000)
    x = np.zeros(50)
    for _ in range(2000):
        rec.append(0.0, x, x, x, x, x, 0.0, 0.0)
    tracemalloc.start()
    a = tracemalloc.take_snapshot()
    for _ in range(20000):
        rec.append(0.0, x, x, x, x, x, 0.0, 0.0)
    grown = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(a, "filename"))
    tracemalloc.stop()
    assert grown < 64 * 1024, f"{grown} bytes more after 20000 ticks into a full ring"   # a list: ~40 MB


def test_the_service_sizes_the_ring_from_limits():
    from gcs.io.limits import LimitsSettings, recording_ticks

    assert recording_ticks(LimitsSettings(recording_mib=1.0), 3) == (1 << 20) // (8 * 18)
    assert recording_ticks(LimitsSettings(recording_mib=64.0), 1000) == 64 * (1 << 20) // (8 * 5003)


# ------------------------------------------------------------------ tlog

def test_tlog_rotates_by_size_and_keeps_the_total_under_the_cap(tmp_path):
    path = tmp_path / "fleet.tlog"
    w = TlogWriter(path, segment_bytes=2000, total_bytes=6000, buffer_bytes=1)   # a write per call
    for k in range(1000):
        w.write([FRAME], 1.7e9 + k)
    w.close()
    segs = w.segments()
    assert w.rotations >= 10 and w.deleted >= 7
    assert sum(p.stat().st_size for _, p in segs) <= 6000 and path.stat().st_size <= 2000
    assert [k for k, _ in segs] == sorted(k for k, _ in segs)
    stamps = [ts for _, p in segs for ts, _ in read_tlog(p)] + [ts for ts, _ in read_tlog(path)]
    assert stamps == sorted(stamps) and stamps[-1] == int((1.7e9 + 999) * 1e6)   # every file reads, in order
    w2 = TlogWriter(path, segment_bytes=2000, total_bytes=6000)                   # a restart numbers on
    assert w2._k == segs[-1][0]
    w2.close()


def test_tlog_write_error_pauses_with_a_recorded_gap_and_resumes_in_a_new_segment(tmp_path, monkeypatch):
    import gcs.io.tlog as tl

    clock = Clock()
    faults, resumed = [], []
    path = tmp_path / "fleet.tlog"
    w = TlogWriter(path, buffer_bytes=1, retry_s=1.0, clock=clock, on_fault=faults.append,
                   on_resume=lambda: resumed.append(1))
    w.write([FRAME], 1.0)
    real_write = os.write
    full = {"on": True}

    def write(fd, data):
        if full["on"]:
            real_write(fd, bytes(data[:5]))          # half a record, then the disk is full
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_write(fd, data)

    monkeypatch.setattr(tl.os, "write", write)
    w.write([FRAME], 2.0)                            # never raises
    assert w.paused and len(faults) == 1 and w.frames_lost == 1
    w.write([FRAME, FRAME], 3.0)                     # within the backoff: dropped, counted
    assert w.frames_lost == 3 and len(faults) == 1
    full["on"] = False
    clock.t = 1.5
    w.write([FRAME], 4.0)
    assert not w.paused and resumed == [1] and w.gaps_total == 1
    gap = w.gaps[0]
    assert gap["frames_lost"] == 3 and "No space" in gap["cause"] and gap["end_s"] >= gap["start_s"]
    w.close()
    ((_, seg),) = w.segments()
    assert [ts for ts, _ in read_tlog(seg)] == [1_000_000]      # cut back to the last whole record
    assert [ts for ts, _ in read_tlog(path)] == [4_000_000]     # resumed in a new file


# ------------------------------------------------------------------ bounded queues

def test_bounded_queue_drops_and_counts_beyond_its_bound():
    dropped = []
    q = BoundedQueue(4, on_drop=dropped.append)
    assert [q.put(k) for k in range(10)] == [True] * 4 + [False] * 6
    assert q.dropped == 6 and dropped == [4, 5, 6, 7, 8, 9] and q.high_water == 4
    assert q.put("presence", essential=True) and q.qsize() == 5
    assert [q.get_nowait() for _ in range(5)] == [0, 1, 2, 3, "presence"]
    with pytest.raises(queue.Empty):
        q.get(timeout=0.01)
    assert q.status() == {"max": 4, "waiting": 0, "high_water": 5, "dropped": 6}


def test_the_map_publishers_query_queue_and_watcher_inboxes_are_bounded():
    from gcs.io import mapzenoh

    src = open(mapzenoh.__file__).read()
    assert "queue.Queue()" not in src and src.count("BoundedQueue(") >= 3


HANG = """
import os, queue, signal, sys, threading, time
sys.path.insert(0, {root!r})
from fleetbase.queues import BoundedQueue
q = {make}
signal.signal(signal.SIGUSR2, lambda *a: None)
def kill():
    for _ in range(300):
        time.sleep(0.003)
        os.kill(os.getpid(), signal.SIGUSR2)
threading.Thread(target=kill, daemon=True).start()
t0 = time.monotonic()
while time.monotonic() - t0 < 1.0:
    try:
        q.get(timeout=0.002)
    except queue.Empty:
        pass
print("done")
"""


@pytest.mark.parametrize("make, hangs", [("queue.SimpleQueue()", True), ("BoundedQueue(8)", False)])
def test_a_timed_get_interrupted_by_signals_returns(make, hangs):
    """The gcs run SIGTERM hang: CPython 3.11's SimpleQueue.get(timeout) parks forever when a signal
    handler runs during the wait (see fleetbase/queues.py); the service inbox no longer uses it."""
    if hangs and sys.version_info >= (3, 13):
        pytest.skip("SimpleQueue.get was rewritten in CPython 3.13 (parking lot): the old hang may not exist")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    code = textwrap.dedent(HANG.format(root=root, make=make))
    try:
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=3 if hangs else 30)
        hung = False
    except subprocess.TimeoutExpired:
        hung = True
    assert hung == hangs, r.stderr if not hung else "hung"
    if not hung:
        assert r.stdout.strip() == "done"


# ------------------------------------------------------------------ map state checks

def state(tmp_path, **change):
    from gcs.mapping import GridSpec, OccupancyMap
    from gcs.mapping.store import save_map

    m = OccupancyMap(GridSpec(40.0, 2.0))
    m.seq = 4
    p = tmp_path / "map.npz"
    save_map(p, m)
    if change:
        with np.load(p) as z:
            d = {k: z[k] for k in z.files} | change
        with open(p, "wb") as f:
            np.savez_compressed(f, **d)
    return p


@pytest.mark.parametrize("change, says", [
    ({"rock": np.full((20, 20), 7, np.uint8)}, "layer rock holds 7"),
    ({"swept": np.full((20, 20), 2, np.uint8)}, "layer swept holds 2"),
    ({"seq": np.int64(-5)}, "'seq' = -5"),
    ({"seq": np.float64(3.0)}, "'seq' must be one integer"),
    ({"rock_hits": np.zeros((20, 20), np.int32)}, "layer rock_hits has dtype int32"),
    ({"mine": np.zeros((20, 21), np.uint8)}, "layer mine has shape (20, 21)"),
    ({"cell_size_m": np.float64(-1.0)}, "bad grid"),
    ({"origin": np.array([0.0, np.nan])}, "'origin' must be 2 finite floats"),
    ({"rejected_keys": np.array(["a"]), "rejected_counts": np.array([-1])}, "counts >= 0"),
])
def test_load_map_validates_every_field(tmp_path, change, says):
    from gcs.mapping.store import MapStoreError, load_map

    with pytest.raises(MapStoreError, match="map.npz") as e:
        load_map(state(tmp_path, **change))
    assert says in str(e.value) and "\n" not in str(e.value)


def test_load_map_reads_its_own_files(tmp_path):
    from gcs.mapping.store import load_map

    assert load_map(state(tmp_path)).seq == 4


STUCK = """
import os, sys, threading
sys.path.insert(0, {root!r})
from gcs.io.shutdown import StopSignals
stop = threading.Event()
r, w = os.pipe()
with StopSignals(stop, grace_s=0.5):
    print("ready", flush=True)
    os.read(r, 1)  # blocks: after SIGTERM's handler it is retried (PEP 475), the loop never sees `stop`
"""


def test_a_process_stuck_after_sigterm_dumps_its_stacks_and_exits_3():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.Popen([sys.executable, "-c", textwrap.dedent(STUCK.format(root=root))], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "ready"
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 3, err
    assert "still running 0.5 s after SIGTERM" in err and "in <module>" in err  # the stuck line's stack
