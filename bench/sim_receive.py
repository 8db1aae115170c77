"""The sims' receive path per setpoint at 250 rovers (one sim process of bench/fleet_scale.py):
one by one (``RoverFleet.receive``, the codec's fast path) vs the whole inbox at once
(``sim.rover_batch.receive_many``), CPU time, interleaved rounds, same run.

    python bench/sim_receive.py                 # 250 rovers, 40 rounds
    python bench/sim_receive.py --signed

Also the sims' tick (physics + telemetry) with the positions packed at once or one by one.
Ends with one JSON line: us CPU per setpoint / per rover-tick for each path, the ratios batch / one by one.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from protocols import profile as P
from protocols.codec import Signing
from protocols.codec.batch import pack_setpoints
from protocols.codec.mavcodec import MavCodec
from sim.rover_batch import receive_many
from sim.rover_endpoint import RoverFleet

KEY = bytes(range(1, 33))


def fleet(n: int, signed: bool) -> RoverFleet:
    f = RoverFleet(list(range(1, n + 1)), [(3.0 * i, 0.0, 0.0) for i in range(n)], now_s=0.0,
                   signing_key=KEY if signed else None)
    f.mode[:], f.armed[:] = int(P.RoverMode.GUIDED), True
    return f


def tick_cost(n: int, rounds: int, signed: bool) -> dict:
    """CPU us per rover of RoverFleet.tick (physics + telemetry, GLOBAL_POSITION_INT at 10 Hz as the
    GCS requests it), the positions packed at once (sim.rover_batch.position_frames) or one by one."""
    import sim.rover_endpoint as ep

    real, t = ep.position_frames, {"one_by_one": 0.0, "batch": 0.0}
    fleets = {}
    for name in t:
        f = fleet(n, signed)
        f.interval_s[:, 1] = 0.1
        f.has_target[:], f.target_v[:], f.last_setpoint_s[:] = True, 1.0, 1e9
        fleets[name] = f
    try:
        for k in range(rounds):  # interleaved
            for name, f in fleets.items():
                ep.position_frames = real if name == "batch" else (lambda *a, **kw: {})
                c0 = time.process_time()
                f.tick(0.1 * (k + 1))
                t[name] += time.process_time() - c0
    finally:
        ep.position_frames = real
    return {k: round(1e6 * v / (n * rounds), 3) for k, v in t.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rovers", type=int, default=250)
    p.add_argument("--rounds", type=int, default=40)
    p.add_argument("--signed", action="store_true")
    a = p.parse_args(argv)
    n = a.rovers
    sg = Signing(KEY, timestamp=1) if a.signed else None
    gcs = [MavCodec(system_id=P.GCS_SYSTEM_ID, component_id=P.GCS_COMPONENT_ID, signing=sg) for _ in range(n)]
    sysids = list(range(1, n + 1))
    rng = np.random.default_rng(1)
    one, many = fleet(n, a.signed), fleet(n, a.signed)
    t = {"one_by_one": 0.0, "batch": 0.0}
    for k in range(a.rounds):
        datas = pack_setpoints(gcs, sysids, rng.uniform(-5, 5, n), rng.uniform(-1, 1, n), 100 * k)
        now_s = 0.1 * (k + 1)
        c0 = time.process_time()
        for s, d in zip(sysids, datas):
            one.receive(d, now_s, via=s)
        c1 = time.process_time()
        receive_many(many, sysids, datas, now_s)
        c2 = time.process_time()
        t["one_by_one"] += c1 - c0
        t["batch"] += c2 - c1
    assert np.array_equal(one.target_v, many.target_v) and one.stats == many.stats
    us = {k: round(1e6 * v / (n * a.rounds), 3) for k, v in t.items()}
    tick = tick_cost(n, a.rounds, a.signed)
    print(json.dumps({"bench": "sim_receive", "rovers": n, "rounds": a.rounds, "signed": a.signed,
                      "us_per_setpoint": us, "ratio_batch_over_one_by_one": round(us["batch"] / us["one_by_one"], 3),
                      "tick_us_per_rover": tick,
                      "ratio_tick_batch_over_one_by_one": round(tick["batch"] / tick["one_by_one"], 3)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
