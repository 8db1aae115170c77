"""The training and held-out case sets (which scenarios, which start poses, how long).

Training (what the GA sees): the paper's run and the arc path
(the bundled gcs/data/scenarios/paper.toml, arc.toml), each with its file's start poses
plus ``n_jitter`` start poses drawn from ``numpy.random.default_rng(seed)``
(leader up to 150 units off the path, each follower within 140 units of its
slot, headings within +-30 degrees), over a shortened horizon (default
120 s, enough for the jittered followers to settle; the GA is about the
fuzzy law near the slot, the rejoin supervisor handles far starts).

Held-out (what the README reports): start poses drawn from other seeds
(HELDOUT_SEEDS, never a training seed of the documented command), the full
scenario durations (800 s line, 1000 s arc), the exact Mamdani engine rather
than the surface table used for training, plus the five-robot quadrants
scenario, which is not in the training set at all.
"""

from __future__ import annotations

from pathlib import Path

from gcs.data import scenario_path
from gcs.scenario import load_scenario
import numpy as np

from gcs.lab.fitness import Case, CaseSet, case_set, jittered_start
from gcs.tuning.cases import CaseSpec, feasibility, make_scenario, planned_speed
TRAIN_SCENARIOS = ("paper", "arc")
DEFAULT_HORIZON_S = 120.0
DEFAULT_JITTER = 2
HELDOUT_SEEDS = {"paper": 9001, "arc": 9002}
HELDOUT_JITTER = 4


def load(names, directory: Path | None = None):
    """Scenarios by name: the bundled ones (gcs.data), or ``directory/<name>.toml``."""
    return {n: load_scenario(directory / f"{n}.toml" if directory is not None else scenario_path(n))
            for n in names}


def paper_arc_cases(seed: int, horizon_s: float = DEFAULT_HORIZON_S, n_jitter: int = DEFAULT_JITTER) -> CaseSet:
    """The original training set: the paper line and the ccw arc, three robots, v_d = 5."""
    return case_set(load(TRAIN_SCENARIOS), seed, n_jitter, horizon_s)


# ------------------------------------------------------------------ the general sets (gcs.tuning.cases)

#: The training set `gcs tune` uses by default: both turning directions and straight lines, arcs of
#: radius 1500 / 3000 / 6000, v_d from 20 % to 90 % of max speed, V, column and line-abreast
#: formations of 3 to 7 rovers, every case feasible with >= 10 % speed margin on every slot. Six cases
#: (the GA's 50 x 20 must stay under 10 s: cost ~ cases x largest formation x horizon).
TRAIN_SPECS = (
    CaseSpec("v", 3, 2.0, None),
    CaseSpec("v", 7, 5.0, 1500.0, False),
    CaseSpec("column", 5, 9.0, None),
    CaseSpec("column", 4, 4.0, 3000.0, True),
    CaseSpec("line", 3, 7.0, 6000.0, False),
    CaseSpec("line", 6, 3.0, 3000.0, True),
)
GENERAL_HORIZON_S = 16.0
#: start poses near the slots, every robot already at its slot's speed (CaseSet.moving_start): the GA
#: tunes the fuzzy law near the slot (the rejoin supervisor handles far starts); the leader up to 40
#: units off the path, followers within 40 units of their slots, headings +-15 deg.
NEAR_SLOT = {"slot_radius": 40.0, "leader_offset": 40.0, "heading_deg": 15.0}

#: Held-out: disjoint from training in shapes (echelon, wide V), speeds, curvatures (radius 1000,
#: 2000, 4000, 10000; no straight line), start seeds; both directions; 3 to 7 rovers.
HELDOUT_SPEEDS = (2.2, 3.5, 5.5, 6.5, 7.5, 8.5)
HELDOUT_RADII = (1000.0, 2000.0, 4000.0, 10000.0)
HELDOUT_SHAPES = ("echelon", "wide_v")
GENERAL_HELDOUT_SEED = 9101
GENERAL_HELDOUT_S = 120.0


def heldout_specs() -> tuple[CaseSpec, ...]:
    """shapes x radii x directions (16 paths), speeds and sizes cycled over them; infeasible ones
    are kept out here (the scenario grid reports them)."""
    out = []
    i = 0
    for shape in HELDOUT_SHAPES:
        for radius in HELDOUT_RADII:
            for ccw in (True, False):
                for _ in range(2):
                    for tries in range(len(HELDOUT_SPEEDS)):  # the next speed that is feasible here
                        spec = CaseSpec(shape, 3 + i % 5, HELDOUT_SPEEDS[(i + tries) % len(HELDOUT_SPEEDS)],
                                        radius, ccw)
                        if not feasibility(spec):
                            break
                    i += 1
                    if not feasibility(spec):
                        out.append(spec)
    return tuple(out)


def general_cases(specs, seed: int, duration_s: float, near_slot=NEAR_SLOT, plan: bool = False) -> CaseSet:
    """One case per spec, its start poses jittered near the slots from default_rng(seed); ``plan``: each at
    the mission planner's speed (gcs.tuning.cases.planned_speed), else at its v_d."""
    rng = np.random.default_rng(seed)
    cases = []
    for spec in specs:
        sc = make_scenario(spec, duration_s, v_d=planned_speed(spec) if plan else None)
        cases.append(Case(f"{spec.label}#{seed}", sc, jittered_start(sc, rng, **near_slot)))
    return CaseSet(tuple(cases), duration_s, moving_start=True)


def training_cases(seed: int, horizon_s: float = GENERAL_HORIZON_S, n_jitter: int = 1) -> CaseSet:
    """The general training set: TRAIN_SPECS, ``n_jitter`` seeded near-slot starts each."""
    sets = [general_cases(TRAIN_SPECS, seed * 1000 + j, horizon_s) for j in range(n_jitter)]
    return CaseSet(tuple(c for cs in sets for c in cs.cases), horizon_s, moving_start=True)


def general_heldout_cases(duration_s: float = GENERAL_HELDOUT_S, plan: bool = True) -> CaseSet:
    """The held-out set, each case at the mission planner's speed as `gcs simulate` would run it (``plan``
    False: at its v_d, the held-out set before the planner was applied to it)."""
    return general_cases(heldout_specs(), GENERAL_HELDOUT_SEED, duration_s, plan=plan)


def heldout_cases() -> list[CaseSet]:
    """One CaseSet per scenario (each has its own duration / robots)."""
    out = []
    for name, seed in HELDOUT_SEEDS.items():
        sc = load([name])
        out.append(case_set(sc, seed, HELDOUT_JITTER, sc[name].duration_s, include_file_starts=False))
    q = load(["quadrants"])
    out.append(case_set(q, 0, 0, q["quadrants"].duration_s, include_file_starts=True))
    return out
