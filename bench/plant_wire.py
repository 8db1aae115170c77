"""Issue 9's x80 formation over the wire: `gcs run` with three `python -m sim.rover --plant P` processes
(MAVLink over UDP, no Zenoh), the same geometry and gains as ``bench/plant_identify.py --weave``.

    python bench/plant_wire.py --plant ardupilot --time-factor 2     # ~80 s wall for 150 s of mission
    python bench/plant_wire.py --plant unicycle

Compares what the GCS measured over the wire (its metrics.json: RMS over the second half) with the
in-process closed loop on the same plant. Ends with one JSON line; every process it starts is ended.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
from contextlib import ExitStack
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from fleetbase.ports import free_port  # noqa: E402
from gcs.commands.demo import GCS, HOME, stop_process  # noqa: E402
from plant_identify import weave, x80_scenario  # noqa: E402
from sim.plant import ArduPilotParams  # noqa: E402

import socket  # noqa: E402


def scenario_toml(d: dict) -> str:
    def val(v):
        return json.dumps(v) if not isinstance(v, str) else f'"{v}"'
    out = []
    for sec in ("scenario", "path", "vehicle", "leader"):
        out += [f"[{sec}]"] + [f"{k} = {val(v)}" for k, v in d[sec].items()]
    for f in d["followers"]:
        out += ["[[followers]]"] + [f"{k} = {val(v)}" for k, v in f.items()]
    return "\n".join(out) + "\n"


def run(plant: str, factor: float, duration_s: float, tmp: Path) -> dict:
    d = x80_scenario(plant, duration_s=duration_s)
    mpu = d["vehicle"]["plant_metres_per_unit"]
    (tmp / "x80.toml").write_text(scenario_toml(d))
    starts = [d["leader"]["start"]] + [f["start"] for f in d["followers"]]
    ports = [free_port(socket.SOCK_DGRAM) for _ in starts]
    names = ["leader"] + [f["name"] for f in d["followers"]]
    rovers = "".join(f'\n[[rovers]]\nrole = "{n}"\nurl = "udp://127.0.0.1:{p}"\nsysid = {i + 1}\n'
                     for i, (n, p) in enumerate(zip(names, ports)))
    (tmp / "fleet.toml").write_text(
        f'[fleet]\nname = "w"\nscenario = "{tmp / "x80.toml"}"\ngains = "{ROOT / "deploy/gains/fleet.toml"}"\n'
        f'time_factor = {factor}\nduration_s = {duration_s}\n'
        f'[frame]\nhome_lat_deg = {HOME[0]}\nhome_lon_deg = {HOME[1]}\nmetres_per_unit = {mpu}\n{rovers}')
    with ExitStack() as stack:
        procs = []
        for i, ((x, y, h), p) in enumerate(zip(starts, ports)):
            log = stack.enter_context(open(tmp / f"rover{i + 1}.log", "w"))
            cmd = [sys.executable, "-m", "sim.rover", "--fleet", "w", "--sysid", str(i + 1), f"--start={x},{y},{h}",
                   "--no-zenoh", "--mavlink", f"udpin:127.0.0.1:{p}", "--time-factor", str(factor),
                   "--rate-hz", str(round(50 * factor)), "--home-lat", str(HOME[0]), "--home-lon", str(HOME[1]),
                   "--metres-per-unit", str(mpu), "--max-speed", str(d["vehicle"]["max_speed"]),
                   "--max-turn-rate", "1.0", "--max-accel", str(d["vehicle"]["max_accel"]),
                   "--plant", plant, "--log-level", "WARNING"]
            procs.append(subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=log))
            stack.callback(stop_process, procs[-1])
        log = stack.enter_context(open(tmp / "gcs.log", "w"))
        gcs = subprocess.Popen([*GCS, "run", "--config", str(tmp / "fleet.toml"), "--out", str(tmp / "out"),
                                "--no-figures"], cwd=ROOT, stdout=log, stderr=log)
        stack.callback(stop_process, gcs)
        try:
            gcs.wait(timeout=duration_s / factor + 300)
        except subprocess.TimeoutExpired:
            raise SystemExit("gcs run did not end; its log ends:\n" + (tmp / "gcs.log").read_text()[-3000:])
    m = json.loads((tmp / "out/metrics.json").read_text())
    slot = math.hypot(*d["followers"][0]["offset"])
    return {"plant": plant, "wire": {n: {"rms_m": round(f["formation_rms"] * mpu, 3),
                                         "rms_pct": round(f["formation_rms_pct_of_slot"], 1),
                                         "max_m": round(f["formation_max"] * mpu, 2)}
                                     for n, f in m["followers"].items()},
            "slot_m": round(slot * mpu, 2), "duration_s": m["duration_s"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plant", choices=("unicycle", "ardupilot"), default="ardupilot")
    ap.add_argument("--time-factor", type=float, default=2.0)
    ap.add_argument("--duration-s", type=float, default=150.0)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="plant_wire_") as t:
        wire = run(a.plant, a.time_factor, a.duration_s, Path(t))
    print(wire, flush=True)
    inproc = weave([]) if a.plant == "unicycle" else weave([ArduPilotParams().delay_s])
    wire["in_process"] = {k: v for k, v in inproc[-1].items() if k in ("right", "left")}
    print(json.dumps({"bench": "plant_wire", **wire}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
