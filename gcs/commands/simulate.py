"""`gcs simulate`: headless in-process run of a scenario, metrics.json and figures."""

from __future__ import annotations

import logging
from pathlib import Path

from gcs.data import DEFAULT_GAINS_NAME  # bundled name, shared with `gcs run`

log = logging.getLogger("gcs.simulate")

DEFAULT_SCENARIO = "paper"  #: bundled name (gcs/data/scenarios/paper.toml)


def register(sub):
    p = sub.add_parser("simulate", help="run a scenario in-process (no network) and write metrics + figures")
    from gcs.data import arg_type, names

    p.add_argument("--scenario", type=arg_type("scenario"), default=DEFAULT_SCENARIO,
                   help=f"scenario TOML file or bundled name ({', '.join(names('scenario'))}; default %(default)s)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--controller", choices=("fuzzy", "baseline", "both"), default="both")
    p.add_argument("--gains", type=arg_type("gains"), default=None,
                   help=f"gains TOML file or bundled name ({', '.join(names('gains'))}; default "
                   f"{DEFAULT_GAINS_NAME}; the paper's Table III: --gains paper50)")
    p.add_argument("--surface", action="store_true",
                   help="use the precomputed surface tables (fast path; default: the exact Mamdani engine)")
    p.add_argument("--no-figures", action="store_true")
    p.set_defaults(func=run_command)


def simulate(scenario_path: Path, out: Path, controller: str = "both", gains_path: Path | None = None,
             surface: bool = False, figures: bool = True) -> dict:
    from gcs.lab.closedloop import run
    from gcs.control.formation import BaselineFormationController, FuzzyFormationController
    from gcs.control.gains import load_gains
    from gcs.control.scale import formation_length_scale
    from gcs.metrics import dumps, summarize
    from gcs.scenario import load_scenario

    from gcs.data import gains_path as bundled_gains

    sc = load_scenario(scenario_path)
    if gains_path is None:
        gains_path = bundled_gains(DEFAULT_GAINS_NAME)
    gains = load_gains(gains_path)
    out.mkdir(parents=True, exist_ok=True)
    results, trajs = {}, {}
    if controller in ("fuzzy", "both"):
        c = FuzzyFormationController(sc.formation(), gains, surface=surface)
        trajs["fuzzy"] = run(sc, c)
        results["fuzzy"] = summarize(trajs["fuzzy"], sc)
        results["fuzzy"]["gains"] = str(gains_path)
        results["fuzzy"]["engine"] = c.engine_name
        results["fuzzy"]["length_scale"] = sc.length_scale if sc.length_scale is not None else \
            formation_length_scale(sc.formation().offsets_x, sc.formation().offsets_y)
        results["fuzzy"]["ref_lead"] = sc.ref_lead
        results["fuzzy"]["follower_errors"] = sc.formation().frames_name
    if controller in ("baseline", "both"):
        trajs["baseline"] = run(sc, BaselineFormationController(sc.formation()))
        results["baseline"] = summarize(trajs["baseline"], sc)
    main = "fuzzy" if "fuzzy" in results else "baseline"
    metrics = dict(results[main])
    metrics["controller"] = main
    metrics["scenario"] = str(scenario_path)
    if sc.speed_plan is not None:
        metrics["speed_plan"] = sc.speed_plan.summary()
    # [scenario] approach: what the harness did at the start (gcs.control.approach)
    metrics["start_approach"] = _approach_note(sc) if sc.approach else "start approach off ([scenario] approach = false)"
    if main == "fuzzy" and "baseline" in results:
        metrics["baseline"] = results["baseline"]
    (out / "metrics.json").write_text(dumps(metrics))
    if figures:
        from gcs.lab import figures as fig
        from gcs.control.fuzzy import load_rulebase
        from gcs.control.formation import RULES_DIR

        tr = trajs[main]
        extra = None
        if "baseline" in trajs and main == "fuzzy":
            bt = trajs["baseline"]
            extra = {"baseline leader": (bt.x[:, 0, 0], bt.y[:, 0, 0], "k:")}
        fig.trajectories(tr, sc, out / "trajectories.png", f"Tracking paths, {main} controller ({sc.name})",
                         extra=extra)
        fig.velocities(tr, out / "velocities.png", f"Forward velocities, {main} controller ({sc.name})", v_d=sc.v_d,
                       planned=None if sc.speed_plan is None else _planned_leader_speed(sc, tr))
        fig.control_surfaces(load_rulebase(RULES_DIR / "leader.toml"), load_rulebase(RULES_DIR / "follower.toml"), out)
    return metrics


def _planned_leader_speed(sc, tr):
    """The speed plan's leader speed at each recorded step (the reference moves at it, ref_lead ahead)."""
    s_lead = sc.speed_plan.advance(sc.ref_s0() - sc.ref_lead, tr.t)
    return sc.speed_plan.speed(s_lead)


def run_command(args) -> int:
    m = simulate(args.scenario, args.out, args.controller, args.gains, args.surface, not args.no_figures)
    _print_summary(m, args.out)
    return 0


def _approach_note(sc) -> str:
    """One line: whether the run's start approach was planned (gcs.control.approach.plan_start_approach)."""
    from gcs.control.approach import plan_start_approach

    if sc.speed_plan is not None or len(sc.robots) < 2:
        return "start approach off (the scenario has a speed plan)" if sc.speed_plan is not None else "no followers"
    x, y, th = sc.start_poses()
    f = sc.formation()
    return plan_start_approach(sc.path, x[0], y[0], th[0], sc.v_d, f.offsets_x, f.offsets_y, sc.actuator.max_speed,
                               sc.ref_lead)[1]


def _print_summary(m: dict, out: Path):
    def line(tag, r):
        fol = ", ".join(f"{k} RMS {v['formation_rms']:.2f} ({v['formation_rms_pct_of_slot']:.2f} % of slot)"
                        for k, v in r["followers"].items())
        st = r["leader"]["settling_time_s"]
        print(f"  {tag:8s} leader settles in {'never' if st is None else f'{st:.1f}'} s, "
              f"IAE {r['leader']['cross_track_iae']:.0f}; {fol}")

    print(f"scenario {m['scenario']}")
    if "engine" in m:
        print(f"  fuzzy controller: {m['engine']} (follower map mirror-symmetric, docs/symmetry.md); gains "
              f"{m['gains']}; length scale {m['length_scale']:g} units (ref_lead {m['ref_lead']:g})")
        print(f"  follower: {m['follower_errors']}")
    if "start_approach" in m:
        print(f"  start: {m['start_approach']}")
    for st in (m.get("speed_plan") or {}).get("stretches", ()):
        print(f"  speed plan: {st['segment']}, s {st['s_from']:.0f}..{st['s_to']:.0f}: slot {st['slot']} would need "
              f"{st['slot_speed_at_v_d']:.3g} units/s at v_d; formation slowed to {st['v_min']:.3g}")
    line(m["controller"], m)
    if "baseline" in m:
        line("baseline", m["baseline"])
    print(f"wrote {out / 'metrics.json'}")
    for f in sorted(out.glob("*.png")):
        print(f"wrote {f}")
