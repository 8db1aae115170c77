"""The cost of one fleet status in `gcs run` at 1000 rovers: before (fleet-status/1, one JSON object
per rover: ``Station.status`` + ``keys.encode_status``) and after (fleet-status/2, the rovers
column-wise, built from the fleet's arrays: ``Station.status(compact=True)``), in the same run, on
the same fleet, with the cyclic collector paused as the service does.

    python bench/status_cost.py                  # 1000 rovers, 60 builds each, interleaved
    python bench/status_cost.py --rovers 200 --builds 100

The fleet: every rover ACTIVE with a pose, heartbeats, link counters (a Station with one codec per
link), a few held / lost / without a pose. Prints one JSON line: median and p90 ms of build and
encode per schema, payload bytes, the after / before ratios, and the reader's decode cost
(``keys.check_status_schema``, which gives fleet-status/2 back as fleet-status/1 reads it).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import time

import numpy as np


def make_station(n: int):
    from gcs.control.path import LinePath
    from gcs.fleet import core
    from gcs.fleet.core import Fleet, RoverSlot
    from gcs.station import Station
    from protocols.frames import WorldFrame

    slots = [RoverSlot(f"r{i}", i % 250 + 1, f"zenoh://f{i // 250}/{i % 250 + 1}", f"f{i // 250}") for i in range(n)]
    fleet = Fleet(slots, controller=None, path=LinePath(0, 0, 0), ref_lead=0, v_d=1, limit=None,
                  frame=WorldFrame(47.4, 8.5, 0, 1))
    rng = np.random.default_rng(1)
    fleet.phase[:] = core._CODE[core.Phase.ACTIVE]
    fleet.phase[::97] = core._CODE[core.Phase.HELD]
    fleet.phase[5::211] = core._CODE[core.Phase.LOST]
    fleet.have_pose[:] = True
    fleet.have_pose[3::101] = False
    fleet.x[:], fleet.y[:] = rng.uniform(0, 1000, n), rng.uniform(0, 1000, n)
    fleet.th[:], fleet.v[:] = rng.uniform(-math.pi, math.pi, n), rng.uniform(0, 5, n)
    fleet.pose_s[:] = 99.9 - rng.uniform(0, 0.2, n)
    fleet.last_heartbeat_s[:] = 99.9 - rng.uniform(0, 1, n)
    fleet.mode[:], fleet.armed[:] = 15, True
    return Station(fleet, [True] * n)


def measure(station, n_builds: int) -> dict:
    from protocols import keys

    link_state = {i: "up" for i in range(station.fleet.n)}
    times = {False: [], True: []}
    sizes = {}
    payloads = {}
    was = gc.isenabled()
    gc.disable()
    try:
        for k in range(n_builds):
            for compact in (False, True):  # interleaved: the same machine load for both
                t0 = time.perf_counter()
                st = station.status(100.0 + 0.1 * k, link_state, compact)
                t1 = time.perf_counter()
                b = keys.encode_status(st, compact)
                t2 = time.perf_counter()
                times[compact].append((t1 - t0, t2 - t1))
                sizes[compact], payloads[compact] = len(b), b
    finally:
        if was:
            gc.enable()
    dec = {}
    for compact, b in payloads.items():
        t0 = time.perf_counter()
        keys.check_status_schema(b)
        dec[compact] = (time.perf_counter() - t0) * 1000
    out = {}
    for compact, name in ((False, "before"), (True, "after")):
        a = np.array(times[compact]) * 1000
        total = a.sum(axis=1)
        out[name] = {"schema": "fleet-status/2" if compact else "fleet-status/1",
                     "build_ms_median": round(float(np.median(a[:, 0])), 3),
                     "encode_ms_median": round(float(np.median(a[:, 1])), 3),
                     "total_ms_median": round(float(np.median(total)), 3),
                     "total_ms_p90": round(float(np.percentile(total, 90)), 3),
                     "bytes": sizes[compact], "reader_decode_ms": round(dec[compact], 3)}
    b, a = out["before"], out["after"]
    out["ratio_total_after_over_before"] = round(a["total_ms_median"] / b["total_ms_median"], 3)
    out["ratio_bytes_after_over_before"] = round(a["bytes"] / b["bytes"], 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rovers", type=int, default=1000)
    ap.add_argument("--builds", type=int, default=60)
    a = ap.parse_args()
    res = measure(make_station(a.rovers), a.builds)
    print(json.dumps({"bench": "status_cost", "rovers": a.rovers, "builds": a.builds, **res}))


if __name__ == "__main__":
    main()
