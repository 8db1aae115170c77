"""Compare gain files on the held-out cases (gcs.tuning.sets.heldout_cases).

    gcs heldout --criterion itae paper50 fleet tuned [--json out.json]
    gcs heldout deploy/gains/paper50.toml my_gains.toml        (paths work too)

(``python -m gcs.lab.heldout`` is the same command.)

Every gain set runs every held-out case with the exact Mamdani engine
(surface=False, the controller `gcs simulate` uses by default) over the
scenario's full duration; all gain sets of one scenario share one batched
run. Reported per gain set: the criterion J (the GA's definition, mean over
the cases), the leader's cross-track part, and the formation RMS (distance of
each follower to its slot over the second half of the run, mean over
followers and cases, in units and in % of the slot distance).
"""

from __future__ import annotations

import sys

import numpy as np

from gcs.control.gains import GAIN_NAMES, Gains, load_gains
from gcs.lab.fitness import CaseSet, criteria_from_traj, simulate_cases


def evaluate(gain_sets: dict[str, Gains], criterion: str, case_sets: list[CaseSet], surface: bool = False) -> dict:
    names = list(gain_sets)
    vec = np.stack([np.array([float(getattr(gain_sets[n], k)) for k in GAIN_NAMES]) for n in names])
    per = {n: {"J": [], "leader": [], "formation_rms": [], "formation_rms_pct": []} for n in names}
    cases_out = []
    for cs in case_sets:
        traj, sc, p = simulate_cases(cs, Gains.from_vector(vec), surface=surface)
        m = criteria_from_traj(traj, sc, criterion)
        f = sc.formation()  # offsets per batch row (B, R)
        slot = np.hypot(np.atleast_2d(f.offsets_x)[:, 1:], np.atleast_2d(f.offsets_y)[:, 1:]).mean()
        for s, case in enumerate(cs.cases):
            cases_out.append(case.label)
            for i, n in enumerate(names):
                r = s * p + i
                per[n]["J"].append(float(m["J"][r]))
                per[n]["leader"].append(float(m["leader"][r]))
                per[n]["formation_rms"].append(float(m["formation_rms"][r]))
                per[n]["formation_rms_pct"].append(float(100 * m["formation_rms"][r] / slot))
    summary = {n: {k: float(np.mean(v)) for k, v in d.items()} for n, d in per.items()}
    return {"criterion": criterion, "cases": cases_out, "summary": summary, "per_case": per}


def markdown(res: dict) -> str:
    c = res["criterion"].upper()
    lines = [f"| gains | J ({c}), mean | leader cross-track {c} | formation RMS [units] | formation RMS [% of slot] |",
             "|---|---|---|---|---|"]
    for n, s in res["summary"].items():
        lines.append(f"| {n} | {s['J']:.4g} | {s['leader']:.4g} | {s['formation_rms']:.3g} | "
                     f"{s['formation_rms_pct']:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    """``python -m gcs.lab.heldout``: the same command as ``gcs heldout`` (gcs.commands.heldout)."""
    from gcs.cli import main as gcs_main

    return gcs_main(["heldout", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
