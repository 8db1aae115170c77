"""The leader's curvature feed-forward on paths made of segments: the chord-circle curvature
(gcs.control.path.reference_curvature, the default) against the path's curvature at the reference point
(what a one-segment path uses) and no feed-forward at all, on the bundled s_curve and waypoints scenarios.

The leader's tracking does not depend on the followers, so the leader runs alone (fuzzy leader, fleet
gains, surface tables). Measured after the leader first passes the first joint (its initial convergence
excluded): the largest and the RMS cross-track error. Prints a table and ends with one JSON line whose
ratios are against the curvature-at-the-reference variant of the same run.

    .venv/bin/python bench/paths_feedforward.py        (~1-2 min on a loaded 2-core machine)
"""

from __future__ import annotations

import json
import tomllib

import numpy as np

import gcs.lab.closedloop as cl
from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import load_gains
from gcs.data import gains_path, scenario_path
from gcs.scenario import scenario_from_dict

VARIANTS = {
    "chord_circle": cl.reference_curvature,
    "curvature_at_reference": lambda path, s, w, *_: path.curvature(s),
    "none": lambda path, s, w, *_: np.zeros(np.shape(s)),
}


def leader_only(name: str):
    d = tomllib.loads(scenario_path(name).read_text())
    d["followers"] = []
    return scenario_from_dict(d, name)


def main() -> None:
    gains = load_gains(gains_path("fleet"))
    out = {}
    ctl = None
    for name in ("s_curve", "waypoints"):
        sc = leader_only(name)
        ctl = ctl or FuzzyFormationController(sc.formation(), gains, surface=True)
        ctl.formation = sc.formation()
        for var, fn in VARIANTS.items():
            cl.reference_curvature = fn
            tr = cl.run(sc, ctl)
            x, y = tr.x[:, 0, 0], tr.y[:, 0, 0]
            ct = sc.path.cross_track(x, y)
            after = sc.path.project(x, y) > sc.path.s_at[1]
            out[f"{name}.{var}"] = {"max": float(np.abs(ct[after]).max()), "rms": float(np.sqrt(np.mean(ct[after] ** 2)))}
            print(f"{name:10s} {var:24s} leader cross-track after the first joint: max {out[f'{name}.{var}']['max']:7.2f}"
                  f"  RMS {out[f'{name}.{var}']['rms']:6.2f} units")
    cl.reference_curvature = VARIANTS["chord_circle"]
    ratios = {f"{n}.{v}_max_ratio": out[f"{n}.{v}"]["max"] / out[f"{n}.curvature_at_reference"]["max"]
              for n in ("s_curve", "waypoints") for v in ("chord_circle", "none")}
    print(json.dumps({"bench": "paths_feedforward", **{k: round(v, 4) for k, v in ratios.items()},
                      "results": out}))


if __name__ == "__main__":
    main()
