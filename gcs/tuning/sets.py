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
from gcs.lab.fitness import CaseSet, case_set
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


training_cases = paper_arc_cases


def heldout_cases() -> list[CaseSet]:
    """One CaseSet per scenario (each has its own duration / robots)."""
    out = []
    for name, seed in HELDOUT_SEEDS.items():
        sc = load([name])
        out.append(case_set(sc, seed, HELDOUT_JITTER, sc[name].duration_s, include_file_starts=False))
    q = load(["quadrants"])
    out.append(case_set(q, 0, 0, q["quadrants"].duration_s, include_file_starts=True))
    return out
