"""Leader loss in the in-process closed loop: the fleet's FormationMission (with its leader-loss
policy, gcs.fleet.leader_loss) on the vectorised unicycle simulator, no network, fixed step.

At ``kill_s`` the leader stops for good (a killed rover stops; ArduPilot's setpoint timeout) and is
no longer commandable. The formation error of each follower is its distance to its slot around
the *current* leader (after a promotion: the new leader, slots re-assigned). Reported:

* ``rms_before``: formation RMS over all followers in the ``window_s`` before the kill;
* ``reform_s``: time from the kill until the RMS over the remaining followers is back within
  ``tol`` (world units) and stays there to the end (None: never);
* ``rms_after``: formation RMS over the remaining followers in the last ``window_s``;
* ``leader_progress``: how far the (new) leader's projection on the path moved after the kill.

    python -m gcs.lab.leader_loss --scenario quadrants --policy promote
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from gcs.control.follower import formation_errors
from gcs.fleet.core import FormationMission
from gcs.lab.closedloop import vehicle_limits
from sim.kinematics import limit_command, unicycle_step


def run(sc, controller, *, policy: str = "promote", kill_s: float = 400.0, duration_s: float | None = None,
        tol: float = 50.0, window_s: float = 100.0) -> dict:
    dt = sc.dt_s
    n = int(round((duration_s or sc.duration_s) / dt))
    mission = FormationMission(controller=controller, path=sc.path, ref_lead=sc.ref_lead, v_d=sc.v_d,
                               limit=sc.actuator.limit, nominal_dt_s=dt, on_leader_loss=policy)
    x, y, th = (np.array(a, dtype=float) for a in sc.start_poses())
    r = len(x)
    v = np.zeros(r)
    lim = vehicle_limits(sc)
    f = controller.formation
    ts, rms, lead_s = np.empty(n), np.empty(n), np.empty(n)
    for k in range(n):
        t = k * dt
        alive = np.ones(r, dtype=bool)
        alive[0] = t < kill_s
        step = mission.step(t, x, y, th, v, alive)
        vc, wc = step.v.copy(), step.w.copy()
        vc[~alive], wc[~alive] = 0.0, 0.0
        v, w = limit_command(vc, wc, v, lim, dt)
        v[~alive] = 0.0  # a killed rover stops
        x, y, th = unicycle_step(x, y, th, v, w, dt)
        order = mission.roles.order
        lead = order[0]
        fol = order[1:][alive[order[1:]]]
        pos = np.flatnonzero(np.isin(order, fol))
        ex, ey = formation_errors(x[lead], y[lead], th[lead], x[fol], y[fol], f.offsets_x[pos], f.offsets_y[pos])
        ts[k], rms[k] = t, float(np.sqrt(np.mean(ex ** 2 + ey ** 2))) if len(fol) else 0.0
        lead_s[k] = float(sc.path.project(x[lead], y[lead]))
    before = (ts >= kill_s - window_s) & (ts < kill_s)
    after = ts >= ts[-1] - window_s
    post = ts >= kill_s
    bad = post & (rms > tol)
    reform = None
    if not bad[-1]:
        last_bad = np.flatnonzero(bad)
        reform = float((ts[last_bad[-1] + 1] if last_bad.size else kill_s) - kill_s)
    names = list(sc.names)
    return {"scenario": sc.name, "policy": policy, "kill_s": kill_s, "duration_s": float(ts[-1]), "tol": tol,
            "rms_before": float(np.sqrt(np.mean(rms[before] ** 2))), "reform_s": reform,
            "rms_after": float(np.sqrt(np.mean(rms[after] ** 2))),
            "leader_progress": float(lead_s[-1] - lead_s[post][0]),
            "new_leader": names[mission.roles.leader], "order": [names[k] for k in mission.roles.order.tolist()]}


def main(argv=None) -> int:
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import DEFAULT_GAINS
    from gcs.data import scenario_path
    from gcs.scenario import load_scenario

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="quadrants", help="bundled scenario name or a file")
    p.add_argument("--policy", default="promote", choices=("hold", "promote"))
    p.add_argument("--kill-s", type=float, default=400.0)
    p.add_argument("--duration-s", type=float, default=1200.0)
    p.add_argument("--tol", type=float, default=50.0, help="re-formed: RMS within this (world units)")
    a = p.parse_args(argv)
    path = a.scenario if a.scenario.endswith(".toml") else scenario_path(a.scenario)
    sc = load_scenario(path)
    ctl = FuzzyFormationController(sc.formation(), DEFAULT_GAINS, surface=True)
    print(json.dumps(run(sc, ctl, policy=a.policy, kill_s=a.kill_s, duration_s=a.duration_s, tol=a.tol)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
