#!/usr/bin/env python3
"""Start N ArduPilot Rover SITL instances with homes laid out for a formation; keep them alive;
stop them all on exit, SIGINT or SIGTERM.

    python deploy/sitl/launch.py --bin /work/sitl/ardupilot/build/sitl/bin/ardurover \\
        --scenario deploy/sitl/sitl_line.toml --instances 0,1,2 [--workdir /tmp/sitl] [--origin=LAT,LON]

Instance i (``-I i``) serves MAVLink on TCP 5760+10*i (SERIAL0, ``--serial0 tcp:0``; it binds every
interface), 5762+10*i (SERIAL1) and 5763+10*i, and has sysid i+1 unless ``--sysids`` says otherwise.
The k-th instance gets the k-th robot of the scenario (leader first): its home is that robot's
``start`` (world units x metres_per_unit, heading CCW from east) around ``--origin`` (= the fleet
config's [frame] home), converted with the same flat-earth frame as the GCS (protocols.frames).
``--homes "x,y,theta_deg;..."`` (metres) instead of a scenario lays them out by hand.

Each instance runs in its own scratch directory (``--workdir``/I<i>: eeprom.bin, logs), with ``-w``
(wipe the parameters to the defaults file) on its first start there. It prints one JSON line per
instance when started and ``{"launched": N}`` when all are; it exits (stopping the others) if one
of them dies. SITL exits when the process that started it dies, so this process stays in front.
Use only the instance numbers you were given (SITL ports are machine-wide).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from protocols.frames import WorldFrame  # noqa: E402

SITL_DEFAULT_LAT_LON = (-35.363261, 149.165230)  # ArduPilot's SITL default location (CMAC)
BASE_PORT = 5760


def port_of(instance: int) -> int:
    """TCP port of SERIAL0 of SITL instance ``instance``."""
    return BASE_PORT + 10 * int(instance)


def homes_from_poses(poses_m, origin, alt_m: float = 584.0):
    """World poses (x east m, y north m, theta rad CCW from east) -> SITL homes (lat, lon, alt, hdg_deg)."""
    frame = WorldFrame(float(origin[0]), float(origin[1]))
    out = []
    for x, y, th in poses_m:
        lat, lon, _ = frame.world_to_global(float(x), float(y), float(th))
        hdg = (90.0 - math.degrees(float(th))) % 360.0  # compass heading, clockwise from north
        out.append((float(lat), float(lon), float(alt_m), round(hdg, 3)))
    return out


def scenario_poses_m(scenario_path: str | Path, metres_per_unit: float = 1.0):
    """The scenario's robot starts in metres (leader first)."""
    from gcs.scenario import load_scenario

    sc = load_scenario(scenario_path)
    return [(r.start[0] * metres_per_unit, r.start[1] * metres_per_unit, r.start[2]) for r in sc.robots]


def parse_homes(spec: str):
    """'x,y,theta_deg;...' (metres, degrees CCW from east) -> poses (x, y, theta_rad)."""
    poses = []
    for k, part in enumerate(p for p in spec.split(";") if p.strip()):
        try:
            x, y, th = (float(v) for v in part.split(","))
        except ValueError:
            raise SystemExit(f"launch.py: --homes entry {k + 1} {part!r} is not x,y,theta_deg") from None
        poses.append((x, y, math.radians(th)))
    return poses


def sitl_command(binary: str, instance: int, sysid: int, home, defaults: str | None, wipe: bool,
                 speedup: float = 1.0) -> list[str]:
    """The ardurover command line of one instance."""
    cmd = [binary, "--model", "rover", "--speedup", f"{speedup:g}", "-I", str(instance), "--sysid", str(sysid),
           "--home", ",".join(f"{v:.8f}" if k < 2 else f"{v:g}" for k, v in enumerate(home)), "--serial0", "tcp:0"]
    if defaults:
        cmd += ["--defaults", defaults]
    if wipe:
        cmd.append("-w")
    return cmd


def default_params_file(binary: str) -> str | None:
    """Tools/autotest/default_params/rover.parm of the checkout the binary was built in."""
    p = Path(binary).resolve().parents[3] / "Tools" / "autotest" / "default_params" / "rover.parm"
    return str(p) if p.is_file() else None


class Instances:
    """The running SITL children; ``stop()`` ends them all (TERM, then KILL)."""

    def __init__(self) -> None:
        self.procs: list[tuple[int, subprocess.Popen]] = []

    def start(self, cmd: list[str], instance: int, workdir: Path) -> subprocess.Popen:
        workdir.mkdir(parents=True, exist_ok=True)
        log = open(workdir / "sitl.out", "ab")
        p = subprocess.Popen(cmd, cwd=workdir, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        log.close()
        self.procs.append((instance, p))
        return p

    def dead(self):
        return [(i, p.returncode) for i, p in self.procs if p.poll() is not None]

    def stop(self, grace_s: float = 3.0) -> None:
        for _, p in self.procs:
            if p.poll() is None:
                p.terminate()
        deadline = time.monotonic() + grace_s
        for _, p in self.procs:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _args(argv):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", default=os.environ.get("FLEET_SITL_BIN"), help="the ardurover binary "
                    "(default: $FLEET_SITL_BIN)")
    ap.add_argument("--instances", default="0,1,2", help="SITL instance numbers, comma separated (ports 5760+10*i)")
    ap.add_argument("--sysids", default=None, help="sysids, comma separated (default: instance + 1)")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--scenario", help="homes = this scenario's robot starts (leader first)")
    src.add_argument("--homes", help="homes 'x,y,theta_deg;...' in metres around the origin")
    ap.add_argument("--metres-per-unit", type=float, default=1.0, help="the fleet config's [frame] metres_per_unit")
    ap.add_argument("--origin", default=",".join(map(str, SITL_DEFAULT_LAT_LON)),
                    help="LAT,LON of world (0, 0): the fleet config's [frame] home (write --origin=-35.3,149.1 "
                    "when LAT is negative)")
    ap.add_argument("--alt", type=float, default=584.0, help="home altitude, m")
    ap.add_argument("--workdir", default="/tmp/fleet-sitl", help="scratch directories <workdir>/I<i>")
    ap.add_argument("--defaults", default=None, help="defaults parameter file (default: the checkout's rover.parm)")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--wipe", action="store_true", help="-w on every start, not only the first")
    return ap.parse_args(argv)


def _plan(a):
    if not a.bin or not os.access(a.bin, os.X_OK):
        raise SystemExit(f"launch.py: --bin {a.bin!r} is not an executable ardurover (or set FLEET_SITL_BIN)")
    try:
        instances = [int(v) for v in a.instances.split(",")]
        sysids = [int(v) for v in a.sysids.split(",")] if a.sysids else [i + 1 for i in instances]
        origin = tuple(float(v) for v in a.origin.split(","))[:2]
    except ValueError:
        raise SystemExit("launch.py: --instances / --sysids / --origin must be comma-separated numbers") from None
    if len(sysids) != len(instances) or len(set(instances)) != len(instances):
        raise SystemExit("launch.py: --sysids must name one sysid per instance, instances must differ")
    if a.scenario:
        poses = scenario_poses_m(a.scenario, a.metres_per_unit)
    elif a.homes:
        poses = parse_homes(a.homes)
    else:
        poses = [(0.0, -10.0 * k, math.pi / 2) for k in range(len(instances))]  # a column, 10 m apart, north
    if len(poses) < len(instances):
        raise SystemExit(f"launch.py: {len(instances)} instances but only {len(poses)} homes")
    return instances, sysids, homes_from_poses(poses[:len(instances)], origin, a.alt)


def main(argv=None) -> int:
    a = _args(argv)
    instances, sysids, homes = _plan(a)
    defaults = a.defaults or default_params_file(a.bin)
    running = Instances()
    stop = {"why": None}

    def on_signal(signum, _frame):
        stop["why"] = signal.Signals(signum).name

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        for inst, sysid, home in zip(instances, sysids, homes):
            wd = Path(a.workdir) / f"I{inst}"
            wipe = a.wipe or not (wd / "eeprom.bin").exists()
            p = running.start(sitl_command(a.bin, inst, sysid, home, defaults, wipe, a.speedup), inst, wd)
            print(json.dumps({"instance": inst, "sysid": sysid, "port": port_of(inst), "home": home, "pid": p.pid,
                              "workdir": str(wd), "wiped": wipe}), flush=True)
        print(json.dumps({"launched": len(instances), "started_unix_s": time.time()}), flush=True)
        while stop["why"] is None:
            dead = running.dead()
            if dead:
                print(json.dumps({"died": dead}), flush=True)
                return 1
            time.sleep(0.2)
        return 0
    finally:
        running.stop()
        print(json.dumps({"stopped": len(running.procs), "why": stop["why"]}), flush=True)


if __name__ == "__main__":
    sys.exit(main())
