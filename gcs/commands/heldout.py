"""`gcs heldout`: compare gains files on the held-out cases (evaluation in gcs.lab.heldout).

    gcs heldout --criterion itae paper50 fleet tuned [--json out.json]
"""

from __future__ import annotations

import json
from pathlib import Path


def register(sub):
    from gcs.data import arg_type, names
    from gcs.lab.fitness import CRITERIA

    p = sub.add_parser("heldout", help="compare gains files on the held-out cases (exact engine, full durations)",
                       description="Every gain set runs every held-out case (start poses from seeds the GA never "
                       "saw, the full scenario durations, the exact Mamdani engine, plus the five-robot quadrants "
                       "scenario); prints a Markdown table of J, its leader part and the formation RMS. "
                       "Same as `python -m gcs.lab.heldout`.")
    p.add_argument("gains", nargs="+", type=arg_type("gains"),
                   help=f"gains TOML files or bundled names ({', '.join(names('gains'))})")
    p.add_argument("--criterion", choices=CRITERIA, default="itae", help="error criterion (default itae)")
    p.add_argument("--json", type=Path, default=None, help="also write the full result as JSON")
    p.set_defaults(func=run_command)


def run_command(args) -> int:
    """A bad gains file raises GainsError: one line, exit code 2."""
    from gcs.control.gains import load_gains
    from gcs.lab.heldout import evaluate, markdown
    from gcs.tuning.sets import heldout_cases

    sets = {str(g): load_gains(g) for g in args.gains}
    res = evaluate(sets, args.criterion, heldout_cases())
    print("held-out cases:", ", ".join(res["cases"]))
    print(markdown(res))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0
