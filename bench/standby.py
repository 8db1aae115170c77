"""Hot standby, measured over many takeovers: how long the rovers go without a setpoint.

    python bench/standby.py                      # 4 SIGKILL + 4 hang (SIGSTOP) takeovers, ~2.5 min
    python bench/standby.py --cycles 2 --kind kill
    python bench/standby.py --netns              # across network namespaces (root): SIGKILL, link cuts

The bed of tests/test_standby.py (tests/standby_bed.py: a secured Zenoh router, three simulated
rovers, two `gcs run` with one config and [standby] takeover_s), on an arc so the formation
error is not trivially zero. Each cycle: a baseline window of --window-s, then the fault on the
active ground station: ``kill`` (SIGKILL; the killed one is restarted and comes back as standby)
or ``hang`` (SIGSTOP until the other has taken over, then SIGCONT: it must step down). Measured
per takeover: the fault -> first status of the new active, the longest gap between two setpoints
each rover accepted (its receipts) around it, the formation RMS (slot error, world units) in the
window after the fault against the same run's baseline windows. At the end the rovers' own
counters: setpoint timeouts (3 s without a setpoint: the rover stops) and fence drops. Prints one
JSON line last.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from fleetbase.ports import free_port  # noqa: E402
from gcs.commands.demo import stop_process  # noqa: E402
from gcs.io.secrets import init_secrets  # noqa: E402
from tests.helpers import wait_for  # noqa: E402
from tests.standby_bed import FLEET, SCENARIO, Bed, Statuses, kill, receipt_gaps  # noqa: E402

ARC = SCENARIO.replace('kind = "line"\nstart = [0.0, 0.0]\nheading_deg = 0.0',
                       'kind = "arc"\ncenter = [0.0, 300.0]\nradius = 300.0\nstart_angle_deg = -90.0\ndirection = "ccw"')


def one_takeover(bed: Bed, st: Statuses, procs: dict, logs: dict, active: str, kind: str, window_s: float,
                 n: int) -> dict:
    """The fault ``kind`` on ``active``; returns the measurements and leaves two ground stations up."""
    other = "b" if active == "a" else "a"
    downs = bed.procs.log(logs[active]).count("steps down")
    time.sleep(window_s)  # baseline window
    t0 = time.monotonic()
    if kind == "kill":
        kill(procs[active])
    else:
        procs[active].send_signal(signal.SIGSTOP)
    try:
        t1, _ = wait_for(lambda: st.active(f"gcs-{other}", t0), 15.0, f"gcs-{other} active")
        time.sleep(window_s)  # window after the fault
    finally:
        if kind == "hang":
            procs[active].send_signal(signal.SIGCONT)
    if kind == "kill":
        procs[active] = bed.gcs(active, run=n)
        logs[active] = log = f"gcs-{active}-{n}"
        wait_for(lambda: "waiting" in bed.procs.log(log), 120.0, f"{log} back as standby")
    else:
        log = logs[active]
        wait_for(lambda: bed.procs.log(log).count("steps down") > downs, 15.0, f"{log} steps down")
    time.sleep(1.5)
    return {"kind": kind, "takeover_s": t1 - t0, "gap_s": max(receipt_gaps(bed.receipts, t0 - 1.0, t1 + 1.0).values()),
            "rms_before": st.rms(t0 - window_s, t0), "rms_after": st.rms(t0, t0 + window_s), "next": other}


def run(a, work: Path) -> dict:
    secrets = work / "secrets"
    init_secrets(secrets, [FLEET], {"sim": (1, 2, 3)})
    ep = f"tls/127.0.0.1:{free_port()}"
    with ExitStack() as stack:
        bed = Bed(work, secrets, stack, ep, {"a": ep, "b": ep}, scenario=ARC, takeover_s=a.takeover_s)
        logs = {"a": "gcs-a-0", "b": "gcs-b-0"}
        bed.procs.router(ep, secrets)
        rovers = bed.rovers()
        st = Statuses(bed.watch_status())
        procs = {"a": bed.gcs("a")}
        wait_for(lambda: st.active("gcs-a"), 180.0, "gcs-a active")
        procs["b"] = bed.gcs("b")
        wait_for(lambda: "waiting" in bed.procs.log("gcs-b-0"), 120.0, "gcs-b standby")
        kinds = ["kill", "hang"] if a.kind == "both" else [a.kind]
        active, out, n = "a", [], 0
        for _ in range(a.cycles):
            for kind in kinds:
                n += 1
                r = one_takeover(bed, st, procs, logs, active, kind, a.window_s, n)
                active = r.pop("next")
                out.append(r)
                print(f"{kind:4s} takeover {r['takeover_s']:.3f} s, max setpoint gap {r['gap_s']:.3f} s, "
                      f"RMS {r['rms_before']:.3f} -> {r['rms_after']:.3f}", file=sys.stderr)
        time.sleep(1.2)
        stop_process(rovers)
        m = re.search(r"setpoint timeouts (\d+); fence (\{.*\})", bed.procs.log("rovers"))
        timeouts, fence = (int(m.group(1)), json.loads(m.group(2).replace("'", '"'))) if m else (None, None)
    res = {"bench": "standby", "takeover_s_cfg": a.takeover_s, "rover_setpoint_timeout_s": 3.0,
           "rover_setpoint_timeouts": timeouts, "fence": fence}
    for kind in kinds:
        rs = [r for r in out if r["kind"] == kind]
        before = float(np.nanmean([r["rms_before"] for r in rs]))
        after = float(np.nanmean([r["rms_after"] for r in rs]))
        res[kind] = {"n": len(rs), "takeover_s_median": round(float(np.median([r["takeover_s"] for r in rs])), 3),
                     "takeover_s_max": round(max(r["takeover_s"] for r in rs), 3),
                     "max_setpoint_gap_s": round(max(r["gap_s"] for r in rs), 3),
                     "rms_baseline": round(before, 4), "rms_takeover": round(after, 4),
                     "rms_ratio": round(after / before, 3) if before > 0 else None}
    return res


def run_netns(a, work: Path) -> dict:
    """The same across the network-namespace bed (tests/netns.py, tests/netns_standby.py): the two
    ground stations on hosts gcs and gcs2, each with its own router; 3 sim rovers on host rovers,
    whose links pass 50 +- 10 ms of delay; the watcher on host watch. Per cycle: SIGKILL of the
    active (restarted: back as standby), the active host's link cut for --cut-s (its process runs on;
    on the repair it steps down), and a cut shorter than the mesh's 1.5 s lease (--short-cut-s: the
    links survive it, the old active's samples reach the rovers before it hears the new one: fenced)."""
    import threading

    from tests import netns, netns_standby

    sys.path.insert(0, str(ROOT / "bench"))
    from netstall import ThreadSampler, pos_gaps  # the rover router's blocked threads, the rover site's view

    with ExitStack() as stack:
        bed, procs, secrets = netns.bed_with_secrets(stack, work, netns_standby.HOSTS)
        mesh = netns.Mesh(bed, procs, secrets, work, delay=(50, 10))
        mesh.start(plain_gcs=False)
        pair = netns_standby.Pair(mesh, takeover_s=a.takeover_s)
        pair.take_fleet()
        stop = threading.Event()
        stack.callback(stop.set)
        threads = ThreadSampler(mesh.routers["rovers"].pid, work / "threads-router-rovers.log", stop)
        out = []
        for _ in range(a.cycles):
            for kind, fault in (("kill", lambda: pair.kill_case(a.window_s)),
                                ("cut", lambda: pair.cut_case(a.cut_s, a.window_s)),
                                ("short_cut", lambda: pair.cut_case(a.short_cut_s, a.window_s))):
                r = fault()
                if "t_cut" in r:  # a host cut: did the rover site keep hearing its own rovers (stall b)?
                    r |= {"rover_site": pos_gaps(mesh.rover_probe, r["t_cut"], r["t_rep"] + 2.0)}
                    r |= threads.closing(r["t_cut"], r["t_rep"] + 1.0)
                out.append({"kind": kind, **r})
                print(kind, json.dumps(r), file=sys.stderr, flush=True)
        split = [pair.split_case(a.split_s) for _ in range(a.cycles if a.split_s > 0 else 0)]
        for r in split:
            print("split", json.dumps(r), file=sys.stderr, flush=True)
        counts = netns_standby.fence_counts(mesh)
    res = {"bench": "standby_netns", "split": split, "takeover_s_cfg": a.takeover_s, "delay_ms": [50, 10], "cut_s": a.cut_s,
           "short_cut_s": a.short_cut_s, "rover_setpoint_timeout_s": 3.0,
           "rover_setpoint_timeouts": counts["setpoint_timeouts"], "fence": counts["fence"]}
    for kind in ("kill", "cut", "short_cut"):
        rs = [r for r in out if r["kind"] == kind]
        ratio = [r["rms_takeover"] / r["rms_before"] for r in rs if r["rms_takeover"] and r["rms_before"]]
        res[kind] = {"n": len(rs), "takeover_s": [r["takeover_s"] for r in rs],
                     "max_setpoint_gap_s": max(r["max_setpoint_gap_s"] for r in rs),
                     "rover_timeouts": sum(r["rover_timeouts"] for r in rs),
                     "rms_before": [r["rms_before"] for r in rs], "rms_takeover": [r["rms_takeover"] for r in rs],
                     "rms_ratio_median": round(float(np.median(ratio)), 3) if ratio else None,
                     "extra_role_changes": [r["extra_role_changes"] for r in rs]}
        if kind == "kill":
            res[kind]["returned_as_standby"] = sum(r["returned_as_standby"] for r in rs)
        else:
            res[kind]["stepped_down_after_repair_s"] = [r["stepped_down_after_repair_s"] for r in rs]
            res[kind]["rover_site_gap_max_s"] = [r["rover_site"]["gap_max_s"] for r in rs]
            res[kind]["closing_threads_max"] = [r["closing_threads_max"] for r in rs]
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=int, default=4)
    p.add_argument("--kind", choices=("kill", "hang", "both"), default="both")
    p.add_argument("--takeover-s", type=float, default=1.0)
    p.add_argument("--window-s", type=float, default=3.0)
    p.add_argument("--work", type=Path, default=None, help="keep logs here (default: a temporary directory)")
    p.add_argument("--netns", action="store_true", help="across network namespaces (root; tests/netns.py)")
    p.add_argument("--cut-s", type=float, default=4.0, help="--netns: the active host's link cut")
    p.add_argument("--short-cut-s", type=float, default=1.3, help="--netns: a cut shorter than the 1.5 s lease")
    p.add_argument("--split-s", type=float, default=5.0,
                   help="--netns: the two GCS hosts cut from each other only, this long, per cycle (0: not)")
    a = p.parse_args(argv)
    if a.netns:
        from tests import netns

        reason = netns.skip_reason() or (netns.ensure_nft() if a.split_s > 0 else None)
        if reason:
            print(json.dumps({"bench": "standby_netns", "skipped": reason}))
            return 0
    go = run_netns if a.netns else run
    if a.work is not None:
        a.work.mkdir(parents=True, exist_ok=True)
        res = go(a, a.work)
    else:
        with tempfile.TemporaryDirectory(prefix="standby-") as d:
            res = go(a, Path(d))
    print(json.dumps(res))
    return 0 if res["rover_setpoint_timeouts"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
