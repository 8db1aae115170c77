"""Scenario grid: directions x curvatures x speeds x shapes x fleet sizes, fuzzy vs baseline (pure).

Every case of the grid (gcs.tuning.cases.CaseSpec) runs in ONE batched closed loop per
controller (gcs.lab.fitness.BatchScenario: per-row paths, speeds, padded formations), the
fuzzy formation controller with the given gains and the classical baseline
(gcs.control.formation.BaselineFormationController), from the same seeded near-slot start
poses, at rest. Per case and controller:

* ``settling_s``: leader settling time (cross-track error within ``SETTLE_TOL`` units for good;
  None if it never settles);
* ``rms_pct``: formation RMS over the second half, worst follower, % of its slot distance;
  ``rms_mean_pct`` the mean over followers;
* ``worst_pct``: the largest distance of a follower to its slot over the second half, % of slot;
* ``min_gap``: the smallest distance between two rovers over the whole run (units);
* ``infeasible``: the reason a slot cannot be held (gcs.tuning.cases.feasibility), '' if it can;
  infeasible cases are run and reported, flagged, and left out of the 2 % target;
* ``approach_join_s``: where the start needs one (gcs.control.approach.approach_needed, on by default), the
  seconds after which the leader's planned start approach joins its path (None: none planned); a leader
  that has not settled at the end is either still on that approach or not settled;
* ``leader_off_end`` / ``leader_off_max``: the leader's distance from its mission path at the end / at most.

Speed planning (``plan=True``, the default): every case runs at the formation speed the mission planner
gives it (gcs.tuning.cases.planned_speed, gcs.control.speed_plan: every slot within 80 % of max speed and
turn rate), as `gcs simulate` runs such a scenario; ``v_run`` is that speed, ``slowed`` says which slot
needed it (''), and feasibility is judged at it. ``plan=False``: at the spec's v_d, feasibility with no
margin (the grid before the planner was applied to it).
"""

from __future__ import annotations

import copy
import itertools
from dataclasses import replace

import numpy as np

from gcs.control.formation import BaselineFormationController, FuzzyFormationController
from gcs.control.gains import DEFAULT_GAINS, Gains
from gcs.lab.closedloop import approach_join_s, run
from gcs.lab.fitness import Case, CaseSet, batch_scenario, jittered_start, slot_distance
from gcs.metrics import settling_time
from gcs.tuning.cases import CaseSpec, feasibility, make_scenario, planned_speed, slot_speeds

DIRECTIONS = ("ccw", "cw")
RADII = (None, 1000.0, 2000.0, 4000.0)  # None: straight line (no direction)
SPEEDS = (2.2, 5.5, 8.5)  # 22 / 55 / 85 % of max speed: none is a training speed
SHAPES = ("v", "column", "line")
SIZES = (3, 5, 7)
SETTLE_TOL = 1.0
TARGET_PCT = 2.0
GRID_SEED = 9201
START = {"slot_radius": 40.0, "leader_offset": 40.0, "heading_deg": 15.0}


def grid_specs(radii=RADII, speeds=SPEEDS, shapes=SHAPES, sizes=SIZES, directions=DIRECTIONS) -> list[CaseSpec]:
    paths = [(r, True) for r in radii if r is None] + [(r, d == "ccw") for r in radii if r is not None
                                                       for d in directions]
    return [CaseSpec(shape, n, v, r, ccw) for (r, ccw), v, shape, n in itertools.product(paths, speeds, shapes, sizes)]


def grid_cases(specs, duration_s: float, seed: int = GRID_SEED, plan: bool = True) -> CaseSet:
    rng = np.random.default_rng(seed)
    cases = []
    for spec in specs:
        sc = make_scenario(spec, duration_s, v_d=planned_speed(spec) if plan else None)
        cases.append(Case(spec.label, sc, jittered_start(sc, rng, **START)))
    return CaseSet(tuple(cases), duration_s)


def _min_gap(traj, real: np.ndarray, chunk: int = 200) -> np.ndarray:
    """Smallest distance between two real rovers of each row over the run (B,)."""
    b, r = real.shape
    pair = real[:, :, None] & real[:, None, :] & ~np.eye(r, dtype=bool)[None]
    out = np.full(b, np.inf)
    for s in range(0, len(traj.t), chunk):
        x, y = traj.x[s:s + chunk], traj.y[s:s + chunk]
        d = np.hypot(x[:, :, :, None] - x[:, :, None, :], y[:, :, :, None] - y[:, :, None, :])
        out = np.minimum(out, np.where(pair[None], d, np.inf).min(axis=(0, 2, 3)))
    return out


def metrics(traj, sc) -> dict[str, np.ndarray]:
    """Per row (B,) of a batched run: the module doc's metrics."""
    real = sc.real
    ct = sc.path.cross_track(traj.x[:, :, 0], traj.y[:, :, 0])
    st = settling_time(traj.t, ct, SETTLE_TOL)
    half = len(traj.t) // 2
    dist = slot_distance(traj, sc)[half:, :, 1:]  # (T/2, B, F)
    slot = np.hypot(sc.offsets_x[:, 1:], sc.offsets_y[:, 1:])
    m = real[:, 1:]
    rms = 100 * np.sqrt(np.mean(dist ** 2, axis=0)) / slot
    worst = 100 * dist.max(axis=0) / slot
    return {
        "settling_s": st,
        "rms_pct": np.where(m, rms, -np.inf).max(axis=1),
        "rms_mean_pct": np.where(m, rms, 0.0).sum(axis=1) / m.sum(axis=1),
        "worst_pct": np.where(m, worst, -np.inf).max(axis=1),
        "min_gap": _min_gap(traj, real),
        "leader_off_end": np.abs(ct[-1]),  # the leader's distance from its path at the end of the run
        "leader_off_max": np.abs(ct).max(axis=0),
    }


def run_grid(specs, duration_s: float, gains: Gains = DEFAULT_GAINS, surface: bool = True,
             seed: int = GRID_SEED, template: FuzzyFormationController | None = None, plan: bool = True) -> list[dict]:
    """One row per spec: its feasibility and the metrics of the fuzzy controller and the baseline.
    ``template``: a FuzzyFormationController whose engines / tables are reused (``surface`` is then its)."""
    cases = grid_cases(specs, duration_s, seed, plan)
    sc, start = batch_scenario(cases, 1)
    f = sc.formation()
    if template is None:
        fuzzy = FuzzyFormationController(f, gains, surface=surface)
    else:
        fuzzy = copy.copy(template)
        fuzzy.gains, fuzzy.formation = gains, f
    join = approach_join_s(sc, start[0][:, 0], start[1][:, 0], start[2][:, 0])
    out = {}
    for name, ctrl in (("fuzzy", fuzzy), ("baseline", BaselineFormationController(f))):
        traj = run(sc, ctrl, start=start, duration_s=duration_s)
        out[name] = metrics(traj, sc)
        del traj
    rows = []
    for i, spec in enumerate(specs):
        v_run = cases.cases[i].scenario.v_d
        row = {"case": spec.label, "shape": spec.shape, "rovers": spec.rovers, "v_d": spec.v_d, "v_run": v_run,
               "slowed": _slowed(spec) if v_run < spec.v_d else "",
               "radius": spec.radius_m, "direction": None if spec.radius_m is None else ("ccw" if spec.ccw else "cw"),
               "infeasible": feasibility(replace(spec, v_d=v_run)), "approach_join_s": _num(join[i]),
               "on_approach_at_end": bool(join[i] >= duration_s)}  # NaN (none planned) compares False
        for name, m in out.items():
            row[name] = {k: _num(v[i]) for k, v in m.items()}
        rows.append(row)
    return rows


def _slowed(spec: CaseSpec) -> str:
    """Which slot made the planner slow the case: its speed at the spec's v_d."""
    v = slot_speeds(spec)
    j = int(np.argmax(v))
    return f"slot f{j + 1} needs {v[j]:.3g} at v_d {spec.v_d:g}"


def _num(v) -> float | None:
    """A JSON-safe float: None for an infinite or NaN value (never settled)."""
    v = float(v)
    return v if np.isfinite(v) else None


def summary(rows: list[dict]) -> dict:
    feas = [r for r in rows if not r["infeasible"]]
    fz = [r["fuzzy"]["rms_pct"] for r in feas]
    met = [v is not None and v < TARGET_PCT for v in fz]
    loses = [r for r in feas if _worse(r["fuzzy"]["rms_pct"], r["baseline"]["rms_pct"])]
    return {
        "cases": len(rows), "feasible": len(feas), "infeasible": len(rows) - len(feas),
        "speed_planned": sum(1 for r in rows if r.get("slowed")),
        "fuzzy_target_met": int(sum(met)), "fuzzy_target_missed": len(feas) - int(sum(met)),
        "baseline_target_met": int(sum(r["baseline"]["rms_pct"] is not None
                                       and r["baseline"]["rms_pct"] < TARGET_PCT for r in feas)),
        "fuzzy_loses_to_baseline": len(loses),
        "fuzzy_worst_rms_pct_feasible": max((v for v in fz if v is not None), default=None),
        "fuzzy_min_gap": min((r["fuzzy"]["min_gap"] for r in rows), default=None),
        **_approach_summary(rows),
    }


def _approach_summary(rows: list[dict]) -> dict:
    """How many starts got a planned approach, how many leaders are still on it at the end, how many have not
    settled for another reason, and the fuzzy leader's distance from its mission path at the end (max / p90)."""
    joins = [r["approach_join_s"] for r in rows if r.get("approach_join_s") is not None]
    unsettled = [r for r in rows if r["fuzzy"]["settling_s"] is None]
    off = np.array([r["fuzzy"].get("leader_off_end") or 0.0 for r in rows])
    return {
        "approach_planned": len(joins),
        "approach_join_s_median": float(np.median(joins)) if joins else None,
        "approach_join_s_max": max(joins, default=None),
        "on_approach_at_end": sum(1 for r in rows if r.get("on_approach_at_end")),
        "fuzzy_not_settled": len(unsettled),
        "fuzzy_not_settled_off_approach": sum(1 for r in unsettled if not r.get("on_approach_at_end")),
        "fuzzy_leader_off_end_max": float(off.max()) if len(off) else None,
        "fuzzy_leader_off_end_p90": float(np.percentile(off, 90)) if len(off) else None,
    }


def _worse(a, b) -> bool:
    """a (fuzzy) worse than b (baseline); None = not finite = worst."""
    if a is None:
        return b is not None
    return b is not None and a > b


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def _settle(r: dict, settling_s) -> str:
    """The settle cell: seconds, or why the leader has not settled (on its planned approach / not settled)."""
    if settling_s is not None:
        return format(settling_s, ".1f")
    return "on its approach" if r.get("on_approach_at_end") else "not settled"


def _approach_line(s: dict) -> str:
    """One sentence: the start approaches the grid planned and why leaders have not settled."""
    if not s["approach_planned"]:
        return (f"No start approach planned; {s['fuzzy_not_settled']} fuzzy leaders not settled at the end.")
    return (f"Start approach planned on {s['approach_planned']} cases (joins median {s['approach_join_s_median']:.0f} s, "
            f"max {s['approach_join_s_max']:.0f} s); at the end {s['on_approach_at_end']} leaders are still on their "
            f"approach ({s['fuzzy_not_settled'] - s['fuzzy_not_settled_off_approach']} of them not settled within "
            f"{SETTLE_TOL:g} unit of the path), {s['fuzzy_not_settled_off_approach']} others not settled; fuzzy leader "
            f"off its mission path at "
            f"the end: max {s['fuzzy_leader_off_end_max']:.2f}, p90 {s['fuzzy_leader_off_end_p90']:.2f} units.")


def markdown(rows: list[dict], title_note: str = "") -> str:
    s = summary(rows)
    lines = [
        f"{s['cases']} cases ({s['feasible']} feasible, {s['infeasible']} infeasible, flagged and not counted in the "
        f"target; {s['speed_planned']} run below their v_d at the planner's speed). Formation RMS < {TARGET_PCT:g} % of slot on {s['fuzzy_target_met']} / {s['feasible']} feasible "
        f"cases with the fuzzy controller, {s['baseline_target_met']} / {s['feasible']} with the baseline; the fuzzy "
        f"controller loses to the baseline on {s['fuzzy_loses_to_baseline']} feasible cases. {_approach_line(s)} "
        f"{title_note}", "",
        "| case | v run | feasible | start approach: joins [s] | fuzzy settle [s] | fuzzy leader off path at end | "
        "fuzzy RMS worst / mean [% slot] | fuzzy worst [% slot] | "
        "fuzzy min gap | baseline settle [s] | baseline RMS worst [% slot] | baseline min gap | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        f, b = r["fuzzy"], r["baseline"]
        if r["infeasible"]:
            verdict = "infeasible"
        elif f["rms_pct"] is not None and f["rms_pct"] < TARGET_PCT:
            verdict = "target met" + ("; baseline better" if _worse(f["rms_pct"], b["rms_pct"]) else "")
        else:
            verdict = "MISSED" + ("; fuzzy loses to baseline" if _worse(f["rms_pct"], b["rms_pct"]) else "")
        lines.append(
            f"| {r['case']} | {_fmt(r.get('v_run', r['v_d']), '.2f')}{' (planned: ' + r['slowed'] + ')' if r.get('slowed') else ''}"
            f" | {r['infeasible'] or 'yes'} | {_fmt(r.get('approach_join_s'), '.0f')} | {_settle(r, f['settling_s'])} | "
            f"{_fmt(f.get('leader_off_end'), '.2f')} | "
            f"{_fmt(f['rms_pct'], '.2f')} / {_fmt(f['rms_mean_pct'], '.2f')} | {_fmt(f['worst_pct'], '.2f')} | "
            f"{_fmt(f['min_gap'], '.0f')} | {_settle(r, b['settling_s'])} | {_fmt(b['rms_pct'], '.2f')} | "
            f"{_fmt(b['min_gap'], '.0f')} | {verdict} |")
    return "\n".join(lines) + "\n"


__all__ = ["grid_specs", "grid_cases", "run_grid", "metrics", "summary", "markdown"]
