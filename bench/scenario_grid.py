"""Scenario grid report: directions x curvatures x speeds x shapes x fleet sizes, fuzzy vs baseline.

    .venv/bin/python bench/scenario_grid.py [--gains fleet] [--duration 200] [--exact] [--out docs/scenario_grid.md]
        [--also fleet tuned out/general_tuned.toml]

The grid (gcs.tuning.grid): straight line and arcs of radius 1000 / 2000 / 4000 in both directions,
v_d 2.2 / 5.5 / 8.5 (22 / 55 / 85 % of max speed), V / column / line-abreast formations of 3 / 5 / 7
rovers: 189 cases, each run by the fuzzy controller (default gains, surface tables unless --exact)
and the classical baseline in one batched closed loop per controller. No grid speed or radius is a
training one (gcs.tuning.sets.TRAIN_SPECS). Writes the Markdown table, prints the summary, ends with
one JSON line (the summary, plus the baseline-relative counts and the seconds it took).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    from gcs.control.gains import GainsError, load_gains
    from gcs.data import DEFAULT_GAINS_NAME, arg_type, gains_path
    from gcs.tuning import grid

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gains", type=arg_type("gains"), default=None, help="gains file or bundled name "
                    "(default: the default of gcs simulate and gcs run, gcs.data.DEFAULT_GAINS_NAME)")
    ap.add_argument("--duration", type=float, default=200.0, help="seconds per case (default 200)")
    ap.add_argument("--exact", action="store_true", help="exact Mamdani engine instead of the surface tables")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "scenario_grid.md")
    ap.add_argument("--json", type=Path, default=None, help="also write every row as JSON")
    ap.add_argument("--quick", action="store_true", help="an 18-case subset (smoke run)")
    ap.add_argument("--no-speed-plan", action="store_true", help="run every case at its v_d, feasibility with no "
                    "margin (default: at the mission planner's speed, gcs.tuning.cases.planned_speed)")
    ap.add_argument("--leader-sweep", type=float, default=None, metavar="FRACTION",
                    help="the leader turns no faster than every slot can follow within FRACTION of max speed "
                    "(gcs.control.leader_sweep; default: off)")
    ap.add_argument("--lead-span", type=float, default=0.0, metavar="K",
                    help="the leader's look-ahead max(150, K x the formation's span) (gcs.tuning.cases.LEAD_SPAN; "
                    "default 0: 150 for every formation)")
    ap.add_argument("--eq8-errors", action="store_true", help="the followers read their errors as eq. 8 prints "
                    "them, in the leader's axes (default: along and across their slots' direction of motion, "
                    "gcs.control.motion_frame)")
    ap.add_argument("--slot-frame", action="store_true", help="read every slot in its slot frame "
                    "(gcs.control.slot_frame; default: the leader's body frame, eq. 8)")
    ap.add_argument("--also", type=arg_type("gains"), nargs="*", default=[],
                    help="more gains files: one summary line each above the table")
    ap.add_argument("--approach", action="store_true", help="the leader's start joins its path on a planned "
                    "approach every slot can follow (gcs.control.approach; default: off)")
    args = ap.parse_args(argv)
    if not 10.0 <= args.duration <= 3600.0:
        print(f"scenario_grid: error: --duration must be in [10, 3600] s, got {args.duration:g}", file=sys.stderr)
        return 2
    try:
        gains = load_gains(gains_path(DEFAULT_GAINS_NAME) if args.gains is None else args.gains)
    except GainsError as e:
        print(f"scenario_grid: error: {e}", file=sys.stderr)
        return 2
    if not (args.leader_sweep is None or 0 < args.leader_sweep <= 1) or not 0 <= args.lead_span <= 10:
        print("scenario_grid: error: --leader-sweep must be in (0, 1] and --lead-span in [0, 10]", file=sys.stderr)
        return 2
    from gcs.tuning import cases

    cases.SLOT_FRAME, cases.LEADER_SWEEP, cases.LEAD_SPAN = args.slot_frame, args.leader_sweep, args.lead_span
    cases.MOTION_FRAME = not args.eq8_errors
    cases.APPROACH = args.approach
    specs = grid.grid_specs(radii=(None, 2000.0), speeds=(5.5,), sizes=(3, 7)) if args.quick else grid.grid_specs()
    t0, c0 = time.perf_counter(), time.process_time()
    rows = grid.run_grid(specs, args.duration, gains, surface=not args.exact, plan=not args.no_speed_plan)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    s = grid.summary(rows)
    gname = (f"{DEFAULT_GAINS_NAME} (the default)" if args.gains is None else os.path.relpath(args.gains, ROOT))
    note = (f"Gains: {gname}; {'exact engine' if args.exact else 'surface tables'}; "
            f"{'slot frames' if args.slot_frame else 'leader body frame'}; "
            f"{'errors as eq. 8' if args.eq8_errors else 'errors in the slots direction of motion'}; "
            f"leader sweep limit {args.leader_sweep if args.leader_sweep is not None else 'off'}; "
            f"look-ahead {'max(150, ' + format(args.lead_span, 'g') + ' x span)' if args.lead_span else '150'}; "
            f"{'every case at its v_d' if args.no_speed_plan else 'speed planned (80 % headroom)'}; {args.duration:g} s per case, "
            f"start at rest near the slots (seed {grid.GRID_SEED}); {wall:.0f} s wall, {cpu:.0f} CPU s.")
    head = ("# Scenario grid: fuzzy formation control vs the classical baseline\n\n"
            "Generated by `.venv/bin/python bench/scenario_grid.py"
            + (f" --gains {args.gains}" if args.gains else "") + (" --exact" if args.exact else "")
            + (" --slot-frame" if args.slot_frame else "") + (" --no-speed-plan" if args.no_speed_plan else "")
            + (" --eq8-errors" if args.eq8_errors else "")
            + (f" --leader-sweep {args.leader_sweep:g}" if args.leader_sweep is not None else "")
            + (f" --lead-span {args.lead_span:g}" if args.lead_span else "")
            + f" --duration {args.duration:g}"
            + (" --also " + " ".join(os.path.relpath(g, ROOT) for g in args.also) if args.also else "")
            + "`"
            " (gcs/tuning/grid.py). RMS and worst error: distance of a follower to its slot over the second half "
            "of the run, % of that follower's slot distance (worst follower / mean over followers); settle: leader "
            f"cross-track error within {grid.SETTLE_TOL:g} unit for good; min gap: smallest distance between two "
            "rovers over the run. v run: the speed the case runs at, the mission planner's (gcs.control.speed_plan, "
            "gcs/tuning/cases.py planned_speed: v_d lowered until every slot keeps within 80 % of max speed 10 and of "
            "the max turn rate, as `gcs simulate` runs such a scenario; `--no-speed-plan`: the case's v_d). "
            "Infeasible: at that speed a slot needs more than max speed, or a tighter turn than the vehicle's "
            "(gcs/tuning/cases.py feasibility: flagged, run, not counted in the 2 % target). out/general_tuned.toml: `bench/generalisation.py --tune` (its factors are listed in "
            "generalisation.md). Why fuzzy lost, and the rejoin fix: generalisation.md.\n\n")
    head += also_table(args, specs, gains, gname, s)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(head + grid.markdown(rows, note))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    print(f"wrote {args.out}: {note}")
    print(json.dumps({**s, "gains": gname, "surface": not args.exact, "slot_frame": args.slot_frame,
                      "leader_sweep": args.leader_sweep, "lead_span": args.lead_span, "motion_frame": not args.eq8_errors,
                      "speed_plan": not args.no_speed_plan,
                      "duration_s": args.duration,
                      "wall_s": round(wall, 1), "cpu_s": round(cpu, 1),
                      "load_average_1min": round(os.getloadavg()[0], 2)}))
    return 0


def also_table(args, specs, gains, gname, s) -> str:
    """Summary lines of the grid for the main gains and every ``--also`` gains file."""
    from gcs.control.gains import load_gains
    from gcs.tuning import grid

    if not args.also:
        return ""
    lines = ["| gains | feasible cases with RMS < 2 % (fuzzy) | fuzzy loses to baseline | worst feasible RMS % |",
             "|---|---|---|---|"]
    sums = [(gname, s)] + [(os.path.relpath(g, ROOT), grid.summary(grid.run_grid(specs, args.duration, load_gains(g),
                                                                surface=not args.exact, plan=not args.no_speed_plan))) for g in args.also]
    for name, t in sums:
        lines.append(f"| {name} | {t['fuzzy_target_met']} / {t['feasible']} | {t['fuzzy_loses_to_baseline']} | "
                     f"{t['fuzzy_worst_rms_pct_feasible']:.2f} |")
    lines.append(f"| baseline | {s['baseline_target_met']} / {s['feasible']} | - | - |")
    return "\n".join(lines) + "\n\n"


if __name__ == "__main__":
    raise SystemExit(main())
