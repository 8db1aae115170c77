"""Seconds per GA generation: batched fitness vs. the straightforward per-solution one.

Both run pygad with the same settings on the same shortened workload (the
paper scenario's start poses, a few seconds of simulated time, a small
population) in this one process, side by side:

* batched: what `gcs tune` does — every new solution of a generation x every
  case in ONE fused, vectorised closed-loop run (surface tables),
  fitness_batch_size = population;
* naive: the way a user would write it first — pygad calls the fitness once
  per solution, which runs gcs.lab.closedloop.run for that one solution with the
  fuzzy inference done by scikit-fuzzy's ControlSystemSimulation, one
  compute() per rover and per fuzzy evaluation (gcs.control.skfuzzy_ref).

Prints a few lines, then one JSON line with batched_s_per_generation,
naive_s_per_generation and speedup. A second, informational measurement runs
the batched fitness on the real `gcs tune` training set (6 cases, 120 s).

A third compares, on that training set (6 cases x population 20 by default),
GA seconds per generation of the fused kernel (gcs.lab.kernel) and of the
batched gcs.lab.closedloop.run with a FuzzyFormationController on the same
surface tables, run alternately ``--repeats`` times (best of each kept):
closedloop_over_kernel in the JSON line.

    .venv/bin/python bench/tuning.py [--naive-generations 2] [--steps 10]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def ga_seconds_per_generation(fitness, batch_size, population, generations, seed):
    """Run pygad; return (mean seconds per generation after the initial population, best solution)."""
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
        on_start=lambda ga: stamps.append(time.perf_counter()),
        on_generation=lambda ga: stamps.append(time.perf_counter()),
        on_fitness=None,
    )
    ga.run()
    assert len(GAIN_NAMES) == ga.num_genes
    # stamps[0]: start; stamps[1]: end of generation 1 (includes the initial population's fitness).
    per_gen = np.diff(stamps[1:]) if len(stamps) > 2 else np.diff(stamps)
    return float(np.mean(per_gen)), ga


def skfuzzy_controller(formation):
    """A FuzzyFormationController whose fuzzy inference is scikit-fuzzy, one compute() per point."""
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.skfuzzy_ref import evaluate_reference, make_simulation

    c = FuzzyFormationController(formation)
    lsim, fsim = make_simulation(c.leader_engine.rulebase), make_simulation(c.follower_engine.rulebase)
    c._lev = lambda inputs: evaluate_reference(c.leader_engine.rulebase, inputs, lsim)
    c._fev = lambda inputs: evaluate_reference(c.follower_engine.rulebase, inputs, fsim)
    return c


def compare_kernel_closedloop(seed: int, population: int, generations: int, repeats: int, crit: str):
    """GA s/generation on gcs tune's training set: fused kernel vs closedloop.run (same surface tables)."""
    from gcs.control.formation import FuzzyFormationController
    from gcs.lab.fitness import batch_objective
    from gcs.lab.kernel import FusedKernel
    from gcs.tuning.sets import training_cases

    full = training_cases(seed)
    template = FuzzyFormationController(full.cases[0].scenario.formation(), surface=True)
    kernel = FusedKernel(template)
    paths = {
        "kernel": lambda ga, sol, idx: list(-batch_objective(full, np.atleast_2d(sol), crit, kernel=kernel)),
        "closedloop": lambda ga, sol, idx: list(-batch_objective(full, np.atleast_2d(sol), crit, controller=template)),
    }
    best = {k: np.inf for k in paths}
    for _ in range(repeats):
        for name, fit in paths.items():
            s, _ga = ga_seconds_per_generation(fit, population, population, generations, seed)
            best[name] = min(best[name], s)
    return best, len(full.cases)


def main(argv=None) -> int:
    from gcs.lab.closedloop import run
    from gcs.control.formation import FuzzyFormationController
    from gcs.control.gains import Gains
    from gcs.lab.fitness import batch_objective, case_set, criteria_from_traj
    from gcs.lab.kernel import FusedKernel
    from gcs.tuning.sets import load, training_cases

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=10, help="simulated control steps per case (0.1 s each)")
    ap.add_argument("--population", type=int, default=6)
    ap.add_argument("--naive-generations", type=int, default=2)
    ap.add_argument("--batched-generations", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--compare-population", type=int, default=20)
    ap.add_argument("--compare-generations", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=2, help="alternate runs of the kernel / closedloop comparison")
    args = ap.parse_args(argv)

    sc = load(["paper"])
    cases = case_set(sc, args.seed, 0, args.steps * sc["paper"].dt_s)  # the paper run's own start poses
    case = cases.cases[0]
    kernel = FusedKernel(FuzzyFormationController(case.scenario.formation()))
    naive_ctrl = skfuzzy_controller(case.scenario.formation())
    crit = "itae"

    def batched_fitness(ga, solutions, idx):
        return list(-batch_objective(cases, np.atleast_2d(solutions), crit, kernel=kernel))

    def naive_fitness(ga, solution, idx):
        naive_ctrl.gains = Gains.from_vector(np.asarray(solution, float))
        traj = run(case.scenario, naive_ctrl, start=tuple(a[None, :] for a in case.start), duration_s=cases.duration_s)
        return -float(criteria_from_traj(traj, case.scenario, crit)["J"][0])

    print(f"workload: paper scenario, {args.steps} steps of {sc['paper'].dt_s} s, population {args.population}, "
          f"criterion {crit}")
    b_s, b_ga = ga_seconds_per_generation(batched_fitness, args.population, args.population,
                                          args.batched_generations, args.seed)
    print(f"batched: {b_s:.4f} s/generation over {args.batched_generations} generations")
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
    batch_objective(full, sol, crit, kernel=kernel)
    full_s = time.perf_counter() - t
    print(f"info: one batched generation of gcs tune's training set ({len(full.cases)} cases x 18 new solutions, "
          f"{full.duration_s:g} s): {full_s:.3f} s")
    cmp, n_cases = compare_kernel_closedloop(args.seed, args.compare_population, args.compare_generations,
                                             args.repeats, crit)
    print(f"training set ({n_cases} cases x population {args.compare_population}, best of {args.repeats}): "
          f"fused kernel {cmp['kernel']:.3f} s/generation, closedloop.run {cmp['closedloop']:.3f} s/generation")
    print(json.dumps({"batched_s_per_generation": round(b_s, 5), "naive_s_per_generation": round(n_s, 4),
                      "speedup": round(n_s / b_s, 1), "steps": args.steps, "population": args.population,
                      "fitness_max_rel_diff": rel, "full_training_set_batched_s_per_generation": round(full_s, 3),
                      "kernel_s_per_generation": round(cmp["kernel"], 4),
                      "closedloop_s_per_generation": round(cmp["closedloop"], 4),
                      "closedloop_over_kernel": round(cmp["closedloop"] / cmp["kernel"], 3)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
