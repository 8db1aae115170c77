"""Benchmark: map update throughput and avoidance cost per rover, against baselines in the same run.

    .venv/bin/python bench/mapping.py [--quick]

Map: 1000 x 1000 cells of 1 m. Fan reports carry 15 beams; a mix of hits and
"nothing" readings. "cells" counts cell updates (hit-count increments plus
free-pass increments). The baseline is a straightforward per-report, per-beam
Python loop implementing the same rules, timed on a subset, once with the
hit threshold only (free_weight = 0) and once with the default rule (hit
threshold + free passes), each compared with the vectorised update under the
same rule.

Avoidance: repulsion from a map with random rock and mine cells, the live fan
and the other rovers, plus blend(), at N = 10, 100, 1000; the baseline is a
per-rover Python loop over the map's nonzero cells (map terms only), compared
with the vectorised map terms only. The field (distance-transform tables) is
built once per map change and timed separately.

Prints a table, then one JSON line with keys reports_per_s, cells_per_s,
avoidance_us_per_rover_n1000 (and more).
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from gcs.control.avoidance import AvoidanceParams, blend, build_field, repulsion, repulsion_components, \
    repulsion_loop_reference
from gcs.mapping import GridSpec, MapParams, OccupancyMap

AREA = 1000.0
B = 15
MAX_R = 20.0


def best_of(fn, repeat: int) -> float:
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t)


def make_reports(rng, k):
    x = rng.uniform(30, AREA - 30, k)
    y = rng.uniform(30, AREA - 30, k)
    th = rng.uniform(-np.pi, np.pi, k)
    r = np.where(rng.uniform(size=(k, B)) < 0.4, rng.uniform(1, MAX_R - 1, (k, B)), MAX_R)
    return x, y, th, r


def baseline_fan(m: OccupancyMap, x, y, th, r, angles, max_range, thr, free_weight=0.0):
    """Per-report, per-beam Python loop: what one would write first (same rules as update_fan)."""
    g = m.grid
    n = g.n
    c = g.cell_size_m
    changed = []
    hits, passes, rock = m.rock_hits, m.free_passes, m.rock
    for k in range(len(x)):
        if not (math.isfinite(x[k]) and math.isfinite(y[k]) and math.isfinite(th[k])):
            continue
        for b in range(len(angles)):
            rr = r[k, b]
            if not math.isfinite(rr) or rr < 0 or rr > max_range:
                continue
            a = th[k] + angles[b]
            ca, sa = math.cos(a), math.sin(a)
            noret = rr >= max_range - 0.5
            if free_weight > 0:
                L = max_range - 0.5 if noret else rr - c
                last = None
                for i in range(max(0, math.ceil(L / (0.5 * c)))):
                    t = min((i + 0.5) * 0.5 * c, L)
                    col, row = int((x[k] + t * ca) // c), int((y[k] + t * sa) // c)
                    if 0 <= col < n and 0 <= row < n and (row, col) != last:
                        passes[row, col] += 1
                        last = (row, col)
            if noret:
                continue
            hx, hy = x[k] + rr * ca, y[k] + rr * sa
            if not (0 <= hx <= g.area_size_m and 0 <= hy <= g.area_size_m):
                continue
            col, row = min(int(hx // c), n - 1), min(int(hy // c), n - 1)
            hits[row, col] += 1
            if (hits[row, col] >= thr and hits[row, col] - free_weight * passes[row, col] >= thr
                    and not rock[row, col]):
                rock[row, col] = 1
                changed.append((row, col))
    return changed


def bench_map(quick: bool) -> dict:
    rng = np.random.default_rng(1)
    angles = np.linspace(np.pi / 3, -np.pi / 3, B)
    K, calls = 1000, (5 if quick else 20)
    reports = [make_reports(rng, K) for _ in range(calls)]
    res = {}
    for label, params in (("vectorised (threshold only)", MapParams(free_weight=0.0)),
                          ("vectorised (default: threshold + free passes)", MapParams())):
        m = OccupancyMap(GridSpec(AREA, 1.0), params)
        t0 = time.perf_counter()
        for x, y, th, r in reports:
            m.update_fan(x, y, th, r, angles, MAX_R)
        dt = time.perf_counter() - t0
        cells = int(m.rock_hits.sum()) + int(m.free_passes.sum())
        res[label] = (K * calls / dt, cells / dt)
    mb = OccupancyMap(GridSpec(AREA, 1.0), MapParams(free_weight=0.0))
    sub = 2 if quick else 5
    t0 = time.perf_counter()
    for x, y, th, r in reports[:sub]:
        baseline_fan(mb, x, y, th, r, angles, MAX_R, 2)
    dt = time.perf_counter() - t0
    res["baseline per-beam Python loop (threshold only)"] = (K * sub / dt, int(mb.rock_hits.sum()) / dt)
    mf = OccupancyMap(GridSpec(AREA, 1.0), MapParams())
    kf = 100 if quick else 300
    x, y, th, r = reports[0]
    t0 = time.perf_counter()
    baseline_fan(mf, x[:kf], y[:kf], th[:kf], r[:kf], angles, MAX_R, 2, MapParams().free_weight)
    dt = time.perf_counter() - t0
    res["baseline per-beam Python loop (default rule)"] = (kf / dt,
                                                           (int(mf.rock_hits.sum()) + int(mf.free_passes.sum())) / dt)
    # detector reports
    md = OccupancyMap(GridSpec(AREA, 1.0))
    x, y, th, _ = make_reports(rng, K)
    det = (rng.uniform(size=K) < 0.1).astype(np.uint8)
    f, rt = rng.uniform(-1.5, 1.5, K), rng.uniform(-1.5, 1.5, K)
    f, rt = np.where(det == 1, f * 0.6, np.nan), np.where(det == 1, rt * 0.6, np.nan)
    tdet = best_of(lambda: md.update_detector(x, y, th, det, f, rt, 2.0), 3 if quick else 10)
    print("map update, 1000 x 1000 cells, fan of 15 beams:")
    for k, (rps, cps) in res.items():
        print(f"  {k:48s} {rps:12.0f} reports/s {cps:14.0f} cells/s")
    base = res["baseline per-beam Python loop (threshold only)"][0]
    vec = res["vectorised (threshold only)"][0]
    d_rps, d_cps = res["vectorised (default: threshold + free passes)"]
    base_d = res["baseline per-beam Python loop (default rule)"][0]
    print(f"  speed-up vectorised vs baseline, threshold only: {vec / base:.1f}x; default rule: {d_rps / base_d:.1f}x")
    print(f"  detector reports (radius 2 m, batches of {K}):   {K / tdet:12.0f} reports/s")
    return {"reports_per_s": d_rps, "cells_per_s": d_cps, "reports_per_s_threshold_only": vec,
            "baseline_reports_per_s_threshold_only": base, "baseline_reports_per_s": base_d,
            "detector_reports_per_s": K / tdet}


def bench_avoidance(quick: bool) -> dict:
    rng = np.random.default_rng(2)
    n = int(AREA)
    rock = np.zeros((n, n), np.uint8)
    mine = np.zeros((n, n), np.uint8)
    swept = np.zeros((n, n), np.uint8)
    rock[rng.integers(0, n, 4000), rng.integers(0, n, 4000)] = 1
    mine[rng.integers(0, n, 300), rng.integers(0, n, 300)] = 1
    swept[:, : n // 3] = 1
    p = AvoidanceParams()
    t_field = best_of(lambda: build_field(rock, mine, swept, 1.0), 1 if quick else 3)
    field = build_field(rock, mine, swept, 1.0)
    print(f"avoidance field build (EDT tables, {n} x {n}, once per map change): {t_field * 1e3:.1f} ms")
    out = {}
    print(f"  {'N':>5s} {'full us/rover':>14s} {'map-only us/rover':>18s} {'baseline us/rover':>18s} {'speed-up':>9s}")
    for N in (10, 100, 1000):
        x = rng.uniform(0, AREA, N)
        y = rng.uniform(0, AREA, N)
        th = rng.uniform(-np.pi, np.pi, N)
        r = np.where(rng.uniform(size=(N, B)) < 0.3, rng.uniform(1, MAX_R, (N, B)), MAX_R)
        ang = np.linspace(np.pi / 3, -np.pi / 3, B)
        v, w = np.full(N, 2.0), np.zeros(N)
        reps = 20 if N < 1000 else 10
        if quick:
            reps = 3

        def full():
            rep = repulsion(field, x, y, th, p, beam_ranges_m=r, beam_angles_rad=ang, beam_max_range_m=MAX_R)
            blend(v, w, th, rep, p)

        def map_only():
            c = repulsion_components(field, x, y, th, p)
            return c["rock"] + c["mine"]

        t_full = best_of(full, reps)
        t_map = best_of(map_only, reps)
        t_base = best_of(lambda: repulsion_loop_reference(rock, mine, 1.0, x, y, p), 1)
        us = lambda t: t / N * 1e6  # noqa: E731
        print(f"  {N:5d} {us(t_full):14.2f} {us(t_map):18.2f} {us(t_base):18.1f} {t_base / t_map:8.0f}x")
        out[N] = (us(t_full), us(t_map), us(t_base))
    return {"avoidance_us_per_rover_n1000": out[1000][0], "avoidance_us_per_rover_n100": out[100][0],
            "avoidance_us_per_rover_n10": out[10][0], "avoidance_baseline_us_per_rover_n1000": out[1000][2],
            "avoidance_field_build_ms": t_field * 1e3}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    a = ap.parse_args()
    res = bench_map(a.quick)
    res.update(bench_avoidance(a.quick))
    print(json.dumps({k: round(v, 3) for k, v in res.items()}))


if __name__ == "__main__":
    main()
