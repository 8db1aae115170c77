"""Identify ArduPilot Rover SITL's response to GUIDED speed + turn-rate setpoints, and compare it
with sim/plant.py's "ardupilot" model.

    FLEET_SITL_BIN=/path/to/ardurover python bench/plant_identify.py --instance 10 \\
        --png docs/plant-steps.png --log out/plant_identify/log.npz
    python bench/plant_identify.py --from-log out/plant_identify/log.npz --png docs/plant-steps.png
    python bench/plant_identify.py --model-only     # no SITL: the model's steps (docs/plant-steps.png)
    python bench/plant_identify.py --weave 0 0.1 0.2  # no SITL: issue 9's x80 weave, ideal vs firmware-like

One SITL rover (instance -I<N>, MAVLink on TCP 5760+10N, stock rover.parm) is started in a scratch
directory, put in GUIDED and armed (both retried until the EKF accepts them), then driven with
SET_POSITION_TARGET_LOCAL_NED (BODY_NED, type_mask 0x5C7) at 10 Hz through the step programme
PROGRAM: speed 0 -> 1 -> 2 -> 1 m/s, then turn rate +-0.3 and +-0.8 rad/s at 1.5 m/s. Forward speed
(LOCAL_POSITION_NED velocity along the ATTITUDE yaw) and yaw rate (ATTITUDE.yawspeed) are logged
with their receive time, as the GCS sees them. The model is then run on the same setpoints (held
between sends, times as sent) and its input delay is fitted by grid search; per step the 10-90 %
rise time, overshoot and settling value of both are printed. Ends with one JSON line. Every process
it starts is ended in ``finally``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.kinematics import VehicleLimits, limit_command  # noqa: E402
from sim.plant import ArduPilotParams, ardupilot_step, initial_state  # noqa: E402

RATE_HZ = 10.0
TYPE_MASK = 0x5C7
# (duration_s, speed_m_s, yaw_rate_rad_s): one row per segment
PROGRAM = (
    (3.0, 0.0, 0.0), (10.0, 1.0, 0.0), (10.0, 2.0, 0.0), (10.0, 1.0, 0.0),
    (8.0, 1.5, 0.0), (6.0, 1.5, 0.3), (6.0, 1.5, -0.3), (5.0, 1.5, 0.0),
    (5.0, 1.5, 0.8), (5.0, 1.5, -0.8), (5.0, 1.5, 0.0), (4.0, 0.0, 0.0),
)
ROVER_PARM = "Tools/autotest/default_params/rover.parm"


def command_at(t_s: float):
    t = 0.0
    for dur, v, w in PROGRAM:
        if t_s < t + dur:
            return v, w
        t += dur
    return 0.0, 0.0


def program_length_s() -> float:
    return sum(p[0] for p in PROGRAM)


# ------------------------------------------------------------------ SITL run


def _defaults_file(binary: Path, scratch: Path) -> Path:
    """rover.parm of the checkout the binary was built from (build/sitl/bin/ardurover -> checkout)."""
    for up in binary.resolve().parents:
        cand = up / ROVER_PARM
        if cand.exists():
            return cand
    raise SystemExit(f"{ROVER_PARM} not found above {binary}")


def start_sitl(binary: Path, instance: int, scratch: Path):
    parm = _defaults_file(binary, scratch)
    cmd = [str(binary), "--model", "rover", "--speedup", "1", "--defaults", str(parm), "-I", str(instance),
           "--sysid", "1", "--home", "47.397742,8.545594,488,0", "--serial0", "tcp:0", "-w"]
    log = open(scratch / "sitl.log", "wb")
    return subprocess.Popen(cmd, cwd=scratch, stdout=log, stderr=subprocess.STDOUT)


def _connect(port: int, deadline_s: float):
    from pymavlink import mavutil  # bench only: the project's own code never uses mavutil
    while True:
        try:
            m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190)
            if m.wait_heartbeat(timeout=5) is not None:
                return m
        except OSError:
            pass
        if time.monotonic() > deadline_s:
            raise SystemExit(f"no heartbeat from SITL on TCP {port}")
        time.sleep(1.0)


def _command(m, cmd_id: int, *params, timeout_s: float = 1.0) -> int | None:
    m.mav.command_long_send(1, 1, cmd_id, 0, *(list(params) + [0.0] * (7 - len(params))))
    ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout_s)
    while ack is not None and ack.command != cmd_id:
        ack = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout_s)
    return None if ack is None else ack.result


def _mode(m, timeout_s: float = 3.0) -> int | None:
    """The vehicle's custom mode from its next HEARTBEAT."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if hb is not None and hb.get_srcSystem() == 1 and hb.type == 10:
            return hb.custom_mode
    return None


def _intervals(m) -> int:
    """ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT as fast as Rover accepts (it refuses rates
    above its scheduler's limit: "Requested rate ... too fast"). Returns the interval in us."""
    for us in (20000, 40000, 50000, 100000):
        if all(_command(m, 511, msg_id, us) == 0 for msg_id in (30, 32, 33)):
            return us
    raise SystemExit("SET_MESSAGE_INTERVAL refused even at 10 Hz")


def bring_up(m, deadline_s: float) -> float:
    """Arm (retried while the EKF settles), then GUIDED (custom mode 15) until the HEARTBEAT shows it,
    message intervals. Returns the seconds taken."""
    t0 = time.monotonic()
    while _command(m, 400, 1) != 0:  # MAV_CMD_COMPONENT_ARM_DISARM
        if time.monotonic() > deadline_s:
            raise SystemExit("arming refused until the deadline")
        time.sleep(1.0)
    while _command(m, 176, 1, 15) != 0 or _mode(m) != 15:  # MAV_CMD_DO_SET_MODE
        if time.monotonic() > deadline_s:
            raise SystemExit("GUIDED refused until the deadline")
        time.sleep(1.0)
    while m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1.0) is None:
        _intervals(m)
        if time.monotonic() > deadline_s:
            raise SystemExit("no LOCAL_POSITION_NED until the deadline")
    print(f"telemetry interval {_intervals(m)} us", flush=True)
    return time.monotonic() - t0


def drive(m) -> dict:
    """Send PROGRAM at RATE_HZ and log setpoints and telemetry (receive times, monotonic)."""
    cmd_t, cmd_v, cmd_w = [], [], []
    tel_t, tel_v, tel_w, tel_yaw = [], [], [], []
    yaw, vn, ve = 0.0, 0.0, 0.0
    t0 = time.monotonic()
    k = 0
    end = program_length_s()
    while True:
        due = t0 + k / RATE_HZ
        now = time.monotonic()
        if now >= due:
            t = now - t0
            if t > end:
                break
            v, w = command_at(t)
            # BODY_NED: vx forward; yaw_rate about NED z (positive clockwise): our w is CCW-positive
            m.mav.set_position_target_local_ned_send(0, 1, 1, 8, TYPE_MASK, 0, 0, 0, v, 0, 0, 0, 0, 0, 0, -w)
            cmd_t.append(t), cmd_v.append(v), cmd_w.append(w)
            k += 1
            continue
        msg = m.recv_match(type=["ATTITUDE", "LOCAL_POSITION_NED"], blocking=True, timeout=max(0.0, due - now))
        if msg is None:
            continue
        if msg.get_type() == "ATTITUDE":
            yaw = msg.yaw
            tel_t.append(time.monotonic() - t0), tel_v.append(vn * math.cos(yaw) + ve * math.sin(yaw))
            tel_w.append(-msg.yawspeed), tel_yaw.append(-yaw)
        else:
            vn, ve = msg.vx, msg.vy
    return {k_: np.array(v_) for k_, v_ in dict(cmd_t=cmd_t, cmd_v=cmd_v, cmd_w=cmd_w, tel_t=tel_t, tel_v=tel_v,
                                                 tel_w=tel_w, tel_yaw=tel_yaw).items()}


def run_sitl(binary: Path, instance: int) -> tuple[dict, float]:
    port = 5760 + 10 * instance
    with tempfile.TemporaryDirectory(prefix="plant_sitl_") as d:
        proc = start_sitl(binary, instance, Path(d))
        try:
            deadline = time.monotonic() + 180.0
            m = _connect(port, deadline)
            up_s = bring_up(m, deadline)
            log = drive(m)
            _command(m, 176, 1, 4)  # HOLD
            _command(m, 400, 0)     # disarm
            m.close()
            return log, up_s
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


# ------------------------------------------------------------------ model and fit


def simulate(log: dict, params: ArduPilotParams, dt_s: float = 0.02):
    """The model on the logged setpoints (held between sends); returns (t, v, w) on a dt_s grid."""
    t = np.arange(0.0, log["cmd_t"][-1] + 1.0, dt_s)
    idx = np.searchsorted(log["cmd_t"], t, side="right") - 1
    vc = np.where(idx >= 0, log["cmd_v"][np.maximum(idx, 0)], 0.0)
    wc = np.where(idx >= 0, log["cmd_w"][np.maximum(idx, 0)], 0.0)
    st = initial_state((1,), params, dt_s)
    x = y = th = np.zeros(1)
    v_out, w_out = np.empty_like(t), np.empty_like(t)
    for i in range(len(t)):
        v_out[i], w_out[i] = st.v[0], st.w[0]
        x, y, th, st = ardupilot_step(x, y, th, vc[i:i + 1], wc[i:i + 1], st, params, dt_s)
    return t, v_out, w_out


def errors(log: dict, params: ArduPilotParams) -> tuple[float, float]:
    t, v, w = simulate(log, params)
    tt = log["tel_t"]
    ok = tt <= t[-1]
    ev = np.interp(tt[ok], t, v) - log["tel_v"][ok]
    ew = np.interp(tt[ok], t, w) - log["tel_w"][ok]
    return float(np.sqrt(np.mean(ev ** 2))), float(np.sqrt(np.mean(ew ** 2)))


def fit_delay(log: dict, base: ArduPilotParams) -> tuple[float, list]:
    grid = np.round(np.arange(0.0, 0.41, 0.02), 3)
    rows = []
    for d in grid:
        ev, ew = errors(log, base.with_(delay_s=float(d)))
        rows.append((float(d), ev, ew))
    best = min(rows, key=lambda r: r[1] / 0.1 + r[2] / 0.03)  # speed and turn-rate errors, each by its scale
    return best[0], rows


def step_metrics(t, y, t_step: float, y0: float, y1: float, window_s: float) -> dict:
    """10-90 % rise time, dead time (first 10 %), overshoot (%) and mean of the last 2 s of one step."""
    sel = (t >= t_step) & (t < t_step + window_s)
    ts, ys = t[sel] - t_step, y[sel]
    frac = (ys - y0) / (y1 - y0)
    def first(level):
        i = np.flatnonzero(frac >= level)
        return float(ts[i[0]]) if len(i) else math.nan
    t10, t90 = first(0.1), first(0.9)
    final = float(np.mean(ys[ts >= window_s - 2.0]))
    return {"dead_s": t10, "rise_10_90_s": t90 - t10, "overshoot_pct": float(100 * (np.max(frac) - 1.0)),
            "final": final}


STEPS = (  # (name, start time in PROGRAM, quantity, from, to, window)
    ("speed 0->1", 3.0, "v", 0.0, 1.0, 10.0), ("speed 1->2", 13.0, "v", 1.0, 2.0, 10.0),
    ("speed 2->1", 23.0, "v", 2.0, 1.0, 10.0), ("turn 0->+0.3", 41.0, "w", 0.0, 0.3, 6.0),
    ("turn +0.3->-0.3", 47.0, "w", 0.3, -0.3, 6.0), ("turn 0->+0.8", 58.0, "w", 0.0, 0.8, 5.0),
    ("turn +0.8->-0.8", 63.0, "w", 0.8, -0.8, 5.0),
)


def compare(log: dict, params: ArduPilotParams) -> list[dict]:
    t, v, w = simulate(log, params)
    out = []
    for name, t0, q, a, b, win in STEPS:
        meas = step_metrics(log["tel_t"], log["tel_" + q], t0, a, b, win)
        model = step_metrics(t, v if q == "v" else w, t0, a, b, win)
        out.append({"step": name, "sitl": meas, "model": model})
    return out


def program_log(dt_s: float = 1.0 / RATE_HZ) -> dict:
    """PROGRAM's setpoints as sent at RATE_HZ, without telemetry (the model alone)."""
    t = np.arange(0.0, program_length_s(), dt_s)
    return {"cmd_t": t, "cmd_v": np.array([command_at(x)[0] for x in t]),
            "cmd_w": np.array([command_at(x)[1] for x in t])}


def _unicycle_speed(log: dict, accel_m_s2: float, dt_s: float = 0.02):
    """The ideal unicycle with the scenario's acceleration limit (sim.kinematics.limit_command)."""
    t = np.arange(0.0, log["cmd_t"][-1] + 1.0, dt_s)
    idx = np.maximum(np.searchsorted(log["cmd_t"], t, side="right") - 1, 0)
    lim = VehicleLimits(max_speed=5.0, max_turn_rate=2.0, max_accel=accel_m_s2)
    v, out = np.zeros(1), np.empty_like(t)
    for i, k in enumerate(idx):
        v, _ = limit_command(log["cmd_v"][k:k + 1], 0.0, v, lim, dt_s)
        out[i] = v[0]
    return t, out


def figure(log: dict, params: ArduPilotParams, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t, v, w = simulate(log, params)
    measured = "tel_t" in log
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    a1.step(log["cmd_t"], log["cmd_v"], where="post", color="0.6", lw=1, label="setpoint")
    tu, vu = _unicycle_speed(log, params.accel_max_m_s2)
    a1.plot(tu, vu, color="C2", lw=1, label=f"ideal unicycle, max_accel {params.accel_max_m_s2:g} m/s^2")
    if measured:
        a1.plot(log["tel_t"], log["tel_v"], color="C0", lw=1.5, label="SITL (LOCAL_POSITION_NED along yaw)")
    a1.plot(t, v, color="C3", lw=1.2, ls="--", label=f"sim/plant.py ardupilot (delay {params.delay_s:.2f} s)")
    a1.set_ylabel("forward speed [m/s]")
    a1.legend(loc="upper left", fontsize=8)
    a2.step(log["cmd_t"], log["cmd_w"], where="post", color="0.6", lw=1, label="setpoint (= ideal unicycle)")
    if measured:
        a2.plot(log["tel_t"], log["tel_w"], color="C0", lw=1.5, label="SITL (ATTITUDE.yawspeed, CCW +)")
    a2.plot(t, w, color="C3", lw=1.2, ls="--", label="sim/plant.py ardupilot")
    a2.set_ylabel("turn rate [rad/s]")
    a2.set_xlabel("time since the first setpoint [s]")
    a2.legend(loc="lower left", fontsize=8)
    fig.suptitle("ArduPilot Rover SITL vs the firmware-like plant: GUIDED BODY_NED 0x5C7 setpoints at 10 Hz"
                 if measured else "The firmware-like plant (ArduPilot Rover 4.8 source + SITL model parameters; "
                 "no SITL run yet)\nGUIDED BODY_NED 0x5C7 setpoints at 10 Hz")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def x80_scenario(plant: str, duration_s: float = 150.0, s: float = 80.0) -> dict:
    """Issue 9's run in paper-sized units (x s, metres_per_unit 1/s): a line at 1.5 m/s, slots
    (-6, -+4) m, wheelbase 0.65 m, 3 m/s, 1 rad/s, 1 m/s^2, homes 10 m apart."""
    return {"scenario": {"name": "x80", "duration_s": duration_s, "dt_s": 0.1, "v_d": 1.5 * s},
            "path": {"kind": "line", "start": [0.0, 0.0], "heading_deg": 0.0},
            "vehicle": {"wheelbase": 0.65 * s, "max_speed": 3.0 * s, "max_turn_rate": 1.0, "max_accel": 1.0 * s,
                        "plant": plant, "plant_metres_per_unit": 1 / s},
            "leader": {"start": [0.0, 0.0, 0.0]},
            "followers": [{"name": "right", "offset": [-6 * s, -4 * s], "start": [0.0, -10 * s, 0.0]},
                          {"name": "left", "offset": [-6 * s, 4 * s], "start": [0.0, 10 * s, 0.0]}]}


def weave(delays, s: float = 80.0) -> list[dict]:
    """Today's controller (deploy/gains/fleet.toml) on x80_scenario with the ideal unicycle and with
    the firmware-like plant at each delay: formation RMS / max over the second half, in metres and %
    of the slot, and the followers' speed command range and dominant period."""
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import load_gains
    from gcs.lab import closedloop
    from gcs.metrics import summarize
    from gcs.scenario import scenario_from_dict
    from sim.plant import Plant

    gains = load_gains(ROOT / "deploy/gains/fleet.toml")
    rows = []
    for plant, d in [("unicycle", None)] + [("ardupilot", float(x)) for x in delays]:
        sc = scenario_from_dict(x80_scenario(plant, s=s))
        if d is not None:  # the same plant as closedloop.plant_for, with this delay
            closedloop.plant_for = lambda sc_, shape, dt, d=d: Plant(
                "ardupilot", shape, closedloop.vehicle_limits(sc_), dt_s=dt, params=ArduPilotParams(delay_s=d),
                metres_per_unit=sc_.plant_metres_per_unit)
        tr = closedloop.run(sc, FuzzyFormationController(sc.formation(), gains))
        m, half = summarize(tr, sc), len(tr.t) // 2
        row = {"plant": plant, "delay_s": d}
        for i, name in enumerate(tr.names[1:], start=1):
            v = tr.v[half:, 0, i] / s
            spec = np.abs(np.fft.rfft(v - v.mean()))
            k = int(np.argmax(spec[1:])) + 1
            f = m["followers"][name]
            row[name] = {"rms_m": round(f["formation_rms"] / s, 3), "rms_pct": round(f["formation_rms_pct_of_slot"], 1),
                         "max_m": round(f["formation_max"] / s, 2), "v_cmd_m_s": [round(v.min(), 2), round(v.max(), 2)],
                         "period_s": round(1 / np.fft.rfftfreq(len(v), sc.dt_s)[k], 1)}
        print(row, flush=True)
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--instance", type=int, default=10, help="SITL instance (-I): TCP 5760+10*N")
    ap.add_argument("--from-log", type=Path, help="refit a saved log instead of running SITL")
    ap.add_argument("--model-only", action="store_true", help="no SITL: the model's step responses alone")
    ap.add_argument("--weave", type=float, nargs="*", metavar="DELAY_S",
                    help="no SITL: issue 9's x80 formation with the ideal and the firmware-like plant at these delays")
    ap.add_argument("--log", type=Path, default=ROOT / "out/plant_identify/log.npz")
    ap.add_argument("--png", type=Path, default=ROOT / "docs/plant-steps.png")
    a = ap.parse_args(argv)
    up_s = None
    if a.weave is not None:
        print(json.dumps({"bench": "plant_weave", "rows": weave(a.weave or [ArduPilotParams().delay_s])}))
        return 0
    if a.model_only:
        p = ArduPilotParams()
        figure(program_log(), p, a.png)
        t, v, w = simulate(program_log(), p, dt_s=0.1)
        steps = [{"step": n, "model": step_metrics(t, v if q == "v" else w, t0, y0, y1, win)}
                 for n, t0, q, y0, y1, win in STEPS]
        print(json.dumps({"bench": "plant_identify", "model_only": True, "delay_s": p.delay_s, "steps": steps}))
        return 0
    if a.from_log:
        log = dict(np.load(a.from_log))
    else:
        binary = os.environ.get("FLEET_SITL_BIN")
        if not binary:
            raise SystemExit("set FLEET_SITL_BIN to the ardurover binary (or give --from-log)")
        log, up_s = run_sitl(Path(binary), a.instance)
        a.log.parent.mkdir(parents=True, exist_ok=True)
        np.savez(a.log, **log)
    base = ArduPilotParams()
    delay, rows = fit_delay(log, base)
    fitted = base.with_(delay_s=delay)
    for d, ev, ew in rows:
        print(f"delay {d:4.2f} s: speed RMS {ev:.4f} m/s, turn-rate RMS {ew:.4f} rad/s")
    steps = compare(log, fitted)
    for s in steps:
        print(f"{s['step']:>16}: SITL {s['sitl']}\n{'':>16}  model {s['model']}")
    figure(log, fitted, a.png)
    ev, ew = errors(log, fitted)
    print(json.dumps({"bench": "plant_identify", "bring_up_s": up_s, "fitted_delay_s": delay,
                      "speed_rms_m_s": round(ev, 4), "turn_rate_rms_rad_s": round(ew, 4),
                      "telemetry_hz": round(len(log["tel_t"]) / (log["tel_t"][-1] - log["tel_t"][0]), 1),
                      "steps": steps}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
