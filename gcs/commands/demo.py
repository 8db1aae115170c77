"""`gcs demo`: the paper scenario over the wire, as separate OS processes (what `make demo` runs).

    Zenoh router (gcs router)               <- clients: 3 simulated rovers (python -m sim.rover)
                                                        the ground station (gcs run)

Everything on loopback (multicast scouting off, explicit endpoints), with a
time factor that rovers and GCS both obey, so the 800 s scenario takes ~40 s.
Writes OUT/metrics.json and figures computed from the telemetry received, plus
the in-process reference metrics (OUT/inprocess/metrics.json) for comparison.
Ends by itself; every process it started is ended in `finally`.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path

from fleetbase.ports import free_port
from gcs.data import gains_path, scenario_path  # light: no numpy, no simulator

SCENARIO = scenario_path("paper")   #: the bundled files (gcs/data), wherever the package is installed
GAINS = gains_path("fleet")
HOME = (47.397742, 8.545594)
#: `gcs` in a child process (not `-m gcs.cli`: that would make a second copy of the module as __main__)
GCS = [sys.executable, "-c", "import sys; from gcs.cli import main; sys.exit(main(sys.argv[1:]))"]


def register(sub):
    p = sub.add_parser("demo", help="run the paper scenario over the wire (router, 3 sim rovers, GCS as processes)")
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.add_argument("--time-factor", type=float, default=20.0, help="sim seconds per wall second (default 20)")
    p.add_argument("--duration-s", type=float, help="mission length, sim seconds (default: the scenario's)")
    p.add_argument("--insecure", action="store_true",
                   help="plain tcp, no TLS, auth or ACL (debugging only; default: throwaway secrets in OUT/secrets)")
    p.set_defaults(func=run_command)


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            # `gcs run` dumps its threads' stacks on SIGUSR1 (into its log): where it hung, before the kill
            proc.send_signal(signal.SIGUSR1)
            try:
                proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
            proc.kill()
            proc.wait(timeout=timeout_s)


def child_env() -> dict[str, str]:
    """The environment of the child processes: this copy of gcs/sim/protocols first on their path,
    so they run the same code from any working directory (checkout or installed wheel)."""
    import gcs

    top = str(Path(gcs.__file__).resolve().parents[1])
    rest = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "PYTHONPATH": top + (os.pathsep + rest if rest else "")}


def start(stack: ExitStack, cmd: list[str], log_path: Path, **kw) -> subprocess.Popen:
    f = stack.enter_context(open(log_path, "w"))
    proc = subprocess.Popen(cmd, env=child_env(), stderr=f, **kw)
    stack.callback(stop_process, proc)
    return proc


def fleet_config(fleet: str, port: int, sysids, names, factor: float, duration_s: float, out: Path,
                 sec: "DemoSecurity | None" = None) -> str:
    sec = sec or DemoSecurity(None)
    rovers = "".join(f'\n[[rovers]]\nrole = "{n}"\nurl = "zenoh://{fleet}/{s}"\n' for n, s in zip(names, sysids))
    return f"""# written by gcs demo
[fleet]
name = "{fleet}"
scenario = "{SCENARIO}"
gains = "{GAINS}"
tick_rate_hz = 10.0
time_factor = {factor}
duration_s = {duration_s}
lost_timeout_s = 3.0
tlog = "{out / 'fleet.tlog'}"

[frame]
home_lat_deg = {HOME[0]}
home_lon_deg = {HOME[1]}

[zenoh]
mode = "client"
connect = ["{sec.scheme}/127.0.0.1:{port}"]

{sec.toml}
{rovers}"""


class DemoSecurity:
    """How every demo process gets its Zenoh credentials: ``secrets`` (OUT/secrets, made by
    init) or None (--insecure). Rovers use role "sim" (sysids 1-3), the GCS role "gcs"."""

    ROVER_ROLE = "sim"

    def __init__(self, secrets: Path | None) -> None:
        self.secrets = secrets
        self.scheme = "tcp" if secrets is None else "tls"

    @classmethod
    def init(cls, out: Path, fleet: str, sysids, insecure: bool) -> "DemoSecurity":
        if insecure:
            print("gcs demo: WARNING: --insecure: the fleet runs on plain tcp WITHOUT TLS, authentication or "
                  "access control; anything on this host can command the rovers", file=sys.stderr)
            return cls(None)
        from gcs.io.secrets import init_secrets

        secrets = out / "secrets"
        init_secrets(secrets, fleet, {cls.ROVER_ROLE: tuple(sysids)}, force=True)  # throwaway, every run
        return cls(secrets)

    def args(self, role: str) -> list[str]:
        return ["--insecure"] if self.secrets is None else ["--secrets", str(self.secrets), "--role", role]

    @property
    def toml(self) -> str:
        if self.secrets is None:
            return "[security]\ninsecure = true\n"
        return f'[security]\nsecrets_dir = "{self.secrets}"\nrole = "gcs"\n'


def rover_command(fleet: str, port: int, sc, sysids, factor: float, sec: DemoSecurity | None = None) -> list[str]:
    a = sc.actuator
    sec = sec or DemoSecurity(None)
    cmd = [sys.executable, "-m", "sim.rover", "--fleet", fleet, "--zenoh-mode", "client", *sec.args(sec.ROVER_ROLE),
           "--zenoh-connect", f"{sec.scheme}/127.0.0.1:{port}", "--time-factor", str(factor),
           "--rate-hz", str(round(10 * factor)), "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]),
           "--max-speed", str(a.max_speed), f"--min-speed={a.min_speed}", "--max-turn-rate", str(a.max_turn_rate),
           "--max-accel", str(a.max_accel), "--log-level", "WARNING"]
    for s, r in zip(sysids, sc.robots):
        x, y, th = r.start
        cmd += ["--sysid", str(s), f"--start={x},{y},{math.degrees(th)}"]
    return cmd


def wait_ready(proc: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    line = proc.stdout.readline() if proc.stdout else ""
    if "ready" not in line or time.monotonic() > deadline:
        raise RuntimeError(f"Zenoh router did not start (exit code {proc.poll()})")


def run_command(args) -> int:
    from gcs.cli import UsageError
    from gcs.commands.simulate import _print_summary
    from gcs.scenario import load_scenario

    if not args.time_factor > 0:
        raise UsageError(f"--time-factor must be > 0, got {args.time_factor}")
    sc = load_scenario(SCENARIO)
    duration = args.duration_s or sc.duration_s
    out: Path = args.out.resolve()      # the children share no working directory assumption
    out.mkdir(parents=True, exist_ok=True)
    fleet, port, sysids = "demo", free_port(), [1, 2, 3]
    sec = DemoSecurity.init(out, fleet, sysids, getattr(args, "insecure", False))
    cfg_path = out / "fleet.toml"
    # the fleet's MAVLink signing key, made with the throwaway secrets (none when --insecure)
    key_file = None if sec.secrets is None else sec.secrets / "mavlink-signing.key"
    signing = "" if key_file is None else f'\n[signing]\nkey_file = "{key_file}"\n'
    cfg_path.write_text(fleet_config(fleet, port, sysids, sc.names, args.time_factor, duration, out.resolve(), sec)
                        + signing)
    print(f"fleet-gcs demo: {sc.name} scenario over the wire, {duration:.0f} s at x{args.time_factor:g} "
          f"(~{duration / args.time_factor + 5:.0f} s): Zenoh router on {sec.scheme}/127.0.0.1:{port} "
          f"({'INSECURE' if sec.secrets is None else 'TLS + auth + ACL + MAVLink signing, credentials in ' + str(sec.secrets)}), rovers "
          f"{sysids} in one sim process, ground station `gcs run --config {cfg_path}`")
    t_wall = time.monotonic()
    with ExitStack() as stack:
        router = start(stack, [*GCS, "router", "--listen", f"{sec.scheme}/127.0.0.1:{port}", *sec.args("router"),
                               "--log-level", "WARNING"], out / "router.log", stdout=subprocess.PIPE, text=True)
        wait_ready(router, 15.0)
        signing_args = [] if key_file is None else ["--signing-key-file", str(key_file)]
        rovers = start(stack, rover_command(fleet, port, sc, sysids, args.time_factor, sec) + signing_args,
                       out / "rovers.log")
        gcs = start(stack, [*GCS, "run", "--config", str(cfg_path), "--out", str(out)],
                    out / "gcs.log", stdout=subprocess.PIPE, text=True)
        try:
            stdout, _ = gcs.communicate(timeout=duration / args.time_factor + 120)
        except subprocess.TimeoutExpired:
            print("gcs demo: ground station did not finish in time; see", out / "gcs.log", file=sys.stderr)
            return 1
        if rovers.poll() is not None:
            print(f"gcs demo: the rover process ended early (exit {rovers.returncode}); see {out / 'rovers.log'}",
                  file=sys.stderr)
    print(f"all processes ended ({time.monotonic() - t_wall:.1f} s wall)")
    if gcs.returncode != 0 or not (out / "metrics.json").exists():
        print(f"gcs demo: ground station failed (exit {gcs.returncode}); see {out / 'gcs.log'}", file=sys.stderr)
        return 1
    wire = json.loads((out / "metrics.json").read_text())
    wire["scenario"] = str(SCENARIO)
    _print_summary(wire, out)
    ref = reference(sc, duration, out / "inprocess")
    print("formation RMS, over the wire vs in-process (same controller and gains, surface tables):")
    for name, r in ref["followers"].items():
        w = wire["followers"][name]["formation_rms"]
        print(f"  {name:6s} {w:8.3f} vs {r['formation_rms']:8.3f}  ({100 * (w / r['formation_rms'] - 1):+.1f} %)")
    return 0


def reference(sc, duration: float, out: Path) -> dict:
    """The in-process closed loop with the GCS's controller (surface tables), for comparison."""
    from gcs.lab.closedloop import run
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import load_gains
    from gcs.metrics import dumps, summarize

    m = summarize(run(sc, FuzzyFormationController(sc.formation(), load_gains(GAINS), surface=True),
                      duration_s=duration), sc)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(dumps(m))
    return m
