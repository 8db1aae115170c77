"""Three ArduPilot Rover SITL rovers in formation at small-rover scale, driven by `gcs run` over
TCP (issue 9): follower formation RMS over the second half (m and % of slot) and the leader's
cross-track error, computed from the tlog's GLOBAL_POSITION_INT by this file's own code (its own
tlog reader, flat-earth conversion and slot geometry: none of the project's metrics); the
classical baseline the same way; `gcs simulate` (the ideal in-process plant) on the same
scenarios for comparison; bring-up time from SITL start to mission start and what the GCS said
while the vehicles were not armable. Ends with one JSON line.

    FLEET_SITL_BIN=/work/sitl/ardupilot/build/sitl/bin/ardurover \\
        .venv/bin/python bench/sitl_formation.py [--paths line,arc] [--controllers fuzzy,baseline] \\
        [--duration-s 120] [--instances 0,1,2] [--out out/bench-sitl]

Each run starts the SITL fleet afresh (wiped parameters, homes = the scenario's starts), so the
bring-up time includes the EKF settling. ~(45 s + duration) per run; 4 runs by default.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import struct
import subprocess
import sys
import time
import tomllib
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SITL = ROOT / "deploy" / "sitl"
ORIGIN = (-35.363261, 149.165230)
EARTH_R_M = 6378137.0


# ------------------------------------------------------------------ independent tlog reading

def read_tlog_positions(path: Path, commands: dict | None = None) -> dict[int, np.ndarray]:
    """sysid -> (T, 5) array of (t_s, lat_deg, lon_deg, hdg_deg, time_boot_ms) from GLOBAL_POSITION_INT
    (msg id 33) frames in a MAVProxy tlog (8-byte big-endian microseconds, then a MAVLink frame);
    ``commands`` (if given) gets target sysid -> list of (t_s, vx_m_s, yaw_rate_rad_s) of the
    SET_POSITION_TARGET_LOCAL_NED (msg id 84) the GCS sent."""
    data = path.read_bytes()
    out: dict[int, list] = {}
    k = 0
    while k + 8 < len(data):
        t_us = struct.unpack_from(">Q", data, k)[0]
        j = k + 8
        if data[j] == 0xFD and j + 10 <= len(data):
            plen, incompat = data[j + 1], data[j + 2]
            sysid, msgid = data[j + 5], int.from_bytes(data[j + 7:j + 10], "little")
            payload = data[j + 10:j + 10 + plen]
            size = 12 + plen + (13 if incompat & 1 else 0)
        elif data[j] == 0xFE and j + 6 <= len(data):
            plen = data[j + 1]
            sysid, msgid = data[j + 3], data[j + 5]
            payload = data[j + 6:j + 6 + plen]
            size = 8 + plen
        else:
            k += 1  # not a record start: resynchronise
            continue
        if msgid == 33:
            payload = payload + bytes(28 - len(payload))  # MAVLink 2 trims trailing zeros
            boot_ms, lat, lon, _alt, _ralt, _vx, _vy, _vz, hdg = struct.unpack_from("<IiiiihhhH", payload)
            out.setdefault(sysid, []).append((t_us / 1e6, lat / 1e7, lon / 1e7, hdg / 100.0, boot_ms))
        elif msgid == 84 and commands is not None:
            payload = payload + bytes(53 - len(payload))
            f = struct.unpack_from("<I11fHBBB", payload)
            commands.setdefault(f[13], []).append((t_us / 1e6, f[4], f[11]))
        k = j + size
    return {s: np.array(v) for s, v in out.items()}


def to_local_m(lat, lon):
    """Equirectangular east, north metres around ORIGIN."""
    lat0 = math.radians(ORIGIN[0])
    east = np.radians(lon - ORIGIN[1]) * EARTH_R_M * math.cos(lat0)
    north = np.radians(lat - ORIGIN[0]) * EARTH_R_M
    return east, north


def evaluate(tlog: Path, scenario: Path, t_start_unix: float, duration_s: float) -> dict:
    """Formation RMS of each follower over the second half and the leader's cross-track error."""
    sc = tomllib.loads(scenario.read_text())
    cmds: dict = {}
    pos = read_tlog_positions(tlog, cmds)
    grid = np.arange(t_start_unix + duration_s / 2, t_start_unix + duration_s, 0.1)
    series = {}
    for sysid, a in pos.items():
        a = a[(a[:, 0] > t_start_unix - 5) & (a[:, 0] < t_start_unix + duration_s + 5)]
        if len(a) < 10:
            continue
        e, n = to_local_m(a[:, 1], a[:, 2])
        th = np.unwrap(np.radians(90.0 - a[:, 3]))  # compass -> CCW from east
        series[sysid] = tuple(np.interp(grid, a[:, 0], v) for v in (e, n, th))
    lx, ly, lth = series[1]
    p = sc["path"]
    if p["kind"] == "line":
        h = math.radians(p["heading_deg"])
        ct = (lx - p["start"][0]) * -math.sin(h) + (ly - p["start"][1]) * math.cos(h)
    else:
        ct = np.hypot(lx - p["center"][0], ly - p["center"][1]) - p["radius"]
    res = {"leader_cross_track_rms_m": float(np.sqrt(np.mean(ct ** 2))),
           "leader_cross_track_max_m": float(np.max(np.abs(ct))), "followers": {}}
    for k, f in enumerate(sc["followers"], start=2):
        dx, dy = f["offset"]
        sx = lx + dx * np.cos(lth) - dy * np.sin(lth)
        sy = ly + dx * np.sin(lth) + dy * np.cos(lth)
        fx, fy, _ = series[k]
        d = np.hypot(fx - sx, fy - sy)
        slot = math.hypot(dx, dy)
        rms = float(np.sqrt(np.mean(d ** 2)))
        res["followers"][f["name"]] = {"rms_m": round(rms, 3), "max_m": round(float(d.max()), 3),
                                       "rms_pct_of_slot": round(100 * rms / slot, 1), "slot_m": round(slot, 2),
                                       **speed_oscillation(cmds.get(k, []), grid)}
    res["leader_cross_track_rms_m"] = round(res["leader_cross_track_rms_m"], 3)
    res["leader_cross_track_max_m"] = round(res["leader_cross_track_max_m"], 3)
    return res


def speed_oscillation(cmds, grid) -> dict:
    """The commanded speed over the evaluation window: std, peak-to-peak and the period of its
    strongest oscillation (FFT of the 10 Hz resampled command, mean removed)."""
    if len(cmds) < 20:
        return {}
    c = np.array(cmds)
    v = np.interp(grid, c[:, 0], c[:, 1])
    spec = np.abs(np.fft.rfft(v - v.mean()))
    freq = np.fft.rfftfreq(len(v), 0.1)
    k = int(np.argmax(spec[1:]) + 1) if len(spec) > 1 else 0
    return {"speed_cmd_std_m_s": round(float(v.std()), 3), "speed_cmd_p2p_m_s": round(float(np.ptp(v)), 3),
            "speed_cmd_peak_period_s": round(float(1.0 / freq[k]), 1) if k else None}


def reevaluate(out: Path, duration_s: float) -> dict:
    """Evaluate the runs already in ``out`` again (same code as a fresh run)."""
    runs = {}
    for d in sorted(out.glob("sitl_*-*")):
        if d.name.endswith("-simulate") or not (d / "gcs.log").exists():
            continue
        start = [ln for ln in (d / "gcs.log").read_text().splitlines() if "mission starts" in ln]
        path, ctl = d.name[len("sitl_"):].split("-")
        if start:
            runs[f"{path}-{ctl}"] = evaluate(d / "fleet.tlog", SITL / f"sitl_{path}.toml", _log_time(start[0]),
                                             duration_s)
    return runs


# ------------------------------------------------------------------ one run

def _config(tmp: Path, scenario: Path, controller: str, instances, duration_s: float) -> Path:
    text = (SITL / "fleet-sitl.toml").read_text()
    for k, i in enumerate(instances):
        text = text.replace(f"tcp://127.0.0.1:{5760 + 10 * k}", f"tcp://127.0.0.1:{5760 + 10 * i}")
    text = text.replace('scenario = "sitl_line.toml"', f'scenario = "{scenario}"')
    text = re.sub(r'gains = "\.\./gains/([\w.-]+)"', lambda m: f'gains = "{ROOT / "deploy/gains" / m.group(1)}"\n'
                  f'controller = "{controller}"\nduration_s = {duration_s}', text)
    text = text.replace('tlog = "../../out/sitl/fleet.tlog"', f'tlog = "{tmp / "fleet.tlog"}"')
    cfg = tmp / "fleet.toml"
    cfg.write_text(text)
    return cfg


def _log_time(line: str) -> float:
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()


def run_one(binary: str, scenario: Path, controller: str, instances, duration_s: float, out: Path) -> dict:
    tmp = out / f"{scenario.stem}-{controller}"
    tmp.mkdir(parents=True, exist_ok=True)
    cfg = _config(tmp, scenario, controller, instances, duration_s)
    launch_log = open(tmp / "launch.log", "w")
    t_sitl = time.time()
    sitl = subprocess.Popen([sys.executable, str(SITL / "launch.py"), "--bin", binary, "--scenario", str(scenario),
                             "--instances", ",".join(map(str, instances)), "--sysids", "1,2,3", "--workdir", str(tmp / "work"),
                             "--wipe", f"--origin={ORIGIN[0]},{ORIGIN[1]}"], stdout=launch_log,
                            stderr=subprocess.STDOUT)
    try:
        time.sleep(2.0)  # SITL opens its TCP ports; gcs run retries its connections anyway
        if sitl.poll() is not None:
            return {"error": f"launcher exit {sitl.returncode}", "log_tail": (tmp / "launch.log").read_text()[-1500:]}
        with open(tmp / "gcs.log", "w") as glog:
            gcs = subprocess.run([sys.executable, "-m", "gcs.cli", "run", "--config", str(cfg), "--out",
                                  str(tmp / "out"), "--no-figures"], cwd=ROOT, stdout=glog, stderr=subprocess.STDOUT,
                                 timeout=duration_s + 300)
    finally:
        sitl.terminate()
        sitl.wait(20)
        launch_log.close()
    log = (tmp / "gcs.log").read_text()
    start = [ln for ln in log.splitlines() if "mission starts" in ln]
    if gcs.returncode != 0 or not start:
        return {"error": f"gcs run exit {gcs.returncode}", "log_tail": log[-1500:]}
    t_mission = _log_time(start[0])
    shown = sorted({re.sub(r"^.*?: (vehicle refused|no answer|parameter check)", r"\1", ln).strip()
                    for ln in log.splitlines() if re.search(r"vehicle refused|no answer while|parameter check", ln)})
    res = evaluate(tmp / "fleet.tlog", scenario, t_mission, duration_s)
    res |= {"bringup_s": round(t_mission - t_sitl, 1), "gcs_showed": shown[:12]}
    return res


def simulate(scenario: Path, out: Path) -> dict:
    d = out / f"{scenario.stem}-simulate"
    gains = re.search(r'^gains = "\.\./gains/([\w.-]+)"', (SITL / "fleet-sitl.toml").read_text(), re.M).group(1)
    subprocess.run([sys.executable, "-m", "gcs.cli", "simulate", "--scenario", str(scenario), "--gains",
                    str(ROOT / "deploy/gains" / gains), "--controller", "both", "--out", str(d), "--no-figures"],
                   cwd=ROOT, check=True, capture_output=True, timeout=600)
    m = json.loads((d / "metrics.json").read_text())
    pick = {}
    for name, part in (("fuzzy", m), ("baseline", m.get("baseline"))):
        if part:
            pick[name] = {k: {"rms_m": round(v["formation_rms"], 3), "rms_pct_of_slot": round(
                v["formation_rms_pct_of_slot"], 1)} for k, v in part["followers"].items()}
    return pick


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="SITL formation bench (issue 9)")
    ap.add_argument("--bin", default=os.environ.get("FLEET_SITL_BIN"))
    ap.add_argument("--paths", default="line,arc")
    ap.add_argument("--controllers", default="fuzzy,baseline")
    ap.add_argument("--duration-s", type=float, default=120.0)
    ap.add_argument("--instances", default="0,1,2")
    ap.add_argument("--out", default=str(ROOT / "out" / "bench-sitl"))
    ap.add_argument("--reevaluate", action="store_true", help="only evaluate the runs already in --out")
    a = ap.parse_args(argv)
    if a.reevaluate:
        print(json.dumps({"bench": "sitl_formation", "reevaluated": reevaluate(Path(a.out), a.duration_s)}))
        return 0
    if not a.bin or not os.access(a.bin, os.X_OK):
        print("bench/sitl_formation.py: set FLEET_SITL_BIN or --bin to the ardurover binary", file=sys.stderr)
        return 2
    out = Path(a.out)
    instances = [int(v) for v in a.instances.split(",")]
    result = {"bench": "sitl_formation", "duration_s": a.duration_s, "runs": {}, "simulate": {}}
    for path in a.paths.split(","):
        scenario = SITL / f"sitl_{path}.toml"
        for ctl in a.controllers.split(","):
            r = run_one(a.bin, scenario, ctl, instances, a.duration_s, out)
            result["runs"][f"{path}-{ctl}"] = r
            print(f"# {path}-{ctl}: {json.dumps(r)}", file=sys.stderr, flush=True)
        result["simulate"][path] = simulate(scenario, out)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
