"""`gcs demo`: the main job on an embedded default (what `make demo` runs)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def register(sub):
    p = sub.add_parser("demo", help="run the paper scenario end to end on the embedded default")
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.set_defaults(func=run_command)


def run_command(args) -> int:
    from gcs.commands.simulate import _print_summary, simulate

    print("fleet-gcs demo: the paper's three-robot formation (deploy/scenarios/paper.toml), in-process,")
    print("fuzzy controllers with deploy/gains/fleet.toml against the classical baseline")
    m = simulate(ROOT / "deploy/scenarios/paper.toml", args.out, "both", ROOT / "deploy/gains/fleet.toml")
    _print_summary(m, args.out)
    return 0
