"""What one Zenoh sample costs the GCS process in Python: a loopback pair of peer sessions
(127.0.0.1, multicast scouting off), 1000 declared BLOCK publishers (one per rover key) and one
wildcard FIFO subscriber, as `gcs run` receives (fleetbase.zenoh_fleet._KeyFifo.take: try_recv,
key string, slot lookup, to_bytes) and sends (one put per rover). CPU time of this process (Zenoh's
threads of both sessions included in the put figure), interleaved rounds.

    python bench/zenoh_sample_cost.py            # 1000 keys, 10 rounds

Ends with one JSON line: us per put and per sample taken (medians over the rounds).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv=None) -> int:
    import zenoh

    from fleetbase.ports import free_port
    from fleetbase.zenoh_session import open_zenoh

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--keys", type=int, default=1000)
    p.add_argument("--rounds", type=int, default=10)
    a = p.parse_args(argv)
    port = free_port()
    tx = open_zenoh("peer", listen=[f"tcp/127.0.0.1:{port}"])  # the project's session policy (fleetbase.zenoh_session)
    rx = open_zenoh("peer", connect=[f"tcp/127.0.0.1:{port}"])
    try:
        time.sleep(1.0)
        sub = rx.declare_subscriber("bench/rover/*/up", zenoh.handlers.FifoChannel(1 << 16))
        pubs = [tx.declare_publisher(f"bench/rover/{i}/up", congestion_control=zenoh.CongestionControl.BLOCK)
                for i in range(a.keys)]
        slots = {f"bench/rover/{i}/up": i for i in range(a.keys)}
        time.sleep(1.0)
        payload = bytes(40)  # a GLOBAL_POSITION_INT frame
        put_us, take_us = [], []
        for _ in range(a.rounds):
            c0 = time.process_time()
            for pub in pubs:
                pub.put(payload)
            put_us.append(1e6 * (time.process_time() - c0) / a.keys)
            time.sleep(0.3)
            c0, got, recv = time.process_time(), 0, sub.try_recv
            while (s := recv()) is not None:
                slots.get(str(s.key_expr))
                s.payload.to_bytes()
                got += 1
            take_us.append(1e6 * (time.process_time() - c0) / max(got, 1))
        print(json.dumps({"bench": "zenoh_sample_cost", "keys": a.keys, "rounds": a.rounds,
                          "us_per_put": round(float(np.median(put_us)), 2),
                          "us_per_sample_taken": round(float(np.median(take_us)), 2)}))
    finally:
        rx.close()
        tx.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
