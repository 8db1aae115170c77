"""Tracking and formation metrics from trajectories (pure)."""

from __future__ import annotations

import json
import math

import numpy as np

from gcs.control.angles import from_body


def cross_track(path, x, y):
    return path.cross_track(x, y)


def settling_time(t, err, tol=1.0):
    """Time after which |err| stays within tol; inf if it is outside at the end.

    err: (T, ...) -> (...)."""
    out = np.abs(err) > tol
    any_out = out.any(axis=0)
    last = (len(t) - 1) - np.argmax(out[::-1], axis=0)
    ts = np.where(any_out, t[np.minimum(last + 1, len(t) - 1)], t[0])
    return np.where(out[-1], np.inf, ts)


def slot_positions(x1, y1, th1, dx, dy):
    ox, oy = from_body(dx, dy, th1)
    return x1 + ox, y1 + oy


def formation_distance(traj, formation):
    """Distance of each robot to its slot: (T, B, R) (column 0, the leader, is 0)."""
    sx, sy = slot_positions(traj.x[:, :, :1], traj.y[:, :, :1], traj.th[:, :, :1],
                            formation.offsets_x[None, None, :], formation.offsets_y[None, None, :])
    return np.hypot(traj.x - sx, traj.y - sy)


def integral(t, err, criterion: str):
    """One of :func:`integrals` ("iae", "ise", "itae" or "itse"), the same arithmetic, the other three not
    computed (the GA's fitness needs one)."""
    a = np.abs(err)
    if criterion in ("ise", "itse"):
        a = a**2
    if criterion in ("itae", "itse"):
        a = t.reshape((-1,) + (1,) * (err.ndim - 1)) * a
    elif criterion not in ("iae", "ise"):
        raise ValueError(f"unknown criterion {criterion!r}")
    return np.trapezoid(a, t, axis=0)


def integrals(t, err):
    """IAE, ISE, ITAE, ITSE of err (T, ...) over t."""
    a = np.abs(err)
    tt = t.reshape((-1,) + (1,) * (err.ndim - 1))
    return {
        "iae": np.trapezoid(a, t, axis=0),
        "ise": np.trapezoid(a**2, t, axis=0),
        "itae": np.trapezoid(tt * a, t, axis=0),
        "itse": np.trapezoid(tt * a**2, t, axis=0),
    }


def summarize(traj, scenario, b: int = 0) -> dict:
    """The metrics.json structure for formation b."""
    ct = scenario.path.cross_track(traj.x[:, b, 0], traj.y[:, b, 0])
    ints = integrals(traj.t, ct)
    dist = formation_distance(traj, scenario.formation())[:, b, :]
    half = len(traj.t) // 2
    followers = {}
    for i, name in enumerate(traj.names[1:], start=1):
        d = dist[half:, i]
        slot = float(np.hypot(scenario.robots[i].offset[0], scenario.robots[i].offset[1]))
        followers[name] = {
            "formation_rms": float(np.sqrt(np.mean(d**2))),
            "formation_max": float(np.max(d)),
            "formation_rms_pct_of_slot": float(100 * np.sqrt(np.mean(d**2)) / slot) if slot else None,
            "slot_distance": slot,
        }
    st = float(settling_time(traj.t, ct, 1.0))
    return {
        "leader": {
            "cross_track_iae": float(ints["iae"]),
            "cross_track_ise": float(ints["ise"]),
            "cross_track_itae": float(ints["itae"]),
            "cross_track_itse": float(ints["itse"]),
            "settling_time_s": st if np.isfinite(st) else None,
            "settled": bool(np.isfinite(st)),
            "final_cross_track": float(ct[-1]),
        },
        "followers": followers,
        "duration_s": float(traj.t[-1]),
    }


def json_safe(obj):
    """``obj`` with every non-finite float (NaN, +-inf) as None, numpy scalars as Python numbers."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def dumps(metrics: dict) -> str:
    """metrics.json text: standard JSON only (no ``NaN`` / ``Infinity``: those become null)."""
    return json.dumps(json_safe(metrics), indent=2, allow_nan=False) + "\n"
