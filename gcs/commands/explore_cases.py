"""`gcs explore-cases`: seeded batches of exploration cases (run by gcs.lab.explore_cases), one JSON object out.

    gcs explore-cases mined --worlds 50        the mined field: coverage, contacts, map accuracy
    gcs explore-cases detour --worlds 20       GA detour vs repulsion alone
"""

from __future__ import annotations

import argparse


def _worlds(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of worlds, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1 world, got {v}")
    return v


def register(sub):
    p = sub.add_parser("explore-cases", help="seeded batches of exploration cases (mined field, GA detour); "
                       "prints one JSON object",
                       description="Seeded random worlds run as one in-process batch; prints one JSON object "
                       "of results. Same as `python -m gcs.lab.explore_cases`.")
    p.add_argument("case", choices=("mined", "detour"),
                   help="mined: the mined field (coverage, contacts, map accuracy); "
                   "detour: GA detour vs repulsion alone")
    p.add_argument("--worlds", type=_worlds, default=50, help="seeded worlds, run as one batch (default 50)")
    p.set_defaults(func=run_command)


def run_command(args) -> int:
    from gcs.lab.explore_cases import run_command as run

    return run(args)
