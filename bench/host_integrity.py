"""Do rover-host samples keep their bytes through a router while processes stall? (docs/host-backlog.md)

    python bench/host_integrity.py [--stall sub|router|pubs|all] [--hosts 4] [--seconds 60]

A Zenoh router (python -m gcs.io.router --insecure, on a free loopback port), ``--hosts`` publisher
processes putting host-frames/2 samples of 250 records (per record 40..720 bytes: a tick, a reply
backlog, a big backlog: 10 to 180 kB, most of them fragmented by Zenoh) with congestion control BLOCK
as the sims do, and one subscriber taking them out of a Zenoh FIFO as `gcs run` does. The processes
named by ``--stall`` are SIGSTOPped for 2, 7, 12 and 4 s (longer than zenoh's 5 s wait_before_close:
the router closes their transports, "Unable to push non droppable network message ... Closing
transport!", as in the 5000-rover runs of session 4). Every record carries its own sysid in each byte,
so a record holding another rover's bytes is counted even if the sample's CRC-32 matched. Ends with
one JSON line: samples sent and received, corrupted (CRC-32 mismatch), malformed, misattributed records.
Every process it starts is killed in ``finally``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
KEY = "fleet/integrity/host/{}/mavlink/up"
STALLS = ((5.0, 2.0), (12.0, 7.0), (25.0, 12.0), (42.0, 4.0))  # (at s, for s) after the publishers start


def _publisher(ep: str, host: int, seconds: float) -> None:
    import zenoh

    from fleetbase.zenoh_session import open_zenoh
    from protocols import hostwire

    s = open_zenoh("client", [ep], [], 20.0)
    pub = s.declare_publisher(KEY.format(f"h{host}"), congestion_control=zenoh.CongestionControl.BLOCK)
    rng = np.random.default_rng(host)
    ids = list(range(1, 251))
    end, sent = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        per = int(rng.choice([60, 300, 700]))
        pub.put(hostwire.pack(ids, [bytes([i]) * int(per + rng.integers(-20, 20)) for i in ids]))
        sent += 1
        time.sleep(0.02)
    print(json.dumps({"sent": sent}), flush=True)
    s.close()


def _subscriber(ep: str, seconds: float) -> None:
    import zenoh

    from fleetbase.zenoh_session import open_zenoh
    from protocols import hostwire

    s = open_zenoh("client", [ep], [], 20.0)
    sub = s.declare_subscriber(KEY.format("*"), zenoh.handlers.FifoChannel(1 << 16))
    c = {"received": 0, "corrupted": 0, "malformed": 0, "misattributed": 0}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        x = sub.try_recv()
        if x is None:
            time.sleep(0.002)
            continue
        c["received"] += 1
        try:
            ids, datas = hostwire.unpack(x.payload.to_bytes())
        except hostwire.CorruptSample:
            c["corrupted"] += 1
            continue
        except ValueError:
            c["malformed"] += 1
            continue
        c["misattributed"] += sum(1 for i, d in zip(ids.tolist(), datas) if d.count(i) != len(d))
    print(json.dumps(c), flush=True)
    os._exit(0)  # (the session's close may wait on a transport the router closed)


def _run(a) -> dict:
    from fleetbase.ports import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    me = [sys.executable, __file__]
    procs: list[subprocess.Popen] = []
    try:
        router = subprocess.Popen([sys.executable, "-m", "gcs.io.router", "--insecure", "--listen", ep,
                                   "--log-level", "WARNING"], cwd=ROOT, stderr=subprocess.DEVNULL)
        procs.append(router)
        time.sleep(2.0)
        sub = subprocess.Popen([*me, "--role", "sub", "--ep", ep, "--seconds", str(a.seconds + 15)], cwd=ROOT,
                               stdout=subprocess.PIPE, text=True, stderr=subprocess.DEVNULL)
        procs.append(sub)
        time.sleep(2.0)
        pubs = [subprocess.Popen([*me, "--role", "pub", "--ep", ep, "--host", str(k), "--seconds", str(a.seconds)],
                                 cwd=ROOT, stdout=subprocess.PIPE, text=True, stderr=subprocess.DEVNULL)
                for k in range(a.hosts)]
        procs += pubs
        target = {"sub": [sub], "router": [router], "pubs": pubs[: max(1, a.hosts // 2)],
                  "all": [router, sub, *pubs]}[a.stall]
        t0 = time.monotonic()
        for at, length in STALLS:
            if at + length > a.seconds:
                break
            time.sleep(max(0.0, t0 + at - time.monotonic()))
            for p in target:
                os.kill(p.pid, signal.SIGSTOP)
            time.sleep(length)
            for p in target:
                os.kill(p.pid, signal.SIGCONT)
        sent = sum(json.loads(p.communicate(timeout=a.seconds + 60)[0].strip().splitlines()[-1])["sent"] for p in pubs)
        got = json.loads(sub.communicate(timeout=a.seconds + 60)[0].strip().splitlines()[-1])
        return {"stall": a.stall, "hosts": a.hosts, "sent": sent, **got}
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--stall", choices=("sub", "router", "pubs", "all"), default="sub")
    p.add_argument("--hosts", type=int, default=4)
    p.add_argument("--seconds", type=float, default=60.0, help="publishing time (the stalls are within it)")
    p.add_argument("--role", choices=("pub", "sub"), help=argparse.SUPPRESS)
    p.add_argument("--ep", help=argparse.SUPPRESS)
    p.add_argument("--host", type=int, default=0, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.role == "pub":
        _publisher(a.ep, a.host, a.seconds)
        return 0
    if a.role == "sub":
        _subscriber(a.ep, a.seconds)
        return 0
    print(json.dumps(_run(a)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
