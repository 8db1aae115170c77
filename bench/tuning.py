"""GA 50 x 20 on the shipped training set, against the per-individual loop in the same run.

Default run (issue 15 item 4):

* ``ga_50x20_s``: wall seconds of what `gcs tune --generations 50 --population 20` does
  (gcs.tuning.ga.tune on gcs.tuning.sets.training_cases(seed), building the surface tables
  included), ``ga_50x20_cpu_s`` the same in CPU seconds of this process (on an idle machine the
  two agree; on the shared one the wall time is what the other jobs leave), ``tables_s`` the
  part spent building the surface tables;
* reference: the same GA for ``--reference-generations`` generations with the per-individual
  loop (pygad calls the fitness once per solution, one gcs.lab.closedloop.run per solution and
  per case: gcs.lab.fitness.plain_objective), against the batched GA's seconds per generation
  (every new solution x every case in ONE closedloop.run), both in CPU seconds:
  ``batched_over_reference``; the two give the same J on the same solutions (checked, printed);
* the old workload: ``--old-generations`` generations of the same batched GA on the old training
  set (paper + arc, 6 cases x 120 s, what took 24.3 s in the README's run on an idle machine), in
  CPU seconds of this run: ``ga_50x20_s_at_readme_machine`` = 24.3 s x (new total / old total), an
  estimate of the wall time on that idle machine that does not depend on this run's load.

Ends with one JSON line. ``--legacy`` runs the older comparisons instead (scikit-fuzzy one point at
a time, and the frozen fused kernel on the paper + arc set), documented in :func:`legacy`.

    .venv/bin/python bench/tuning.py [--reference-generations 2] [--seed 1]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def ga_seconds_per_generation(fitness, batch_size, population, generations, seed, clock=time.perf_counter):
    """Run pygad; return (mean seconds per generation after the initial population, best solution).
    ``clock``: time.perf_counter (wall) or time.process_time (this process's CPU time)."""
    import pygad

    from gcs.control.gains import GAIN_NAMES
    from gcs.lab.fitness import bounds_arrays
    from gcs.tuning.ga import initial_population

    lo, hi = bounds_arrays()
    stamps = []
    ga = pygad.GA(
        num_generations=generations, num_parents_mating=max(2, population // 2), fitness_func=fitness,
        fitness_batch_size=batch_size, initial_population=initial_population(np.random.default_rng(seed), population),
        gene_type=float, gene_space=[{"low": float(a), "high": float(b)} for a, b in zip(lo, hi)],
        parent_selection_type="tournament", K_tournament=3, keep_elitism=2, crossover_type="uniform",
        mutation_type="random", mutation_probability=0.15, random_seed=seed, suppress_warnings=True,
        on_start=lambda ga: stamps.append(clock()),
        on_generation=lambda ga: stamps.append(clock()),
        on_fitness=None,
    )
    ga.run()
    assert len(GAIN_NAMES) == ga.num_genes
    # stamps[0]: start; stamps[1]: end of generation 1 (includes the initial population's fitness).
    per_gen = np.diff(stamps[1:]) if len(stamps) > 2 else np.diff(stamps)
    return float(np.mean(per_gen)), ga


def skfuzzy_controller(formation):
    """A FuzzyFormationController whose fuzzy inference is scikit-fuzzy, one compute() per point."""
    from gcs.control.follower import FOLLOWER_INPUTS, FOLLOWER_OUTPUTS
    from gcs.control.formation import FuzzyFormationController, fuzzy_function, odd_function
    from gcs.control.leader import LEADER_INPUTS, LEADER_OUTPUTS
    from gcs.control.skfuzzy_ref import evaluate_reference, make_simulation

    c = FuzzyFormationController(formation)
    lrb, frb = c.leader_engine.rulebase, c.follower_engine.rulebase
    lsim, fsim = make_simulation(lrb), make_simulation(frb)
    c.leader_fuzzy = fuzzy_function(lambda inputs: evaluate_reference(lrb, inputs, lsim), LEADER_INPUTS,
                                    LEADER_OUTPUTS)
    c.follower_odd = odd_function(fuzzy_function(lambda inputs: evaluate_reference(frb, inputs, fsim),
                                                 FOLLOWER_INPUTS, FOLLOWER_OUTPUTS))
    return c


def kernel_objective(kernel, cases, solutions, crit):
    """batch_objective as the GA computed it before the one formation step (frozen fused kernel)."""
    from types import SimpleNamespace

    from gcs.lab.closedloop import vehicle_limits
    from gcs.lab.fitness import _gain_rows, batch_scenario, criteria_from_traj, gains_matrix

    vec = _gain_rows(gains_matrix(solutions))
    p = vec.shape[0]
    sc, start = batch_scenario(cases, p)
    t, x, y, th = kernel.run(sc, np.tile(vec, (len(cases.cases), 1)), start, cases.duration_s, vehicle_limits(sc))
    j = criteria_from_traj(SimpleNamespace(t=t, x=x, y=y, th=th), sc, crit)["J"].reshape(len(cases.cases), p)
    return np.where(np.isfinite(j), j, np.inf).mean(axis=0)


def compare_one_step_kernel(seed: int, population: int, generations: int, repeats: int, crit: str):
    """GA s/generation on gcs tune's training set: the one step (closedloop.run) vs the frozen fused kernel."""
    from fused_kernel_baseline import FusedKernel

    from gcs.control.formation import FuzzyFormationController
    from gcs.lab.fitness import batch_objective
    from gcs.tuning.sets import paper_arc_cases

    full = paper_arc_cases(seed)
    template = FuzzyFormationController(full.cases[0].scenario.formation(), surface=True)
    kernel = FusedKernel(template)
    paths = {
        "one_step": lambda ga, sol, idx: list(-batch_objective(full, np.atleast_2d(sol), crit, controller=template)),
        "kernel": lambda ga, sol, idx: list(-kernel_objective(kernel, full, np.atleast_2d(sol), crit)),
    }
    best = {k: np.inf for k in paths}
    for _ in range(repeats):
        for name, fit in paths.items():
            s, _ga = ga_seconds_per_generation(fit, population, population, generations, seed, time.process_time)
            best[name] = min(best[name], s)
    sol = initial_population_rows(seed, population)
    a, b = batch_objective(full, sol, crit, controller=template), kernel_objective(kernel, full, sol, crit)
    return best, len(full.cases), float(np.max(np.abs(a - b) / np.abs(b)))


def initial_population_rows(seed: int, population: int) -> np.ndarray:
    from gcs.tuning.ga import initial_population

    return initial_population(np.random.default_rng(seed), population)


def legacy(argv=None) -> int:
    """The older comparisons (paper + arc set):

    * batched: every new solution of a generation x every case in ONE vectorised
      gcs.lab.closedloop.run of the one formation step (surface tables);
    * naive: pygad calls the fitness once per solution, which runs closedloop.run for that one
      solution with the fuzzy inference done by scikit-fuzzy, one compute() per rover and per
      fuzzy evaluation (gcs.control.skfuzzy_ref);
    * the one step vs the fused kernel the GA used before it (bench/fused_kernel_baseline.py) in
      CPU seconds: one_step_over_kernel 0.75 and 0.84 in two runs when it was introduced.

        .venv/bin/python bench/tuning.py --legacy [--naive-generations 2] [--steps 10]
    """
    from gcs.lab.closedloop import run
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import Gains
    from gcs.lab.fitness import batch_objective, case_set, criteria_from_traj
    from gcs.tuning.sets import load, paper_arc_cases as training_cases

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=10, help="simulated control steps per case (0.1 s each)")
    ap.add_argument("--population", type=int, default=6)
    ap.add_argument("--naive-generations", type=int, default=2, help="0: skip the scikit-fuzzy run")
    ap.add_argument("--batched-generations", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--compare-population", type=int, default=20)
    ap.add_argument("--compare-generations", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=2, help="alternate runs of the kernel / closedloop comparison")
    args = ap.parse_args(argv)

    sc = load(["paper"])
    cases = case_set(sc, args.seed, 0, args.steps * sc["paper"].dt_s)  # the paper run's own start poses
    case = cases.cases[0]
    template = FuzzyFormationController(case.scenario.formation(), surface=True)
    naive_ctrl = skfuzzy_controller(case.scenario.formation())
    crit = "itae"

    def batched_fitness(ga, solutions, idx):
        return list(-batch_objective(cases, np.atleast_2d(solutions), crit, controller=template))

    def naive_fitness(ga, solution, idx):
        naive_ctrl.gains = Gains.from_vector(np.asarray(solution, float))
        traj = run(case.scenario, naive_ctrl, start=tuple(a[None, :] for a in case.start), duration_s=cases.duration_s)
        return -float(criteria_from_traj(traj, case.scenario, crit)["J"][0])

    print(f"workload: paper scenario, {args.steps} steps of {sc['paper'].dt_s} s, population {args.population}, "
          f"criterion {crit}")
    b_s, b_ga = ga_seconds_per_generation(batched_fitness, args.population, args.population,
                                          args.batched_generations, args.seed)
    print(f"batched: {b_s:.4f} s/generation over {args.batched_generations} generations")
    n_s = rel = None
    if args.naive_generations > 0:  # 0 skips the slow scikit-fuzzy run (minutes)
        n_s, n_ga = ga_seconds_per_generation(naive_fitness, None, args.population, args.naive_generations, args.seed)
        print(f"naive (scikit-fuzzy, one solution at a time): {n_s:.3f} s/generation over "
              f"{args.naive_generations} generations")
        # Same fitness on the same solutions (surface table vs exact engine: close, not identical).
        pop = n_ga.population
        nf = np.array([naive_fitness(None, s, i) for i, s in enumerate(pop[:2])])
        bf = np.array(batched_fitness(None, pop[:2], None))
        rel = float(np.max(np.abs(nf - bf) / np.abs(nf)))
        print(f"fitness agreement on 2 solutions (surface table vs scikit-fuzzy): max relative difference {rel:.2e}")

    full = training_cases(args.seed)
    rng = np.random.default_rng(0)
    from gcs.lab.fitness import bounds_arrays

    lo, hi = bounds_arrays()
    sol = rng.uniform(lo, hi, (18, 10))
    t = time.perf_counter()
    batch_objective(full, sol, crit, controller=template)
    full_s = time.perf_counter() - t
    print(f"info: one batched generation of gcs tune's training set ({len(full.cases)} cases x 18 new solutions, "
          f"{full.duration_s:g} s): {full_s:.3f} s")
    cmp, n_cases, agree = compare_one_step_kernel(args.seed, args.compare_population, args.compare_generations,
                                                  args.repeats, crit)
    print(f"training set ({n_cases} cases x population {args.compare_population}, best of {args.repeats}): "
          f"one step (closedloop.run) {cmp['one_step']:.3f} CPU s/generation, frozen fused kernel "
          f"{cmp['kernel']:.3f} CPU s/generation; J agreement {agree:.1e} relative")
    print(json.dumps({"batched_s_per_generation": round(b_s, 5),
                      "naive_s_per_generation": None if n_s is None else round(n_s, 4),
                      "speedup": None if n_s is None else round(n_s / b_s, 1), "steps": args.steps, "population": args.population,
                      "fitness_max_rel_diff": rel, "full_training_set_batched_s_per_generation": round(full_s, 3),
                      "one_step_s_per_generation": round(cmp["one_step"], 4),
                      "kernel_s_per_generation": round(cmp["kernel"], 4),
                      "one_step_over_kernel": round(cmp["one_step"] / cmp["kernel"], 3),
                      "one_step_vs_kernel_J_max_rel_diff": agree}))
    return 0


def reference_fitness(cases, crit, template):
    """pygad fitness of one solution, the per-individual way (one closedloop.run per case)."""
    from gcs.control.gains import Gains
    from gcs.lab.fitness import plain_objective

    return lambda ga, sol, idx: -plain_objective(cases, Gains.from_vector(np.asarray(sol, float)), crit,
                                                 template=template)


def main(argv=None) -> int:
    import os

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--legacy", action="store_true", help="the older comparisons (see legacy())")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--generations", type=int, default=50)
    ap.add_argument("--population", type=int, default=20)
    ap.add_argument("--reference-generations", type=int, default=2, help="0: skip the per-individual loop")
    ap.add_argument("--old-generations", type=int, default=5,
                    help="generations of the old GA workload (paper-arc set, 120 s) timed alongside; 0: skip")
    args, rest = ap.parse_known_args(argv)
    if args.legacy:
        return legacy(rest)
    if rest:
        ap.error(f"unrecognized arguments: {' '.join(rest)} (the --steps ... options need --legacy)")
    from gcs.control.formation import FuzzyFormationController
    from gcs.lab.fitness import batch_objective
    from gcs.tuning.ga import tune
    from gcs.tuning.sets import training_cases

    crit = "itae"
    load0 = os.getloadavg()[0]
    w0, c0 = time.perf_counter(), time.process_time()
    cases = training_cases(args.seed)
    template = FuzzyFormationController(cases.cases[0].scenario.formation(), surface=True)
    tables_s = time.process_time() - c0
    res = tune(cases, args.generations, args.population, crit, args.seed, controller=template)
    ga_s, ga_cpu = time.perf_counter() - w0, time.process_time() - c0
    n_rovers = sum(len(c.scenario.robots) for c in cases.cases)
    print(f"training set: {len(cases.cases)} cases ({n_rovers} rovers), {cases.duration_s:g} s each: "
          + ", ".join(c.label for c in cases.cases))
    print(f"GA {args.generations} x {args.population}: {ga_s:.2f} s wall, {ga_cpu:.2f} CPU s "
          f"(surface tables {tables_s:.2f} CPU s), best J {res.best_J:.6g}, load average {load0:.1f}")
    batched_gen = (ga_cpu - tables_s) / (args.generations + 1)
    ref_gen = rel = None
    if args.reference_generations > 0:
        ref_gen, ref_ga = ga_seconds_per_generation(reference_fitness(cases, crit, template), None, args.population,
                                                    args.reference_generations, args.seed, time.process_time)
        pop = ref_ga.population[:3]
        a = np.array([-reference_fitness(cases, crit, template)(None, s, 0) for s in pop])
        b = batch_objective(cases, pop, crit, controller=template)
        rel = float(np.max(np.abs(a - b) / np.abs(a)))
        print(f"per-individual loop: {ref_gen:.3f} CPU s/generation vs batched {batched_gen:.3f} "
              f"({ref_gen / batched_gen:.1f}x); J agreement on 3 solutions {rel:.1e} relative")
    old = old_workload(args, crit, template, batched_gen, tables_s) if args.old_generations > 0 else {}
    size = f"{args.generations}x{args.population}"  # ga_50x20_s by default
    print(json.dumps({f"ga_{size}_s": round(ga_s, 2), f"ga_{size}_cpu_s": round(ga_cpu, 2),
                      "tables_cpu_s": round(tables_s, 2),
                      "generations": args.generations, "population": args.population, "cases": len(cases.cases),
                      "horizon_s": cases.duration_s, "best_J": res.best_J,
                      "batched_cpu_s_per_generation": round(batched_gen, 4),
                      "reference_cpu_s_per_generation": None if ref_gen is None else round(ref_gen, 4),
                      "batched_over_reference": None if ref_gen is None else round(batched_gen / ref_gen, 4),
                      "J_max_rel_diff": rel, "load_average_1min": round(load0, 2), **old}))
    return 0


#: `gcs tune --generations 50 --population 20` on the old training set (paper + arc, 120 s), the
#: README's run on the idle machine (issue 15).
OLD_README_S = 24.3


def old_workload(args, crit, template, batched_gen: float, tables_s: float) -> dict:
    """CPU s per generation of the old training set (paper + arc, 6 cases x 120 s) in this run, and
    what the new GA would take where the old one took OLD_README_S (same ratio, tables included)."""
    from gcs.lab.fitness import batch_objective
    from gcs.tuning.sets import paper_arc_cases

    cases = paper_arc_cases(args.seed)

    def fit(ga, sol, idx):
        return list(-batch_objective(cases, np.atleast_2d(sol), crit, controller=template))

    old_gen, _ga = ga_seconds_per_generation(fit, args.population, args.population, args.old_generations, args.seed,
                                             time.process_time)
    n = args.generations + 1
    ratio = (batched_gen * n + tables_s) / (old_gen * n + tables_s)
    print(f"old training set (paper + arc, 120 s): {old_gen:.3f} CPU s/generation vs {batched_gen:.3f}; the new GA "
          f"50 x 20 at the README's {OLD_README_S} s for the old one: {OLD_README_S * ratio:.1f} s")
    return {"old_set_cpu_s_per_generation": round(old_gen, 4), "new_over_old_total": round(ratio, 4),
            "ga_50x20_s_at_readme_machine": round(OLD_README_S * ratio, 2)}


if __name__ == "__main__":
    raise SystemExit(main())
