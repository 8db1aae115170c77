"""The start approach over the wire: `gcs run` with simulated rovers on a scenario whose start needs one.

    .venv/bin/python bench/approach_live.py [--scenario deploy/scenarios/quadrants.toml] [--mission-s 300]
        [--time-factor 10] [--keep DIR]

Starts a Zenoh router (127.0.0.1, plain tcp: a throwaway local run, ``--insecure``), one `python -m sim.rover`
process with every robot of the scenario at its start pose, and `gcs run` for --mission-s mission seconds at
--time-factor. Checks that gcs run logged "start approach planned" and compares the metrics it wrote from the
telemetry it received with the in-process harness (gcs.lab.closedloop.run, surface tables, same gains) over the
same mission time, with the approach (the default) and without it (``approach = false``): the live run should
sit with the first. Ends with one JSON line. Every process is ended before it returns.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import subprocess
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HOME = (47.397742, 8.545594)


def _in_process(sc, gains, duration_s: float) -> dict:
    from gcs.control.formation import FuzzyFormationController
    from gcs.lab.closedloop import run
    from gcs.metrics import summarize

    return summarize(run(sc, FuzzyFormationController(sc.formation(), gains, surface=True), duration_s=duration_s), sc)


def _live(sc_path: Path, sc, mission_s: float, factor: float, tmp: Path) -> tuple[dict, str]:
    from fleetbase.ports import free_port
    from gcs.commands.demo import GCS, stop_process

    port = free_port()
    with ExitStack() as stack:
        def start(name, cmd, **kw):
            log = stack.enter_context(open(tmp / f"{name}.log", "w"))
            p = subprocess.Popen(cmd, cwd=ROOT, stderr=log, stdout=kw.pop("stdout", log), **kw)
            stack.callback(stop_process, p)
            return p

        router = start("router", [sys.executable, "-m", "gcs.io.router", "--listen", f"tcp/127.0.0.1:{port}",
                                  "--insecure"], stdout=subprocess.PIPE, text=True)
        if "ready" not in router.stdout.readline():
            raise SystemExit("approach_live: the router did not start")
        rover = [sys.executable, "-m", "sim.rover", "--fleet", "a", "--time-factor", str(factor), "--rate-hz",
                 str(round(10 * factor)), "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]), "--log-level",
                 "WARNING", "--zenoh-mode", "client", "--zenoh-connect", f"tcp/127.0.0.1:{port}", "--insecure"]
        for i, r in enumerate(sc.robots):
            x, y, th = r.start
            rover += ["--sysid", str(i + 1), f"--start={x},{y},{math.degrees(th)}"]
        start("rovers", rover)
        rovers = "".join(f'\n[[rovers]]\nrole = "{r.name}"\nurl = "zenoh://a/{i + 1}"\n' for i, r in enumerate(sc.robots))
        cfg = tmp / "fleet.toml"
        cfg.write_text(f'[fleet]\nname = "a"\nscenario = "{sc_path}"\ntime_factor = {factor}\nduration_s = {mission_s}\n'
                       f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\n'
                       f'[zenoh]\nmode = "client"\nconnect = ["tcp/127.0.0.1:{port}"]\n[security]\ninsecure = true\n'
                       + rovers)
        gcs = start("gcs", [*GCS, "run", "--config", str(cfg), "--out", str(tmp / "out")])
        gcs.wait(timeout=120 + 3 * mission_s / factor)
    log = (tmp / "gcs.log").read_text()
    line = next((ln for ln in log.splitlines() if "start approach" in ln), "")
    return json.loads((tmp / "out" / "metrics.json").read_text()), line


def main(argv=None) -> int:
    from gcs.control.gains import load_gains
    from gcs.data import DEFAULT_GAINS_NAME, gains_path
    from gcs.scenario import load_scenario

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "deploy" / "scenarios" / "quadrants.toml")
    ap.add_argument("--mission-s", type=float, default=300.0)
    ap.add_argument("--time-factor", type=float, default=10.0)
    ap.add_argument("--keep", type=Path, default=None, help="keep the logs and the run's out/ here")
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    gains = load_gains(gains_path(DEFAULT_GAINS_NAME))
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="approach_live-"))
    tmp.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    live, line = _live(args.scenario.resolve(), sc, args.mission_s, args.time_factor, tmp)
    with_ap = _in_process(sc, gains, args.mission_s)
    without = _in_process(dataclasses.replace(sc, approach=False), gains, args.mission_s)
    print(f"gcs run logged: {line.strip() or '(no start approach line)'}")
    res = {"scenario": str(args.scenario.relative_to(ROOT) if args.scenario.is_relative_to(ROOT) else args.scenario),
           "mission_s": args.mission_s, "time_factor": args.time_factor, "approach_planned_logged": "planned" in line,
           "live": _summary(live), "in_process_approach": _summary(with_ap),
           "in_process_no_approach": _summary(without), "wall_s": round(time.perf_counter() - t0, 1), "dir": str(tmp)}
    for k in ("live", "in_process_approach", "in_process_no_approach"):
        print(f"{k:24s} {res[k]}")
    print(json.dumps(res))
    return 0 if res["approach_planned_logged"] else 1


def _summary(m: dict) -> dict:
    """The leader's settling time and final cross-track error and each follower's RMS (% of slot) of a metrics
    dict (gcs.metrics.summarize)."""
    lead = m.get("leader", {})
    out = {"leader_settling_s": lead.get("settling_time_s"), "leader_final_cross_track": round(lead.get("final_cross_track", 0), 2)}
    for name, f in (m.get("followers") or {}).items():
        out[name] = round(f.get("formation_rms_pct_of_slot", float("nan")), 2)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
