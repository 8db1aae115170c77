"""The rover site going quiet inside itself during a cut of its link (issue 14, docs/multihost.md):
N cuts of the rover link in the netns bed, and for each whether the probe on host ``rovers`` (a
client of the rover site's own router) kept seeing the sim rovers' position reports (clients of the
SAME router) while the link was down. Ends with one JSON line.

    python bench/netstall.py --cuts 10 [--cut-s 6] [--loss-first] [--keep-linger] [--ss] [--zenoh-log debug]

Per cut: the longest gap between two position reports of any rover at the probe inside the cut
window (cut .. cut + --cut-s), the first report after the cut, the threads of the rover site's
router blocked in a lingering close() (its /proc stacks every 0.1 s; fleetbase.linger), the rovers'
own setpoint timeouts (their log), the GCS's STALE / LOST and the longest gap between two statuses
at the watcher (that path does not cross the rover site: a gap there longer than ``--quiet-s`` is the
machine stalling, counted in ``quiet_with_machine_stall``); with ``--ss`` a ``ss -tin`` snapshot of the rover site's TCP
sockets every 0.25 s (send queues towards the cut peers), with ``--zenoh-log`` the routers' zenoh
log at that level for zenoh_transport (RUST_LOG), both kept in ``--keep DIR``. A cut is "quiet"
when that gap is longer than ``--quiet-s`` (2 s; reports come every 0.1 s per rover).
``--loss-first``: 5 s of 5 % loss before the first cut, as tests/test_netns.py runs it.
Needs root (network namespaces).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests import netns  # noqa: E402


def _ss_sampler(bed, host: str, path: Path, stop: threading.Event) -> threading.Thread:
    """Every 0.25 s: ``ss -tin`` in ``host``'s namespace, stamped with the monotonic clock, to ``path``."""

    def run() -> None:
        with open(path, "w") as f:
            while not stop.wait(0.25):
                t = time.monotonic()
                try:
                    r = subprocess.run(bed.exec(host, ["ss", "-tinm"]), capture_output=True, text=True, timeout=10)
                except subprocess.TimeoutExpired:
                    continue
                f.write(f"=== t={t:.3f}..{time.monotonic():.3f}\n{r.stdout}")
                f.flush()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


class ThreadSampler:
    """Every 0.1 s: the kernel stack of every thread of process ``pid`` that is in neither an idle
    wait (futex, epoll) nor running, with its name (zenoh's runtimes: rx-N, tx-N, net-N, acc-N);
    kept (``samples``: (t, [(name, frames)])) and written to ``path``."""

    IDLE = ("futex_wait", "ep_poll", "do_epoll_wait", "do_sys_poll", "do_select", "hrtimer_nanosleep",
            "do_nanosleep", "exit_to_user_mode")

    def __init__(self, pid: int, path: Path, stop: threading.Event) -> None:
        self.pid, self.path, self.stop, self.samples = pid, path, stop, []
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        with open(self.path, "w") as f:
            while not self.stop.wait(0.1):
                t, rows = time.monotonic(), []
                for task in Path(f"/proc/{self.pid}/task").glob("*"):
                    try:
                        stack, name = (task / "stack").read_text(), (task / "comm").read_text().strip()
                    except OSError:
                        continue
                    frames = [ln.split("]", 1)[-1].strip().split("+")[0] for ln in stack.splitlines()]
                    if frames and not any(i in fr for fr in frames for i in self.IDLE):
                        rows.append((name, frames))
                self.samples.append((t, rows))
                if rows:
                    f.write(f"=== t={t:.3f}\n" + "".join(f"{n}: {' < '.join(fr[:6])}\n" for n, fr in rows))
                    f.flush()

    def closing(self, t0: float, t1: float) -> dict:
        """Between t0 and t1: the most threads at once in a lingering close() (sk_stream_wait_close),
        and for how long at least one was (s, at the sampling period)."""
        counts = [(t, sum("sk_stream_wait_close" in fr for _, frs in rows for fr in frs))
                  for t, rows in list(self.samples) if t0 <= t <= t1]
        return {"closing_threads_max": max((c for _, c in counts), default=0),
                "closing_s": round(0.1 * sum(1 for _, c in counts if c), 1)}


def pos_gaps(probe, t0: float, t1: float) -> dict:
    """The probe's position reports between t0 and t1: the longest gap of any rover (the window's
    ends count), the first report after t0, how many."""
    evs = [e for e in probe.since(t0, "pos") if e["t"] <= t1]
    gaps = []
    for s in netns.SYSIDS:
        ts = [e["t"] for e in evs if e["s"] == s]
        gaps.append(float(np.max(np.diff([t0, *ts, t1]))))
    return {"gap_max_s": round(max(gaps), 3), "reports": len(evs),
            "first_report_s": round(evs[0]["t"] - t0, 3) if evs else None}


def _gcs_probe(mesh) -> "netns.Probe":
    """A probe on host ``gcs`` (a client of the GCS site's router): every rover position that reaches
    the ground station's site, with the monotonic time (bench/resume_timeline.py)."""
    cmd = [sys.executable, "-m", "tests.netns", "probe", "--fleet", netns.FLEET, "--connect", mesh.local("gcs"),
           *[a for s in netns.SYSIDS for a in ("--sysid", s)], "--secrets", mesh.secrets, "--role", "operator"]
    probe = netns.Probe(mesh.run("gcs", "probe-gcs", cmd, stdout=subprocess.PIPE, text=True))
    netns._wait(lambda: probe.since(0.0, "pos"), 60, "positions at the GCS site's probe")
    return probe


def one_cut(mesh, cut_s: float, quiet_s: float, threads: ThreadSampler, host: str = "rovers") -> dict:
    r = mesh.cut_and_repair(cut_s, host=host)
    t_cut, t_rep = r["t_cut"], r["t_rep"]
    # the nominal window: `ip link set up` itself can take a second or more on a loaded machine
    out = pos_gaps(mesh.rover_probe, t_cut, t_cut + cut_s) | threads.closing(t_cut, t_rep + 1.0)
    out["status_gap_max_s"] = r["status_gap_max_s"]  # gcs -> watch does not cross the rover site
    out["quiet"] = out["gap_max_s"] > quiet_s
    # the watcher's statuses stalled too (meaningful when the cut is not on their path: host rovers)
    out["machine_stall"] = host == "rovers" and (r["status_gap_max_s"] or 0.0) > quiet_s
    out["t_cut"], out["t_rep"] = round(t_cut, 3), round(t_rep, 3)
    for k in ("stale_s", "lost_s", "stopped_s", "timeout_entry_first_s", "timeout_entry_s", "resumed_s"):
        v = r.get(k)
        out[k] = round(v, 3) if isinstance(v, float) else v
    out["timeouts_during_cut"] = r["timeouts_during_cut"]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cuts", type=int, default=10)
    p.add_argument("--cut-s", type=float, default=6.0)
    p.add_argument("--quiet-s", type=float, default=2.0)
    p.add_argument("--cut-host", default="rovers", choices=netns.HOSTS,
                   help="whose link to cut (gcs: the rover router loses one peer link, as in a hot-standby host cut)")
    p.add_argument("--loss-first", action="store_true")
    p.add_argument("--keep-linger", action="store_true", help="routers keep zenoh's 10 s SO_LINGER (before the fix)")
    p.add_argument("--ss", action="store_true", help="ss -tin in the rover namespace every 0.25 s")
    p.add_argument("--zenoh-log", default=None, help="RUST_LOG level for zenoh_transport in the routers")
    p.add_argument("--keep", type=Path, default=None, help="copy the logs here")
    p.add_argument("--arp-retrans-ms", type=int, default=None,
                   help="the hosts' net.ipv4.neigh.eth0.retrans_time_ms (Linux default 1000)")
    a = p.parse_args(argv)
    reason = netns.skip_reason()
    if reason:
        print(json.dumps({"bench": "netstall", "skipped": reason}))
        return 0
    if a.zenoh_log:  # only gcs.io.router turns zenoh's log on (RUST_LOG overrides its default)
        os.environ["RUST_LOG"] = f"warn,zenoh_transport={a.zenoh_log},zenoh::net::routing=info"
    cuts = []
    with TemporaryDirectory(prefix="netstall-") as tmp:
        tmp = Path(tmp)
        try:
            with ExitStack() as stack:
                bed, procs, secrets = netns.bed_with_secrets(stack, tmp, arp_retrans_ms=a.arp_retrans_ms)
                mesh = netns.Mesh(bed, procs, secrets, tmp, delay=(50, 10), keep_linger=a.keep_linger)
                mesh.start()
                mesh.wait_formation(120, "the fleet in formation")
                stop = threading.Event()
                threads = ThreadSampler(mesh.routers["rovers"].pid, tmp / "threads-router-rovers.log", stop)
                if a.ss:
                    _ss_sampler(bed, "rovers", tmp / "ss-rovers.log", stop)
                gcs_probe = _gcs_probe(mesh) if a.keep else None  # when rover data reaches the GCS site
                if a.loss_first and not netns.ensure_nft():
                    bed.loss("rovers", 5)
                    time.sleep(5.0)  # the length of the loss episode
                    bed.clear_loss("rovers")
                for i in range(a.cuts):
                    c = one_cut(mesh, a.cut_s, a.quiet_s, threads, a.cut_host)
                    print(f"cut {i + 1}", json.dumps(c), file=sys.stderr, flush=True)
                    if a.keep:
                        with open(tmp / "cuts.jsonl", "a") as f:
                            f.write(json.dumps(c) + "\n")
                    cuts.append(c)
                stop.set()
                if a.keep:
                    a.keep.mkdir(parents=True, exist_ok=True)
                    for name, pr in (("rovers", mesh.rover_probe), ("gcs", gcs_probe), ("watch", mesh.watch_probe)):
                        with pr.lock:
                            (a.keep / f"probe-{name}.jsonl").write_text("".join(json.dumps(e) + "\n"
                                                                                for e in pr.events))
        finally:
            if a.keep:
                a.keep.mkdir(parents=True, exist_ok=True)
                for f in [*tmp.glob("*.log"), *tmp.glob("cuts.jsonl")]:
                    shutil.copy(f, a.keep / f.name)
                offset = time.time() - time.monotonic()  # bench/resume_timeline.py: logs are wall clock, probes not
                (a.keep / "clock.json").write_text(json.dumps({"wall_minus_monotonic_s": offset}))
    quiet = sum(c["quiet"] for c in cuts)
    print(json.dumps({"bench": "netstall", "keep_linger": a.keep_linger, "cut_host": a.cut_host, "cuts": len(cuts),
                      "arp_retrans_ms": a.arp_retrans_ms,
                      "cut_s": a.cut_s,
                      "quiet": quiet, "quiet_with_machine_stall": sum(c["quiet"] and c["machine_stall"] for c in cuts),
                      "status_gap_max_s": [round(c["status_gap_max_s"] or 0.0, 2) for c in cuts],
                      "closing_threads_max": [c["closing_threads_max"] for c in cuts],
                      "closing_s": [c["closing_s"] for c in cuts],
                      "gap_max_s": [c["gap_max_s"] for c in cuts], "lost_s": [c["lost_s"] for c in cuts],
                      "resumed_s": [c["resumed_s"] for c in cuts]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
