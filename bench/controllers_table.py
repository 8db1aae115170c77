"""Closed-loop numbers for the README: fuzzy (Table III, fleet and GA-tuned gains) vs baseline.

    .venv/bin/python bench/controllers_table.py      # prints a Markdown table + one JSON line
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gcs.lab.closedloop import run  # noqa: E402
from gcs.control.formation import BaselineFormationController, FuzzyFormationController  # noqa: E402
from gcs.control.gains import DEFAULT_GAINS, load_gains  # noqa: E402
from gcs.data import gains_path, scenario_path  # noqa: E402
from gcs.metrics import summarize  # noqa: E402
from gcs.scenario import load_scenario  # noqa: E402


def main():
    fleet = load_gains(gains_path("fleet"))
    tuned = load_gains(gains_path("tuned"))
    rows, out = [], {}
    print("| scenario | controller | leader settling [s] | leader IAE | follower formation RMS [units] (% of slot) | worst max [units] |")
    print("|---|---|---|---|---|---|")
    for name in ("paper", "arc", "quadrants"):
        sc = load_scenario(scenario_path(name))
        for label, ctrl in (
            ("fuzzy, Table III gains", FuzzyFormationController(sc.formation(), DEFAULT_GAINS)),
            ("fuzzy, fleet.toml gains", FuzzyFormationController(sc.formation(), fleet)),
            ("fuzzy, GA tuned.toml gains", FuzzyFormationController(sc.formation(), tuned)),
            ("baseline", BaselineFormationController(sc.formation())),
        ):
            m = summarize(run(sc, ctrl), sc)
            fol = ", ".join(f"{k} {v['formation_rms']:.2f} ({v['formation_rms_pct_of_slot']:.2f} %)"
                            for k, v in m["followers"].items())
            worst = max(v["formation_max"] for v in m["followers"].values())
            st = m["leader"]["settling_time_s"]
            print(f"| {name} | {label} | {st:.1f} | {m['leader']['cross_track_iae']:.0f} | {fol} | {worst:.1f} |")
            out[f"{name}/{label}"] = m
    print(json.dumps({k: {"settling_time_s": v["leader"]["settling_time_s"],
                          "max_rms_pct": max(f["formation_rms_pct_of_slot"] for f in v["followers"].values())}
                      for k, v in out.items()}))


if __name__ == "__main__":
    main()
