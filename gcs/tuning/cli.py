"""`gcs tune`: GA tuning of the ten scaling factors (the paper's section III).

    gcs tune --generations 50 --population 20 --criterion itae --seed 1 --out tuned.toml [--compare 30,50,80]

Writes the gains file (loadable with ``--gains`` by ``gcs simulate``), the
convergence figure ``<out stem>_convergence.png`` (like Fig. 8) and, with
``--compare``, a Table III-like table ``<out stem>_table.md`` / ``.json``.

``--compare 30,50,80`` runs ONE GA to the largest generation count and takes
the best gains after 30, 50 and 80 generations (with the same seed a shorter
run is exactly the first generations of a longer one, so this equals three
separate runs); the gains file holds the best after ``--generations``.
Ctrl-C stops the GA and writes the best gains found so far (meta.interrupted
= 1), then exits with code 130. Bad arguments: a message and exit code 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {s!r}")
    return v


def _population(s: str) -> int:
    v = _positive_int(s)
    if v < 4:
        raise argparse.ArgumentTypeError(f"population must be at least 4, got {v}")
    return v


def _seed(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer seed, got {s!r}") from None
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"seed must be in [0, 2**32), got {v}")
    return v


def _compare(s: str) -> tuple[int, ...]:
    parts = [p.strip() for p in s.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError("expected a comma-separated list of generation counts, e.g. 30,50,80")
    return tuple(sorted(set(_positive_int(p) for p in parts)))


def _horizon(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {s!r}") from None
    if not 1.0 <= v <= 3600.0:
        raise argparse.ArgumentTypeError(f"horizon must be in [1, 3600] s, got {v}")
    return v


def _jitter(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {s!r}") from None
    if not 0 <= v <= 50:
        raise argparse.ArgumentTypeError(f"jitter count must be in [0, 50], got {v}")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    from gcs.lab.fitness import CRITERIA
    from gcs.tuning.sets import DEFAULT_HORIZON_S, DEFAULT_JITTER, GENERAL_HORIZON_S

    p.add_argument("--generations", type=_positive_int, default=50, help="generations (default 50)")
    p.add_argument("--population", type=_population, default=20, help="solutions per population (default 20)")
    p.add_argument("--criterion", choices=CRITERIA, default="itae", help="error criterion (default itae)")
    p.add_argument("--seed", type=_seed, default=1, help="seed of the GA and of the training start poses")
    p.add_argument("--out", type=Path, required=True, help="gains TOML to write")
    p.add_argument("--compare", type=_compare, default=None, metavar="G1,G2,...",
                   help="also tabulate the best gains after these generation counts (Table III)")
    p.add_argument("--set", dest="training_set", choices=("general", "paper-arc"), default="general",
                   help="training set: general (gcs.tuning.sets.TRAIN_SPECS: both directions, lines and arcs, "
                   "20-90 %% of max speed, V / column / line abreast, 3-7 rovers; default) or paper-arc (the "
                   "paper line and the ccw arc, three robots)")
    p.add_argument("--horizon", type=_horizon, default=None,
                   help=f"training run length in seconds (default {GENERAL_HORIZON_S:g} general, "
                   f"{DEFAULT_HORIZON_S:g} paper-arc)")
    p.add_argument("--jitter", type=_jitter, default=None,
                   help=f"seeded start poses per training case (general: sets of near-slot starts, default 1, "
                   f"0 counts as 1) or extra ones per scenario (paper-arc, default {DEFAULT_JITTER})")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def register(subparsers) -> None:
    p = subparsers.add_parser("tune", help="GA tuning of the ten scaling factors (pygad, batched)",
                              description=__doc__.split("\n\n")[0])
    add_arguments(p)
    p.set_defaults(func=run_command)


def run_command(args) -> int:
    from gcs.control.gains import TABLE_III, dump_gains
    from gcs.tuning import report
    from gcs.lab.fitness import batch_objective
    from gcs.tuning.ga import tune

    t0 = time.perf_counter()
    out: Path = args.out
    out.parent.mkdir(parents=True, exist_ok=True)
    compare = args.compare or ()
    total = max((args.generations,) + tuple(compare))
    cases = chosen_cases(args)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="gen", desc=f"GA {args.criterion}", file=sys.stderr, dynamic_ncols=True)

    def progress(gen: int, best_j: float) -> None:
        if bar is not None:
            bar.set_postfix_str(f"best J {best_j:.5g}", refresh=False)
            if gen > 0:
                bar.update(1)
            else:
                bar.refresh()

    template = _template(cases)
    try:
        res = tune(cases, total, args.population, args.criterion, args.seed,
                   snapshot_at=set(compare) | {args.generations}, on_generation=progress, controller=template)
    finally:
        if bar is not None:
            bar.close()
    done = res.generations_completed
    gains, j = res.snapshots.get(args.generations, (res.best_gains, res.best_J))
    meta = {
        "source": "gcs tune (pygad, batched fitness)",
        "criterion": args.criterion,
        "training_J": float(j),
        "generations": int(min(args.generations, done)),
        "population": args.population,
        "seed": args.seed,
        "training_set": args.training_set,
        "horizon_s": float(cases.duration_s),
        "training_cases": ", ".join(c.label for c in cases.cases),
        "interrupted": int(res.interrupted),
    }
    out.write_text(dump_gains(gains, meta))
    # The paper's three columns on the same training cases (one batched run).
    paper = dict(zip((30, 50, 80), batch_objective(
        cases, [TABLE_III[g].as_vector() for g in (30, 50, 80)], args.criterion, controller=template).tolist()))
    fig_path = out.with_name(out.stem + "_convergence.png")
    report.convergence_figure(res.history_J, fig_path, args.criterion, marks=compare,
                              reference=("paper Table III, 50 gen.", paper[50]))
    written = [out, fig_path]
    if compare:
        cols = {g: res.snapshots[g] for g in compare if g in res.snapshots}
        t = report.table(cols, args.criterion, paper)
        md, js = out.with_name(out.stem + "_table.md"), out.with_name(out.stem + "_table.json")
        report.write_table(t, md, js)
        written += [md, js]
    print(f"gcs tune: best {args.criterion.upper()} J = {j:.6g} after {min(args.generations, done)} generations "
          f"({res.evaluations} solutions simulated, GA {res.seconds:.1f} s, total {time.perf_counter() - t0:.1f} s)")
    print("gcs tune: wrote " + ", ".join(str(p) for p in written))
    if res.interrupted:
        print(f"gcs tune: interrupted after generation {done}; kept the best gains so far", file=sys.stderr)
        return 130
    return 0


def chosen_cases(args):
    """The training CaseSet of ``--set``, ``--horizon``, ``--jitter``, ``--seed``."""
    from gcs.tuning import sets

    if args.training_set == "paper-arc":
        return sets.paper_arc_cases(args.seed, args.horizon or sets.DEFAULT_HORIZON_S,
                                    sets.DEFAULT_JITTER if args.jitter is None else args.jitter)
    return sets.training_cases(args.seed, args.horizon or sets.GENERAL_HORIZON_S, max(1, args.jitter or 1))


def _template(cases):
    from gcs.control.formation import FuzzyFormationController

    return FuzzyFormationController(cases.cases[0].scenario.formation(), surface=True)


def main(argv=None) -> int:
    """Stand-alone entry (``python -m gcs.tuning.cli``), same behaviour as ``gcs tune``."""
    from gcs.control.gains import GainsError
    from gcs.scenario import ScenarioError

    p = argparse.ArgumentParser(prog="gcs tune", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_command(args)
    except (GainsError, ScenarioError) as e:
        print(f"gcs tune: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gcs tune: interrupted before any generation finished; nothing written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
