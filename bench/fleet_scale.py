"""Fleet over the wire at scale: the real GCS service (`gcs run`) closed loop at
10 Hz over real Zenoh on loopback, for 10, 100, 500 and 1000 simulated rovers.

    python bench/fleet_scale.py                      # sizes 10,100,500,1000, 15 s of mission each
    python bench/fleet_scale.py --sizes 1000 --mission-s 20
    python bench/fleet_scale.py --sizes 200 --compare     # insecure vs secure, same run, per size
    python bench/fleet_scale.py --sizes 1000 --secure     # TLS + mTLS + usrpwd + router ACL + signing
    python bench/fleet_scale.py --sizes 1000 --ab         # host links vs per-rover keys, interleaved

Per size, as separate process groups: a Zenoh router (python -m gcs.io.router),
ceil(N / 250) sim processes (python -m sim.rover, one Zenoh fleet each: a
MAVLink sysid is 1..255), and `gcs run` with a generated scenario (a leader and
N-1 followers on a grid of formation slots, each rover starting in its slot)
and config ([[rover_range]] per fleet). The GCS brings every rover up, runs the
mission for --mission-s (fleet clock = wall, time factor 1) and exits by
itself, writing its loop timings (`gcs run --stats`: per tick inputs / control
/ encode / send / status, achieved rate, process CPU over the mission). The
rovers write setpoint receipts (`--receipts`: sysid, GCS stamp, receive time,
both on this machine's monotonic clock); latency = receive - stamp for the
setpoints stamped inside the mission window. CPU of the sims and the router
comes from /proc/<pid>/stat over the same window.

Wire: each sim process is a rover host (``--host <its fleet>``, the GCS lists its rovers as
zenoh://F/N?host=F): one Zenoh sample per sim tick up and one per GCS tick down carry all its
rovers' frames (protocols.hostwire). ``--per-rover``: one sample per rover and key instead (the
form before host links). ``--ab``: per size host, per-rover, host, per-rover (``--rounds``
pairs), same run, with the host / per-rover ratios.

``--secure``: throwaway secrets (gcs.io.secrets.init_secrets: one rover host
credential per sim process, one Zenoh fleet each), the router with TLS, mutual
TLS, user/password and its access control, every process with its role's
credentials; and MAVLink 2 signing on every link with the secrets' key. ``--compare`` runs
every size insecure then secure and adds the secure/insecure ratios.

Prints a table and, last, one JSON line {"results": [...]}. Every process it
starts is ended (process group SIGTERM, then SIGKILL) in `finally`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from fleetbase.ports import free_port

ROOT = Path(__file__).resolve().parents[1]
GCS = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))"]
PER_PROCESS = 250  # rovers per sim process / Zenoh fleet (sysids 1..255)
SPACING = 30.0  # world units between formation slots
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float | None:
    """utime + stime of a live process (all threads), seconds."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def stop_group(proc: subprocess.Popen, timeout_s: float = 15.0) -> None:
    """SIGTERM the process group we started, then SIGKILL if it does not end."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # stragglers in the group, if any
    except (ProcessLookupError, PermissionError):
        pass
    if proc.poll() is None:
        proc.wait(timeout=timeout_s)


def start(stack: ExitStack, cmd: list[str], log_path: Path, **kw) -> subprocess.Popen:
    f = stack.enter_context(open(log_path, "w"))
    # A process group of its own (so stop_group can end it and its children), but the bench's session:
    # with the kernel's autogroup scheduling (sched_autogroup_enabled = 1, as here) every session is a
    # scheduling group of its own and niceness only counts inside a group, so --sim-nice would not give
    # the GCS priority over sims started with start_new_session.
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=kw.pop("stdout", subprocess.DEVNULL), stderr=f,
                            process_group=0, **kw)
    stack.callback(stop_group, proc)
    return proc


def formation(n: int) -> list[tuple[str, tuple[float, float]]]:
    """Leader at the origin, N-1 followers on a grid of slots behind it (leader body frame)."""
    cols = max(1, math.ceil(math.sqrt(n - 1))) if n > 1 else 1
    slots = [("leader", (0.0, 0.0))]
    for k in range(n - 1):
        row, col = divmod(k, cols)
        slots.append((f"f{k + 1}", (-SPACING * (row + 1), SPACING * (col - (cols - 1) / 2))))
    return slots


def scenario_toml(slots) -> str:
    lines = ["[scenario]", 'name = "bench-grid"', "duration_s = 3600.0", "dt_s = 0.1", "v_d = 5.0", "",
             "[path]", 'kind = "line"', "start = [0.0, 0.0]", "heading_deg = 0.0", "ref_lead = 20.0", "",
             "[vehicle]", "max_speed = 10.0", "max_turn_rate = 0.5", "max_accel = 2.0", "",
             "[leader]", 'name = "leader"', "start = [0.0, 0.0, 0.0]"]
    for name, (dx, dy) in slots[1:]:
        lines += ["", "[[followers]]", f'name = "{name}"', f"offset = [{dx}, {dy}]", f"start = [{dx}, {dy}, 0.0]"]
    return "\n".join(lines) + "\n"


def fleets(n: int) -> list[tuple[str, int]]:
    """(Zenoh fleet name, rover count) per sim process."""
    return [(f"b{j}", min(PER_PROCESS, n - j * PER_PROCESS)) for j in range(math.ceil(n / PER_PROCESS))]


def gcs_toml(n: int, port: int, scenario: Path, mission_s: float, stats: Path, telemetry_s: float = 0.1,
             secrets: Path | None = None, host: bool = True) -> str:
    scheme, security = ("tcp", "[security]\ninsecure = true\n") if secrets is None else \
        ("tls", f'[security]\nsecrets_dir = "{secrets}"\nrole = "gcs"\n'
                f'[signing]\nkey_file = "{signing_key(secrets)}"\n')
    parts = [f"""[fleet]
name = "bench"
scenario = "{scenario}"
tick_rate_hz = 10.0
lost_timeout_s = 3.0
retry_s = 1.0
duration_s = {mission_s}
stats = "{stats}"
telemetry_interval_s = {telemetry_s}

[zenoh]
mode = "client"
connect = ["{scheme}/127.0.0.1:{port}"]

{security}
[[rovers]]
role = "leader"
url = "zenoh://b0/1{'?host=b0' if host else ''}"
"""]
    index = 1  # follower f1 is the second rover
    for j, (fleet, count) in enumerate(fleets(n)):
        first = 2 if j == 0 else 1
        cnt = count - 1 if j == 0 else count
        if cnt <= 0:
            continue
        parts.append(f'\n[[rover_range]]\nfleet = "{fleet}"\nfirst_sysid = {first}\ncount = {cnt}\n'
                     f'role_prefix = "f"\nfirst_index = {index}\n' + (f'host = "{fleet}"\n' if host else ""))
        index += cnt
    return "".join(parts)


def wait_ready(router: subprocess.Popen, timeout_s: float) -> None:
    """The router prints one line when it listens."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = router.stdout.readline()
        if line:
            return
        if router.poll() is not None:
            raise RuntimeError(f"router exited ({router.returncode})")
    raise RuntimeError("router did not start")


def read_receipts(paths, lo_ms: float, hi_ms: float) -> np.ndarray:
    rows = []
    for p in paths:
        if p.exists() and p.stat().st_size:
            a = np.loadtxt(p, delimiter=",", ndmin=2)
            rows.append(a)
    if not rows:
        return np.zeros((0, 3))
    a = np.vstack(rows)
    return a[(a[:, 1] >= lo_ms) & (a[:, 1] <= hi_ms)]


def make_secrets(d: Path, n: int) -> Path:
    """One rover host credential per sim process (host = its Zenoh fleet name), ACL over all fleets."""
    from gcs.io.secrets import init_secrets

    hosts = {fleet: {fleet: tuple(range(1, count + 1))} for fleet, count in fleets(n)}
    init_secrets(d / "secrets", [f for f, _ in fleets(n)], hosts, force=True)
    return d / "secrets"


def signing_key(secrets: Path | None) -> Path | None:
    """The fleet's MAVLink signing key (made by init_secrets) in a secure run, else None."""
    return None if secrets is None else secrets / "mavlink-signing.key"


def signing_args(secrets: Path | None) -> list[str]:
    """--signing-key-file FILE for the sims of a secure run (the GCS gets [signing] key_file)."""
    key = signing_key(secrets)
    return [] if key is None else ["--signing-key-file", str(key)]


def cpu_probe_ms(repeats: int = 5) -> float:
    """Process CPU ms of one fixed workload (a Python loop and a numpy sort), best of ``repeats``: how fast
    this machine runs just now. A shared VM's speed moves by ~1.5x within the hour (docs/scale.md, session
    9), so a run's per-rover costs compare with another run's only at similar probes."""
    a = np.random.default_rng(0).random(200_000)
    best = math.inf
    for _ in range(repeats):
        t = time.process_time()
        acc = 0
        for i in range(300_000):
            acc += i * i & 7
        np.sort(a)
        best = min(best, time.process_time() - t)
    return round(best * 1e3, 2)


def run_size(n: int, mission_s: float, sim_rate_hz: float, work: Path, bringup_s: float,
             profile: bool = False, telemetry_s: float = 0.1, sim_nice: int = 0, secure: bool = False,
             host: bool = True, tag: str = "") -> dict:
    d = work / (f"n{n}" + ("-secure" if secure else "") + ("" if host else "-per-rover") + tag)
    d.mkdir(parents=True, exist_ok=True)
    load_before = round(os.getloadavg()[0], 2)  # how busy the machine was (shared: say so with the numbers)
    probe_before = cpu_probe_ms()  # how fast it ran (the same work's CPU time)
    slots = formation(n)
    scenario = d / "scenario.toml"
    scenario.write_text(scenario_toml(slots))
    port = free_port()
    stats = d / "gcs-stats.json"
    cfg = d / "fleet.toml"
    secrets = make_secrets(d, n) if secure else None
    scheme = "tls" if secure else "tcp"
    cfg.write_text(gcs_toml(n, port, scenario, mission_s, stats, telemetry_s, secrets, host))
    sign = signing_args(secrets)
    receipts = []
    with ExitStack() as stack:
        router = start(stack, [sys.executable, "-m", "gcs.io.router", "--listen", f"{scheme}/127.0.0.1:{port}",
                               *cred(secrets, "router"), "--log-level", "WARNING"], d / "router.log",
                       stdout=subprocess.PIPE, text=True)
        wait_ready(router, 15.0)
        sims = []
        k = 0
        for fleet, count in fleets(n):
            starts = [f"--start={x},{y},0" for _, (x, y) in slots[k:k + count]]
            k += count
            rc = d / f"receipts-{fleet}.csv"
            receipts.append(rc)
            nice = ["nice", "-n", str(sim_nice)] if sim_nice else []
            sim_py = [sys.executable] if not profile else [sys.executable, "-m", "cProfile", "-o",
                                                           str(d / f"sim-{fleet}.prof")]
            sims.append(start(stack, [*nice, *sim_py, "-m", "sim.rover", "--fleet", fleet, "--count", str(count),
                                      *starts, "--zenoh-mode", "client", "--zenoh-connect", f"{scheme}/127.0.0.1:{port}",
                                      *cred(secrets, fleet), *sign, *(["--host", fleet] if host else []),
                                      "--rate-hz", str(sim_rate_hz), "--receipts", str(rc),
                                      "--log-level", "WARNING"], d / f"sim-{fleet}.log"))
        gcs_log = d / "gcs.log"
        gcs_cmd = GCS if not profile else [sys.executable, "-m", "cProfile", "-o", str(d / "gcs.prof"), "-m", "gcs.cli"]
        gcs = start(stack, [*gcs_cmd, "run", "--config", str(cfg)], gcs_log)  # [signing] in its config
        t_start = time.monotonic()
        others = {"router": [router], "sims": sims}
        cpu0 = None
        deadline = t_start + bringup_s + mission_s + 60
        while gcs.poll() is None and time.monotonic() < deadline:
            if cpu0 is None and "mission starts" in gcs_log.read_text(errors="replace"):
                cpu0 = ({g: [cpu_s(p.pid) for p in ps] for g, ps in others.items()}, time.monotonic())
                bringup_wall_s = cpu0[1] - t_start  # gcs run started -> "mission starts" seen (0.1 s polls)
            if cpu0 is None and time.monotonic() > t_start + bringup_s:
                raise RuntimeError(f"{n} rovers: the mission did not start within {bringup_s} s; see {gcs_log}")
            time.sleep(0.1)
        cpu1 = ({g: [cpu_s(p.pid) for p in ps] for g, ps in others.items()}, time.monotonic())
        if gcs.poll() is None:
            raise RuntimeError(f"{n} rovers: gcs run did not end by itself; see {gcs_log}")
        if gcs.returncode != 0:
            raise RuntimeError(f"{n} rovers: gcs run failed ({gcs.returncode}); see {gcs_log}")
        dead = [p.args for p in sims if p.poll() is not None]
        if dead:
            raise RuntimeError(f"{n} rovers: sim process(es) {dead} ended early; see {d}")
        for p in sims:  # SIGTERM: they flush their receipts and leave
            stop_group(p)
    st = json.loads(stats.read_text())
    probe_after = cpu_probe_ms()
    log_lines = gcs_log.read_text(errors="replace").count("\n")
    wall = cpu1[1] - cpu0[1]
    cpu_pct = {g: 100.0 * sum((b or 0) - (a or 0) for a, b in zip(cpu0[0][g], cpu1[0][g])) / wall
               for g in cpu0[0]}
    lo, hi = 1000 * st["window_start_mono_s"], 1000 * st["window_end_mono_s"]
    r = read_receipts(receipts, lo, hi)
    lat_ms = 1000.0 * r[:, 2] - r[:, 1]
    expected = st["ticks"] * n
    ms = st["ms"]
    per_tick = np.array(st.get("per_tick") or np.zeros((0, 7)), dtype=float).reshape(-1, 7)
    # the GCS's own part of a setpoint's latency: from the stamp (after control) to the put of the tick's
    # last frame (encode + send of that tick); the rest is Zenoh, the router and the sims' scheduling
    gcs_out_ms = per_tick[:, 3] + per_tick[:, 4]
    gcs_cpu_s = st["cpu_percent"] / 100.0 * st["wall_s"]
    return {
        "rovers": n, "wire": "host" if host else "per-rover", "secure": secure, "signing": bool(sign), "sim_processes": len(sims), "telemetry_interval_s": telemetry_s, "sim_rate_hz": sim_rate_hz,
        "achieved_rate_hz": round(st["achieved_rate_hz"], 3),
        "latency_p50_ms": round(float(np.percentile(lat_ms, 50)), 2) if len(lat_ms) else None,
        "latency_p99_ms": round(float(np.percentile(lat_ms, 99)), 2) if len(lat_ms) else None,
        "latency_max_ms": round(float(lat_ms.max()), 2) if len(lat_ms) else None,
        "gcs_cpu_percent": round(st["cpu_percent"], 1),
        # GCS process CPU (all threads, Zenoh's included) over the mission window / (rovers x ticks)
        "gcs_us_per_rover_tick": round(1e6 * gcs_cpu_s / expected, 2) if expected else None,
        "gcs_out_p50_ms": round(float(np.percentile(gcs_out_ms, 50)), 2) if len(gcs_out_ms) else None,
        "gcs_out_p99_ms": round(float(np.percentile(gcs_out_ms, 99)), 2) if len(gcs_out_ms) else None,
        # the sims' CPU (all processes) per rover per tick of the mission window: where they become the limit
        "sims_us_per_rover_tick": round(1e6 * cpu_pct["sims"] / 100.0 * wall / expected, 2) if expected else None,
        "load_avg_1m_before": load_before,
        # cpu_probe_ms's before / after the run: the machine's speed then (larger: slower; compare runs at similar probes)
        "cpu_probe_ms": [probe_before, probe_after],
        "sims_cpu_percent": round(cpu_pct["sims"], 1), "router_cpu_percent": round(cpu_pct["router"], 1),
        "ticks": st["ticks"], "late_ticks": st["late_ticks"],
        "setpoints_delivered": round(len(r) / expected, 4) if expected else None,
        "events_per_tick": round(st["events_per_tick"], 1),
        "tick_ms_mean": {k: v["mean"] for k, v in ms.items()},
        "tick_ms_p99": {k: v["p99"] for k, v in ms.items()},
        "mission_s": round(st["wall_s"], 2),
        # gcs run started -> "mission starts" in its log (wall, start-up and bring-up of every rover)
        "bringup_s": round(bringup_wall_s, 1), "gcs_log_lines": log_lines,
        "_lat_ms": lat_ms, "_per_tick": per_tick,  # for --plot, not in the JSON line
    }


def cred(secrets: Path | None, role: str) -> list[str]:
    return ["--insecure"] if secrets is None else ["--secrets", str(secrets), "--role", role]


def ratios(insecure: dict, secure: dict) -> dict:
    """secure / insecure for the headline numbers of one size (same run)."""
    out = {"rovers": insecure["rovers"]}
    for k in ("achieved_rate_hz", "latency_p50_ms", "latency_p99_ms", "gcs_cpu_percent", "gcs_us_per_rover_tick", "sims_cpu_percent",
              "sims_us_per_rover_tick", "router_cpu_percent", "events_per_tick"):
        a, b = insecure.get(k), secure.get(k)
        out[k] = round(b / a, 3) if a and b is not None else None
    return out


def table(results) -> str:
    head = (f"{'rovers':>6} {'procs':>5} {'rate Hz':>7} {'in ms':>6} {'ctl ms':>6} {'enc ms':>6} {'send ms':>7} "
            f"{'stat ms':>7} {'tick p99':>8} {'lat p50':>7} {'lat p99':>7} {'deliv':>6} {'GCS %':>6} "
            f"{'sims %':>6} {'rtr %':>6} {'us/rt':>6} {'up s':>6}")
    rows = [head, "-" * len(head)]
    for r in results:
        if "error" in r:
            rows.append(f"{r['rovers']:>6}  FAILED: {r['error']}")
            continue
        m = r["tick_ms_mean"]
        rows.append(f"{r['rovers']:>6}{'s' if r.get('secure') else ' '}{r['sim_processes']:>4}{'r' if r.get('wire') == 'per-rover' else 'h'} {r['achieved_rate_hz']:>7.2f} {m['inputs']:>6.1f} "
                    f"{m['control']:>6.1f} {m['encode']:>6.1f} {m['send']:>7.1f} {m['status']:>7.1f} "
                    f"{r['tick_ms_p99']['total']:>8.1f} {r['latency_p50_ms']:>7.1f} {r['latency_p99_ms']:>7.1f} "
                    f"{r['setpoints_delivered']:>6.3f} {r['gcs_cpu_percent']:>6.0f} {r['sims_cpu_percent']:>6.0f} "
                    f"{r['router_cpu_percent']:>6.0f} {r['gcs_us_per_rover_tick']:>6.1f} {r['bringup_s']:>6.1f}")
    rows.append("rovers s: secure; procs h / r: host links / per-rover keys; in/ctl/enc/send/stat: mean ms per tick spent on inputs (parse + ingest since the previous tick), "
                "control (fleet.tick), encoding, sending, status; tick p99: their sum; lat: setpoint receive - GCS "
                "stamp (ms); deliv: receipts / (ticks x rovers); CPU % of one core over the mission window; us/rt: GCS CPU "
                "microseconds per rover per tick; up s: gcs run start -> mission start (wall)")
    return "\n".join(rows)


def public(r: dict) -> dict:
    """A result without the arrays kept for the figures."""
    return {k: v for k, v in r.items() if not k.startswith("_")}


def _mode(r: dict) -> str:
    return (" secure" if r.get("secure") else "") + (" per-rover keys" if r.get("wire") == "per-rover" else "")


def plot(results, out: Path) -> list[Path]:
    """Latency CDF, one curve per fleet size (and mode) of the run, and the tick-time breakdown per size
    (ms per tick, and the same per rover), as PNGs in ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = sorted((r for r in results if "error" not in r and len(r.get("_lat_ms", ()))),
                key=lambda r: (r["rovers"], bool(r.get("secure")), r.get("wire") != "host"))
    out.mkdir(parents=True, exist_ok=True)
    sizes = sorted({r["rovers"] for r in ok})
    colour = {n: plt.cm.viridis(k / max(1, len(sizes) - 1) * 0.9) for k, n in enumerate(sizes)}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in ok:
        lat = np.sort(r["_lat_ms"])
        ax.plot(lat, np.arange(1, len(lat) + 1) / len(lat), color=colour[r["rovers"]],
                ls="--" if r.get("secure") else ":" if r.get("wire") == "per-rover" else "-",
                label=f"{r['rovers']} rovers{_mode(r)} (p50 {r['latency_p50_ms']:.0f}, p99 {r['latency_p99_ms']:.0f} ms)")
    ax.axvline(50, color="grey", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_xlabel("setpoint latency, GCS stamp -> rover receive (ms, log)")
    ax.set_ylabel("fraction of setpoints")
    ax.set_title("bench/fleet_scale.py: setpoint latency CDF per fleet size")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    cdf = out / "scale-latency-cdf.png"
    fig.savefig(cdf, dpi=110)
    plt.close(fig)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.5))
    parts = ("inputs", "control", "encode", "send", "status")
    base = [f"{r['rovers']}{' s' if r.get('secure') else ''}{' r' if r.get('wire') == 'per-rover' else ''}" for r in ok]
    labels = [b + (f" #{k}" if base.count(b) > 1 else "") for k, b in enumerate(base)]  # (a mode run twice: --rounds)
    bottom, bottom2 = np.zeros(len(ok)), np.zeros(len(ok))
    n = np.array([r["rovers"] for r in ok], dtype=float)
    for p in parts:
        v = np.array([r["tick_ms_mean"][p] for r in ok])
        ax.bar(labels, v, bottom=bottom, label=p)
        ax2.bar(labels, 1000.0 * v / n, bottom=bottom2, label=p)
        bottom += v
        bottom2 += 1000.0 * v / n
    for k, r in enumerate(ok):
        ax.text(k, bottom[k], f"{bottom[k]:.0f} ms", ha="center", va="bottom", fontsize=8)
        ax2.text(k, bottom2[k], f"{r['gcs_us_per_rover_tick']:.1f} us CPU", ha="center", va="bottom", fontsize=8)
    ax.axhline(100, color="grey", ls=":", lw=1)
    ax.set_xlabel("rovers (s: TLS + auth + signing; r: per-rover keys)")
    ax.set_ylabel("GCS loop time per 100 ms tick (ms, mean)")
    ax.set_title("where the GCS tick goes, per fleet size")
    ax.legend(fontsize=8)
    ax2.set_xlabel("rovers (label: GCS process CPU per rover-tick)")
    ax2.set_ylabel("loop time per rover per tick (us, mean)")
    ax2.set_title("the same per rover")
    fig.tight_layout()
    bars = out / "scale-tick-breakdown.png"
    fig.savefig(bars, dpi=110)
    plt.close(fig)
    return [cdf, bars]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="10,100,500,1000", help="comma-separated rover counts")
    p.add_argument("--mission-s", type=float, default=15.0, help="measured mission time per size (wall s)")
    p.add_argument("--sim-rate-hz", type=float, default=10.0, help="sim physics/telemetry loop rate")
    p.add_argument("--sim-nice", type=int, default=0, help="run the sim processes at this niceness (the GCS at 0)")
    p.add_argument("--bringup-s", type=float, default=60.0, help="give up if the mission has not started by then")
    p.add_argument("--telemetry-interval-s", type=float, default=0.1,
                   help="interval the GCS requests for GLOBAL_POSITION_INT (the tick-rate stream; ATTITUDE, "
                        "LOCAL_POSITION_NED and SYS_STATUS stay at the config default slow_telemetry_interval_s, 1 s)")
    p.add_argument("--profile", action="store_true", help="run gcs run and the sims under cProfile (DIR/nN/gcs.prof, sim-*.prof; slower)")
    p.add_argument("--secure", action="store_true",
                   help="TLS + mTLS + user/password + router ACL + MAVLink signing")
    p.add_argument("--compare", action="store_true", help="each size insecure, then secure; prints the ratios")
    p.add_argument("--per-rover", action="store_true",
                   help="one Zenoh sample per rover and key (the form before host links); default: host links")
    p.add_argument("--ab", action="store_true",
                   help="each size with host links, then per-rover keys, --rounds times (interleaved); prints the ratios")
    p.add_argument("--rounds", type=int, default=2, help="with --ab: host / per-rover pairs per size")
    p.add_argument("--plot", type=Path, help="write the latency CDF and tick breakdown PNGs into this directory")
    p.add_argument("--keep", type=Path, help="keep configs, logs, receipts and stats here (default: a temp dir)")
    a = p.parse_args(argv)
    sizes = [int(s) for s in a.sizes.split(",")]
    results = []
    host = not a.per_rover
    modes = [(False, host), (True, host)] if a.compare else [(a.secure, host)]
    if a.ab:
        modes = [(a.secure, True), (a.secure, False)] * a.rounds
    with tempfile.TemporaryDirectory(prefix="fleet-scale-") as tmp:
        work = a.keep or Path(tmp)
        for j, (n, (secure, wire)) in enumerate((n, m) for n in sizes for m in modes):
            print(f"{n} rovers{' (secure)' if secure else ''}, {'host links' if wire else 'per-rover keys'} ...",
                  file=sys.stderr, flush=True)
            try:
                results.append(run_size(n, a.mission_s, a.sim_rate_hz, work, a.bringup_s, a.profile,
                                        a.telemetry_interval_s, a.sim_nice, secure, wire, f"-{j}"))
            except RuntimeError as exc:  # reported in the table and the JSON line, the other sizes still run
                results.append({"rovers": n, "wire": "host" if wire else "per-rover", "secure": secure,
                                "error": str(exc), "achieved_rate_hz": None, "latency_p50_ms": None,
                                "latency_p99_ms": None, "gcs_cpu_percent": None})
            print(f"  {json.dumps(public(results[-1]))}", file=sys.stderr, flush=True)
    print(table(results))
    if a.plot is not None:
        for f in plot(results, a.plot):
            print(f"wrote {f}", file=sys.stderr)
    results = [public(r) for r in results]
    out = {"results": results}
    if a.ab:
        pairs = [(results[i + 1], results[i]) for i in range(0, len(results) - 1, 2)]  # (per-rover, host)
        out["host_vs_per_rover"] = [ratios(x, y) for x, y in pairs if "error" not in x and "error" not in y]
        for r in out["host_vs_per_rover"]:
            print(f"host / per-rover at {r['rovers']} rovers: " + ", ".join(f"{k} x{v}" for k, v in r.items()
                                                                           if k != "rovers"))
    if a.compare:
        pairs = [(results[i], results[i + 1]) for i in range(0, len(results) - 1, 2)]
        out["secure_vs_insecure"] = [ratios(x, y) for x, y in pairs if "error" not in x and "error" not in y]
        for r in out["secure_vs_insecure"]:
            print(f"secure / insecure at {r['rovers']} rovers: " + ", ".join(f"{k} x{v}" for k, v in r.items()
                                                                            if k != "rovers"))
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
