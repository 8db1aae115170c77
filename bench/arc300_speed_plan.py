"""The issue's arc of radius 300 (arc.toml with radius 300, 1000 s): formation RMS (% of slot) of the
baseline and the fuzzy controller (fleet gains, surface tables) with the speed plan and at v_d (the plan
dropped). Ends with one JSON line; ratios are planned / at v_d of the same run.

    .venv/bin/python bench/arc300_speed_plan.py        (~1 min on a loaded 2-core machine)
"""

from __future__ import annotations

import dataclasses
import json
import tomllib

from gcs.control.formation import BaselineFormationController, FuzzyFormationController
from gcs.control.gains import load_gains
from gcs.data import data_dir, gains_path
from gcs.lab.closedloop import run
from gcs.metrics import summarize
from gcs.scenario import scenario_from_dict


def main() -> None:
    d = tomllib.loads((data_dir() / "scenarios" / "arc.toml").read_text())
    d["path"].update(center=[0.0, 300.0], radius=300.0)
    sc = scenario_from_dict(d, "arc300")
    for st in sc.speed_plan.stretches:
        print("flagged:", st.text(sc.v_d))
    out = {}
    for cname, c in (("baseline", BaselineFormationController(sc.formation())),
                     ("fuzzy_fleet", FuzzyFormationController(sc.formation(), load_gains(gains_path("fleet")),
                                                              surface=True))):
        for name, s in (("planned", sc), ("v_d", dataclasses.replace(sc, speed_plan=None))):
            m = summarize(run(s, c), s)
            out[f"{cname}.{name}"] = {k: round(v["formation_rms_pct_of_slot"], 3) for k, v in m["followers"].items()}
            print(cname, name, "formation RMS % of slot", out[f"{cname}.{name}"])
    ratios = {f"{c}.right_ratio": out[f"{c}.planned"]["right"] / max(out[f"{c}.v_d"]["right"], 1e-12)
              for c in ("baseline", "fuzzy_fleet")}
    print(json.dumps({"bench": "arc300_speed_plan", **{k: round(v, 5) for k, v in ratios.items()}, "results": out}))


if __name__ == "__main__":
    main()
