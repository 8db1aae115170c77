"""The genetic algorithm (pygad) over the ten scaling factors of Table III.

Genes: the ten factors in GAIN_NAMES order, each searched uniformly inside
its documented bounds (gcs.control.gains.GAIN_BOUNDS; pygad's gene_space, so
mutation replaces a gene by a uniform draw inside its bounds).

Fitness: -J, J the mean criterion over the training cases
(gcs.lab.fitness); the whole population (every solution pygad has not
seen yet) is simulated in one batched closed-loop run per generation
(fitness_batch_size = population size).

Reproducible: pygad's own generators are seeded with ``random_seed = seed``,
the initial population is drawn from ``numpy.random.default_rng(seed)``
(uniform inside the bounds, row 0 = the paper's Table III 50-generation
column), and the training start poses come from their own seeded Generator.
Same seed, same arguments -> same gains.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from gcs.control.formation import FuzzyFormationController
from gcs.control.gains import GAIN_NAMES, TABLE_III, Gains
from gcs.lab.fitness import CaseSet, batch_objective, bounds_arrays, check_criterion


@dataclass
class GAResult:
    best_gains: Gains
    best_J: float
    generations_completed: int
    history_J: list[float]  # best J after generation 0 (initial population), 1, ... n
    snapshots: dict[int, tuple[Gains, float]] = field(default_factory=dict)  # generation -> (gains, J)
    evaluations: int = 0
    interrupted: bool = False
    seconds: float = 0.0


def initial_population(rng: np.random.Generator, size: int) -> np.ndarray:
    lo, hi = bounds_arrays()
    pop = rng.uniform(lo, hi, (size, len(GAIN_NAMES)))
    pop[0] = TABLE_III[50].as_vector()
    return pop


def tune(cases: CaseSet, generations: int, population: int, criterion: str, seed: int,
         snapshot_at=(), on_generation: Callable[[int, float], None] | None = None,
         should_stop: Callable[[], bool] | None = None,
         controller: FuzzyFormationController | None = None) -> GAResult:
    """Run the GA. ``on_generation(gen, best_J)`` is called after every generation;
    when ``should_stop()`` turns true the run stops after the current
    generation, and on KeyboardInterrupt (Ctrl-C) it stops at once; either way
    the best gains found so far are returned (interrupted=True). ``controller``: a
    FuzzyFormationController template (surface tables) to reuse, else one is built."""
    import pygad

    check_criterion(criterion)
    if generations < 1 or population < 2:
        raise ValueError("need generations >= 1 and population >= 2")
    lo, hi = bounds_arrays()
    # One template (rule bases, surface tables, formation, rejoin) for every generation;
    # each generation is one batched gcs.lab.closedloop.run of it with the population's gains.
    if controller is None:
        controller = FuzzyFormationController(cases.cases[0].scenario.formation(), surface=True)
    best = {"J": np.inf, "sol": None, "evals": 0}

    def fitness(ga, solutions, idx):
        sol = np.atleast_2d(solutions)
        j = batch_objective(cases, sol, criterion, controller=controller)
        best["evals"] += len(j)
        k = int(np.argmin(j))
        if j[k] < best["J"]:
            best["J"], best["sol"] = float(j[k]), sol[k].copy()
        if not history:  # the first batch is the whole initial population: generation 0
            record(0)
        return list(-j)

    history: list[float] = []
    snapshots: dict[int, tuple[Gains, float]] = {}
    wanted = set(int(g) for g in snapshot_at)
    state = {"interrupted": False}

    def record(gen):
        history.append(best["J"])
        if gen in wanted:
            snapshots[gen] = (Gains.from_vector(best["sol"]), best["J"])
        if on_generation is not None:
            on_generation(gen, best["J"])

    def on_gen(ga):
        record(ga.generations_completed)
        if should_stop is not None and should_stop():
            state["interrupted"] = True
            return "stop"
        return None

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    ga = pygad.GA(
        num_generations=generations,
        num_parents_mating=max(2, population // 2),
        fitness_func=fitness,
        fitness_batch_size=population,
        initial_population=initial_population(rng, population),
        gene_type=float,
        gene_space=[{"low": float(a), "high": float(b)} for a, b in zip(lo, hi)],
        parent_selection_type="tournament",
        K_tournament=3,
        keep_elitism=2,
        crossover_type="uniform",
        mutation_type="random",
        mutation_probability=0.15,
        random_seed=seed,
        on_generation=on_gen,
        suppress_warnings=True,
    )
    try:
        ga.run()
    except KeyboardInterrupt:  # Ctrl-C: keep the best gains found so far
        state["interrupted"] = True
    if best["sol"] is None:
        raise KeyboardInterrupt("interrupted before the first generation was evaluated")
    return GAResult(
        best_gains=Gains.from_vector(best["sol"]), best_J=best["J"], generations_completed=len(history) - 1,
        history_J=history, snapshots=snapshots, evaluations=best["evals"], interrupted=state["interrupted"],
        seconds=time.perf_counter() - t0,
    )
