"""Gains on the general training set vs the held-out set (issue 13 item 4): docs/generalisation.md.

    .venv/bin/python bench/generalisation.py [--tune] [--exact] [--out docs/generalisation.md]

Training set: gcs.tuning.sets.TRAIN_SPECS (6 cases: both directions, lines and arcs of radius
1500-6000, v_d 2-9, V / column / line abreast, 3-7 rovers, near-slot moving starts, 16 s).
Held-out set: gcs.tuning.sets.heldout_specs() (29 cases, 120 s): other shapes (echelon, wide V),
other speeds (2.2-8.5), other radii (1000-10000, no straight line), other start seeds, both
directions, 3-7 rovers. Each gain set (the bundled paper50 / fleet / tuned, and with ``--tune`` the
GA 50 x 20 of `gcs tune` on the general set, seed 1, written to out/general_tuned.toml, never to
deploy/gains) runs both sets in one batched closed loop per set. Reported per gain set and set:
mean criterion J (ITAE), formation RMS over the second half (worst follower of each case, % of
its slot): mean and worst over the cases, and the number of cases under 2 %. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def evaluate(gain_sets: dict, cases, surface: bool) -> dict:
    from gcs.control.gains import GAIN_NAMES, Gains
    from gcs.lab.fitness import criteria_from_traj, simulate_cases
    from gcs.tuning.grid import metrics

    names = list(gain_sets)
    vec = np.stack([np.array([float(getattr(gain_sets[n], k)) for k in GAIN_NAMES]) for n in names])
    traj, sc, p = simulate_cases(cases, Gains.from_vector(vec), surface=surface)
    j = criteria_from_traj(traj, sc, "itae")["J"].reshape(-1, p)
    rms = metrics(traj, sc)["rms_pct"].reshape(-1, p)
    out = {}
    for i, n in enumerate(names):
        r = rms[:, i]
        out[n] = {"J": float(np.mean(j[:, i])), "rms_pct_mean": float(np.mean(r)), "rms_pct_worst": float(np.max(r)),
                  "under_2pct": int(np.sum(r < 2.0)), "cases": len(r),
                  "per_case_rms_pct": [float(v) for v in r]}
    return out


def table(res: dict, label: str) -> str:
    lines = [f"| gains | {label}: J (ITAE), mean | RMS % of slot, mean | RMS %, worst case | cases < 2 % |",
             "|---|---|---|---|---|"]
    for n, s in res.items():
        lines.append(f"| {n} | {s['J']:.4g} | {s['rms_pct_mean']:.2f} | {s['rms_pct_worst']:.2f} | "
                     f"{s['under_2pct']} / {s['cases']} |")
    return "\n".join(lines) + "\n"


def reading(res: dict) -> str:
    """One generated paragraph: which gain set generalises best, and whether the 2 % target holds."""
    best = min(res, key=lambda n: res[n]["rms_pct_mean"])
    worst_case = max(res, key=lambda n: res[n]["rms_pct_worst"])
    b = res[best]
    held = "holds" if b["under_2pct"] == b["cases"] else "does not hold"
    return (f"Reading: on the held-out set {best} has the lowest mean RMS ({b['rms_pct_mean']:.2f} % of slot, "
            f"worst case {b['rms_pct_worst']:.2f} %); the 2 % target {held} ({b['under_2pct']} / {b['cases']} "
            f"cases). The largest single miss is {worst_case}'s ({res[worst_case]['rms_pct_worst']:.1f} %).\n")


def gains_table(sets: dict) -> str:
    from gcs.control.gains import GAIN_NAMES

    lines = ["", "The gain sets:", "", "| gains | " + " | ".join(GAIN_NAMES) + " |",
             "|---|" + "---|" * len(GAIN_NAMES)]
    for n, g in sets.items():
        lines.append(f"| {n} | " + " | ".join(f"{float(getattr(g, k)):.4g}" for k in GAIN_NAMES) + " |")
    return "\n".join(lines) + "\n"


KEEP_MARKER = "<!-- hand-written below: kept when this file is regenerated -->"


def kept_section(path: Path) -> str:
    """The hand-written part of an existing report (from KEEP_MARKER on), '' if none."""
    old = path.read_text() if path.is_file() else ""
    i = old.find(KEEP_MARKER)
    return "" if i < 0 else "\n" + old[i:]


def main(argv=None) -> int:
    from gcs.control.gains import dump_gains, load_gains
    from gcs.data import scenario_path  # noqa: F401  (package data resolves)
    from gcs.tuning.ga import tune
    from gcs.tuning.sets import general_heldout_cases, training_cases

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tune", action="store_true", help="also run the GA 50 x 20 on the general set (seed 1)")
    ap.add_argument("--exact", action="store_true", help="exact Mamdani engine for the held-out runs")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "generalisation.md")
    ap.add_argument("--also", type=Path, nargs="*", default=[], help="more gains files to evaluate")
    from gcs.tuning import cases

    cases.add_variant_flags(ap)
    args = ap.parse_args(argv)
    bad = cases.apply_variant_flags(args)
    if bad is not None:
        print(f"generalisation: error: {bad}", file=sys.stderr)
        return 2
    sets = {n: load_gains(ROOT / "deploy" / "gains" / f"{n}.toml") for n in ("paper50", "fleet", "tuned")}
    sets |= {os.path.relpath(g, ROOT): load_gains(g) for g in args.also}
    train = training_cases(1)
    t0 = time.perf_counter()
    if args.tune:
        r = tune(train, 50, 20, "itae", 1)
        path = ROOT / "out" / "general_tuned.toml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(dump_gains(r.best_gains, {"source": "bench/generalisation.py --tune", "criterion": "itae",
                                                  "seed": 1, "training_set": "general", "training_J": r.best_J}))
        sets["general GA 50x20 (seed 1)"] = r.best_gains
        print(f"GA on the general set: J {r.best_J:.6g}, {r.seconds:.1f} s; wrote {path}")
    held = general_heldout_cases()
    res_train = evaluate(sets, train, surface=True)
    res_held = evaluate(sets, held, surface=not args.exact)
    engine = "exact Mamdani engine" if args.exact else "surface tables"
    text = ("# Generalisation: training set vs held-out set\n\n"
            f"Generated by `.venv/bin/python bench/generalisation.py{' --tune' if args.tune else ''}"
            f"{' --exact' if args.exact else ''}{' --slot-frame' if args.slot_frame else ''}{' --eq8-errors' if args.eq8_errors else ''}"
            f"{f' --leader-sweep {args.leader_sweep:g}' if args.leader_sweep is not None else ''}"
            f"{f' --lead-span {args.lead_span:g}' if args.lead_span else ''}{'' if args.approach else ' --no-approach'}"
            + (" --also " + " ".join(os.path.relpath(g, ROOT) for g in args.also) if args.also else "")
            + "` on the current controller (mirror-symmetric follower map, rejoin at the vehicle's spare speed, "
            f"{'slot frames' if args.slot_frame else 'leader body frame'}"
            f"{', errors as eq. 8' if args.eq8_errors else ', errors along / across the slots motion'}"
            f"{f', leader sweep limit {args.leader_sweep:g}' if args.leader_sweep is not None else ''}"
            f"{f', look-ahead max(150, {args.lead_span:g} x span)' if args.lead_span else ''}"
            f"{', start approach where needed' if args.approach else ', no start approach'}). Training: "
            f"{len(train.cases)} cases, {train.duration_s:g} s, surface tables: "
            + ", ".join(c.label.split('#')[0] for c in train.cases)
            + f". Held-out: {len(held.cases)} cases, {held.duration_s:g} s, {engine}, each at the mission planner's "
            "speed (gcs.tuning.cases.planned_speed: every slot within 80 % of max speed), disjoint from training in "
            "shapes (echelon, wide V), speeds, radii and start seeds: "
            + ", ".join(c.label.split('#')[0] for c in held.cases) + ".\n\n"
            "RMS: distance of the worst follower of a case to its slot over the second half of the run, % of its "
            "slot distance; mean and worst over the cases.\n\n"
            + table(res_train, "training") + "\n" + table(res_held, "held-out") + "\n" + reading(res_held)
            + gains_table(sets))
    text += kept_section(args.out)
    args.out.write_text(text)
    print(text)
    print(json.dumps({"seconds": round(time.perf_counter() - t0, 1), "training_cases": len(train.cases),
                      "heldout_cases": len(held.cases),
                      "heldout": {n: {k: v for k, v in s.items() if k != "per_case_rms_pct"}
                                  for n, s in res_held.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
