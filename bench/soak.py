"""Accelerated soak of `gcs run`: is its memory flat over hours of fleet time?

    python bench/soak.py                                   # 200 rovers, time factor 20, 5 min wall
    python bench/soak.py --rovers 100 --wall-s 600 --png docs/soak-rss.png

A Zenoh router, one sim process per 250 rovers and `gcs run` (the formation grid of
bench/fleet_scale.py, a straight line, a .tlog that rotates at --tlog-segment-mib with a cap of
--tlog-total-mib) run at --time-factor for --wall-s wall seconds: the fleet clock covers
time_factor x wall-s (20 x 5 min = 100 min). Every --sample-s the GCS's resident set (VmRSS,
/proc/<pid>/status) is sampled, and the fleet status it publishes gives the bounded structures'
fill (recording ring, inbox, tlog). At the end `gcs run` gets SIGTERM (HOLD first) and must exit 0.

The RSS slope is a least-squares line over the samples after --settle-frac of the run (start-up,
bring-up and the recording ring filling up come first: the ring is preallocated lazily, doubling,
up to [limits] recording_mib), stated per hour of fleet time and per hour of wall time. Writes the
RSS curve as a PNG and prints, last, one JSON line. Every process it starts is ended in `finally`.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fleet_scale import GCS, ROOT, fleets, formation, scenario_toml, start, wait_ready  # noqa: E402

from fleetbase.ports import free_port  # noqa: E402

MIB = 1 << 20


def rss_mib(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def gcs_config(n: int, port: int, scenario: Path, factor: float, tlog: Path, a) -> str:
    head = f"""[fleet]
name = "soak"
scenario = "{scenario}"
tick_rate_hz = 10.0
time_factor = {factor}
status_rate_hz = 1.0
tlog = "{tlog}"

[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:{port}"]

[limits]
recording_mib = {a.recording_mib}
zenoh_fifo = {a.zenoh_fifo}
tlog_segment_mib = {a.tlog_segment_mib}
tlog_total_mib = {a.tlog_total_mib}

[[rovers]]
role = "leader"
url = "zenoh://b0/1"
"""
    parts, index = [head], 1
    for j, (fleet, count) in enumerate(fleets(n)):
        first, cnt = (2, count - 1) if j == 0 else (1, count)
        if cnt > 0:
            parts.append(f'\n[[rover_range]]\nfleet = "{fleet}"\nfirst_sysid = {first}\ncount = {cnt}\n'
                         f'role_prefix = "f"\nfirst_index = {index}\n')
            index += cnt
    return "".join(parts)


class StatusTap:
    """The last fleet status `gcs run` published (its bounds and counters)."""

    def __init__(self, port: int) -> None:
        from fleetbase.zenoh_session import open_zenoh
        from protocols import keys

        self.last: dict | None = None
        self.lock = threading.Lock()
        self.session = open_zenoh("client", [f"tcp/127.0.0.1:{port}"], (), 15.0)
        self.sub = self.session.declare_subscriber(keys.status("soak"), self._on)

    def _on(self, sample) -> None:
        from protocols import keys

        try:
            st = keys.check_status_schema(sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            self.last = st

    def get(self) -> dict | None:
        with self.lock:
            return self.last

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def slope(t_h: np.ndarray, y: np.ndarray) -> float:
    return float(np.polyfit(t_h, y, 1)[0]) if len(t_h) >= 3 else math.nan


def plot(samples: list[dict], settle_wall_s: float, fit: dict, a, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fleet_h = np.array([s["fleet_h"] for s in samples])
    rss = np.array([s["rss_mib"] for s in samples])
    wall = np.array([s["wall_s"] for s in samples])
    fig, ax = plt.subplots(figsize=(8, 4.2))
    ax.plot(fleet_h, rss, ".-", ms=3, lw=1, label="gcs run RSS")
    keep = wall >= settle_wall_s
    if keep.sum() >= 3:
        p = np.polyfit(fleet_h[keep], rss[keep], 1)
        ax.plot(fleet_h[keep], np.polyval(p, fleet_h[keep]), "r--", lw=1.5,
                label=f"fit after settling: {fit['rss_slope_mib_per_fleet_h']:+.2f} MiB/h fleet time "
                      f"({fit['rss_slope_mib_per_wall_h']:+.1f} MiB/h wall)")
    ring = [s["fleet_h"] for s in samples if s.get("ring_full")]
    if ring:
        ax.axvline(ring[0], color="grey", lw=0.8, ls=":", label="recording ring full")
    ax.set_xlabel(f"fleet time, hours (time factor {a.time_factor:g})")
    ax.set_ylabel("resident set, MiB")
    ax.set_title(f"gcs run soak: {a.rovers} rovers, {a.wall_s / 60:.0f} min wall")
    ax.set_ylim(0, max(rss.max() * 1.15, 1))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def soak(a, work: Path) -> dict:
    n, factor = a.rovers, a.time_factor
    slots = formation(n)
    scenario = work / "scenario.toml"
    scenario.write_text(scenario_toml(slots))
    port = free_port()
    tlog = work / "tlog" / "soak.tlog"
    cfg = work / "fleet.toml"
    cfg.write_text(gcs_config(n, port, scenario, factor, tlog, a))
    samples: list[dict] = []
    with ExitStack() as stack:
        router = start(stack, [sys.executable, "-m", "gcs.io.router", "--listen", f"tcp/127.0.0.1:{port}",
                               "--log-level", "WARNING"], work / "router.log", stdout=subprocess.PIPE, text=True)
        wait_ready(router, 15.0)
        k = 0
        sims = []
        for fleet, count in fleets(n):
            starts = [f"--start={x},{y},0" for _, (x, y) in slots[k:k + count]]
            k += count
            sims.append(start(stack, [sys.executable, "-m", "sim.rover", "--fleet", fleet, "--count", str(count),
                                      *starts, "--zenoh-mode", "client", "--zenoh-connect", f"tcp/127.0.0.1:{port}",
                                      "--time-factor", str(factor), "--rate-hz", str(a.sim_rate_hz),
                                      "--log-level", "WARNING"], work / f"sim-{fleet}.log"))
        tap = StatusTap(port)
        stack.callback(tap.close)
        gcs_log = work / "gcs.log"
        gcs = start(stack, [*GCS, "run", "--config", str(cfg)], gcs_log)
        t0 = time.monotonic()
        while time.monotonic() - t0 < a.wall_s:
            if gcs.poll() is not None:
                raise RuntimeError(f"gcs run ended early ({gcs.returncode}); see {gcs_log}")
            st = tap.get() or {}
            b = st.get("bounds", {})
            rec = b.get("recording", {})
            samples.append({"wall_s": round(time.monotonic() - t0, 2), "fleet_h": (time.monotonic() - t0) * factor / 3600,
                            "rss_mib": rss_mib(gcs.pid), "sim_rss_mib": rss_mib(sims[0].pid),
                            "ticks": (st.get("tick") or {}).get("ticks"), "late": (st.get("tick") or {}).get("late"),
                            "mission_t_s": (st.get("mission") or {}).get("t_s"),
                            "ring_ticks": rec.get("ticks"), "ring_full": bool(rec.get("dropped")),
                            "inbox_dropped": (b.get("inbox") or {}).get("dropped"),
                            "tlog_rotations": (b.get("tlog") or {}).get("rotations"),
                            "tlog_deleted": (b.get("tlog") or {}).get("deleted_segments")})
            time.sleep(a.sample_s)
        last = tap.get() or {}
        t_stop = time.monotonic()
        gcs.send_signal(signal.SIGTERM)
        code = gcs.wait(60)
        stop_s = time.monotonic() - t_stop
    log = gcs_log.read_text(errors="replace")
    tlog_files = sorted(tlog.parent.glob("soak*.tlog"))
    settle = a.settle_frac * a.wall_s
    keep = [s for s in samples if s["wall_s"] >= settle and s["rss_mib"] is not None]
    th = np.array([s["fleet_h"] for s in keep])
    y = np.array([s["rss_mib"] for s in keep])
    fit = {"rss_slope_mib_per_fleet_h": round(slope(th, y), 3),
           "rss_slope_mib_per_wall_h": round(slope(th, y) * factor, 3)}
    plot(samples, settle, fit, a, a.png)
    (work / "samples.json").write_text(json.dumps(samples))
    rss = [s["rss_mib"] for s in samples if s["rss_mib"] is not None]
    return {"rovers": n, "time_factor": factor, "wall_s": a.wall_s, "fleet_h": round(a.wall_s * factor / 3600, 3),
            **fit, "rss_start_mib": round(rss[0], 1), "rss_settled_mib": round(float(y[0]), 1) if len(y) else None,
            "rss_end_mib": round(rss[-1], 1), "rss_max_mib": round(max(rss), 1),
            "mission_t_s": (last.get("mission") or {}).get("t_s"), "ticks": (last.get("tick") or {}).get("ticks"),
            "late_ticks": (last.get("tick") or {}).get("late"), "bounds": last.get("bounds"),
            "faults": (last.get("faults") or {}).get("alarms"),
            "tlog_files": len(tlog_files), "tlog_total_mib": round(sum(p.stat().st_size for p in tlog_files) / MIB, 2),
            "sigterm_exit_code": code, "sigterm_exit_s": round(stop_s, 2),
            "hold_confirmed": next((ln.split("gcs.service: ")[-1] for ln in log.splitlines() if "HOLD confirmed" in ln),
                                   None),
            "png": str(a.png), "samples": str(work / "samples.json")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rovers", type=int, default=200)
    p.add_argument("--time-factor", type=float, default=20.0)
    p.add_argument("--wall-s", type=float, default=300.0)
    p.add_argument("--sample-s", type=float, default=2.0)
    p.add_argument("--settle-frac", type=float, default=0.4, help="fit the slope after this fraction of the run")
    p.add_argument("--sim-rate-hz", type=float, default=100.0, help="sim physics/telemetry tick rate, wall Hz")
    p.add_argument("--recording-mib", type=float, default=16.0, help="[limits] recording_mib (the ring fills early)")
    p.add_argument("--tlog-segment-mib", type=float, default=8.0)
    p.add_argument("--tlog-total-mib", type=float, default=32.0)
    p.add_argument("--zenoh-fifo", type=int, default=65536, help="[limits] zenoh_fifo of the GCS")
    p.add_argument("--png", type=Path, default=ROOT / "docs" / "soak-rss.png")
    p.add_argument("--work", type=Path, default=None, help="keep logs here (default: a temporary directory)")
    a = p.parse_args(argv)
    if a.work is not None:
        a.work.mkdir(parents=True, exist_ok=True)
        res = soak(a, a.work)
    else:
        with tempfile.TemporaryDirectory(prefix="soak-") as d:
            res = soak(a, Path(d))
            res["samples"] = None
    print(f"{a.rovers} rovers x{a.time_factor:g} for {a.wall_s:.0f} s wall ({res['fleet_h']} h fleet): RSS "
          f"{res['rss_start_mib']} -> {res['rss_end_mib']} MiB (max {res['rss_max_mib']}); slope after settling "
          f"{res['rss_slope_mib_per_fleet_h']:+.3f} MiB/h fleet = {res['rss_slope_mib_per_wall_h']:+.2f} MiB/h wall; "
          f"tlog {res['tlog_files']} files {res['tlog_total_mib']} MiB; SIGTERM -> exit {res['sigterm_exit_code']} "
          f"in {res['sigterm_exit_s']} s")
    print(json.dumps(res))
    return 0 if res["sigterm_exit_code"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
