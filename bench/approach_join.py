"""Join times of the planned start approach (gcs.control.approach), planning only (no closed loop): cheap.

    .venv/bin/python bench/approach_join.py [--variants quintic:0.8 pulses:0.8 ...]

For the scenario grid's 189 starts (gcs.tuning.grid, seed GRID_SEED, speed planned) and the held-out set's 32
(gcs.tuning.sets.general_heldout_cases): how many starts approach_needed plans an approach for, and the join time
(approach length / v) of those, min / median / p90 / max, and how many hit the MAX_APPROACH_S cap, per variant
PROFILE:SAFETY (the band's forward fraction: --forward). "all": as if every start were planned (the first
version planned every start: `--variants quintic:0.8 --forward 0.8`, "all"). Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def join_times(cases, profile: str, safety: float):
    """(needed (B,) bool, join seconds (B,)) of a CaseSet's starts."""
    from gcs.control import approach as A
    from gcs.lab.fitness import batch_scenario

    sc, start = batch_scenario(cases, 1)
    x, y, th = (a[:, 0] for a in start)
    v, lead = sc.v_d.reshape(-1), sc.ref_lead.reshape(-1)
    dx, dy = sc.offsets_x[:, 1:], sc.offsets_y[:, 1:]
    v_lim = sc.actuator.max_speed
    need = A.approach_needed(sc.path, x, y, th, v, dx, dy, v_lim, lead)
    old = A.SAFETY
    try:
        A.SAFETY = safety
        ap = A.plan_approach(sc.path, x, y, th, v, dx, dy, v_lim, lead, profile=profile)
    finally:
        A.SAFETY = old
    return need, ap.length / v


def stats(t) -> dict:
    from gcs.control.approach import MAX_APPROACH_S

    if len(t) == 0:
        return {"n": 0}
    q = np.percentile(t, [0, 50, 90, 100])
    return {"n": int(len(t)), "min_s": round(float(q[0]), 1), "median_s": round(float(q[1]), 1),
            "p90_s": round(float(q[2]), 1), "max_s": round(float(q[3]), 1),
            "capped": int(np.sum(t >= 0.999 * MAX_APPROACH_S))}


def main(argv=None) -> int:
    from gcs.tuning import grid
    from gcs.tuning.sets import general_heldout_cases

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variants", nargs="*", default=["quintic:0.9", "pulses:0.9"], help="PROFILE:SAFETY ...")
    ap.add_argument("--forward", type=float, default=None, help="slots keep this fraction of their forward speed "
                    "(gcs.control.approach.APPROACH_FORWARD; default: its value)")
    args = ap.parse_args(argv)
    from gcs.control import approach as A

    if args.forward is not None:
        if not 0.0 <= args.forward < 1.0:
            print(f"approach_join: error: --forward must be in [0, 1), got {args.forward:g}", file=sys.stderr)
            return 2
        A.APPROACH_FORWARD = args.forward
    sets = {"grid": grid.grid_cases(grid.grid_specs(), 200.0), "heldout": general_heldout_cases()}
    out = {}
    for var in args.variants:
        prof, _, saf = var.partition(":")
        if prof not in ("quintic", "pulses"):
            print(f"approach_join: error: --variants {var!r}: profile must be quintic or pulses", file=sys.stderr)
            return 2
        for name, cs in sets.items():
            need, t = join_times(cs, prof, float(saf or 0.8))
            out[f"{name} {var}"] = {"starts": len(t), "needed": int(need.sum()), "all": stats(t), "where_needed": stats(t[need])}
            print(f"{name:8s} {var:12s} needed {int(need.sum()):3d} / {len(t)}  all {stats(t)}  needed {stats(t[need])}")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
