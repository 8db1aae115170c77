"""Benchmark: exact vectorised engine and surface table vs scikit-fuzzy, per rover.

scikit-fuzzy is used the way its documentation shows: one
ControlSystemSimulation.compute() per rover. Each compute() is independent of
N, so for N > 100 its per-rover time is measured on 100 rovers (saying so in
the output) — running 10 000 computes at ~50 ms each would take minutes.
All three are measured in this run, on this machine; the ratios are what
matter (the machine is shared and noisy). Ends with one JSON line.

    .venv/bin/python bench/fuzzy_engine.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs.control.formation import RULES_DIR  # noqa: E402
from gcs.control.fuzzy import MamdaniEngine, SurfaceTable, load_rulebase  # noqa: E402
from gcs.control.skfuzzy_ref import make_simulation  # noqa: E402


def best_time(fn, min_total=0.3, repeat=5):
    """Best per-call time over `repeat` rounds of enough calls to last min_total/repeat."""
    fn()
    t0 = time.perf_counter()
    fn()
    one = max(time.perf_counter() - t0, 1e-7)
    calls = max(1, int(min_total / repeat / one))
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, (time.perf_counter() - t0) / calls)
    return best


def skfuzzy_per_rover(rb, pts, n):
    sim = make_simulation(rb, cache=True)
    m = min(n, 100)
    names = rb.input_names
    t0 = time.perf_counter()
    for i in range(m):
        for k in names:
            sim.input[k] = float(pts[k][i])
        sim.compute()
    return (time.perf_counter() - t0) / m, m


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer sizes (smoke run)")
    args = ap.parse_args()
    sizes = [1, 10, 100, 1000] if args.quick else [1, 10, 100, 1000, 10000]
    rng = np.random.default_rng(0)
    result = {}
    for ctrl, table_points in (("leader", 361), ("follower", 81)):
        rb = load_rulebase(RULES_DIR / f"{ctrl}.toml")
        eng = MamdaniEngine(rb)
        t0 = time.perf_counter()
        table = SurfaceTable(eng, table_points)
        build_s = time.perf_counter() - t0
        max_err = table.max_error(200_000, np.random.default_rng(1))
        print(f"\n{ctrl}: {len(rb.antecedents)} rules, universe {rb.universe_points} points; surface table "
              f"{table_points}^{len(rb.inputs)} built in {build_s:.2f} s, max error vs exact {max_err:.2e} "
              f"(200 000 random points)")
        print(f"{'N':>6} {'exact us/rover':>15} {'table us/rover':>15} {'skfuzzy us/rover':>17} "
              f"{'exact speedup':>14} {'table speedup':>14}")
        rows = []
        for n in sizes:
            pts = {k: rng.uniform(-1.2, 1.2, n) for k in rb.input_names}
            te = best_time(lambda: eng.evaluate(pts)) / n
            tt = best_time(lambda: table.evaluate(pts)) / n
            ts, measured = skfuzzy_per_rover(rb, pts, n)
            rows.append({"n": n, "exact_us": te * 1e6, "table_us": tt * 1e6, "skfuzzy_us": ts * 1e6,
                         "speedup_exact": ts / te, "speedup_table": ts / tt, "skfuzzy_rovers_timed": measured})
            note = "" if measured == n else f"  (skfuzzy timed on {measured})"
            print(f"{n:>6} {te * 1e6:>15.3f} {tt * 1e6:>15.4f} {ts * 1e6:>17.0f} {ts / te:>14.0f} {ts / tt:>14.0f}"
                  f"{note}")
        result[ctrl] = {"rows": rows, "surface_max_error": max_err, "surface_points": table_points}
    lead = {r["n"]: r for r in result["leader"]["rows"]}
    fol = {r["n"]: r for r in result["follower"]["rows"]}
    summary = {
        "speedup_exact_n1000": round(lead[1000]["speedup_exact"], 1),
        "surface_max_error": result["leader"]["surface_max_error"],
        "follower_speedup_exact_n1000": round(fol[1000]["speedup_exact"], 1),
        "follower_surface_max_error": result["follower"]["surface_max_error"],
        "exact_us_per_rover_n1000": round(lead[1000]["exact_us"], 3),
        "surface_us_per_rover_n10000": round(lead[max(lead)]["table_us"], 4),
        "largest_n": max(lead),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
