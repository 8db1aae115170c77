"""The `gcs` command line. Each command lives in a module with a `register(subparsers)`.

User mistakes (bad arguments, bad config or scenario files) print one line
and exit with code 2; they never show a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

#: every user-facing entry point, in the order `gcs --help` lists them
COMMANDS = (
    "gcs.commands.simulate",
    "gcs.commands.demo",
    "gcs.commands.explore",
    "gcs.commands.explore_cases",
    "gcs.tuning.cli",
    "gcs.commands.heldout",
    "gcs.commands.run",
    "gcs.commands.status",
    "gcs.commands.ctl",
    "gcs.commands.web",
    "gcs.commands.mapwatch",
    "gcs.commands.router",
    "gcs.commands.bridge",
    "gcs.commands.secrets",
    "gcs.commands.signing",
)


from gcs.errors import UsageError  # noqa: E402,F401  (re-exported: gcs.cli.UsageError)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gcs", description="fleet-gcs: MAVLink ground control for rover fleets")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-v info, -vv debug)")
    sub = p.add_subparsers(dest="command", required=True)
    for mod in COMMANDS:
        importlib.import_module(mod).register(sub)
    return p


def main(argv=None) -> int:
    from fleetbase.errors import UserError
    from gcs.control.fuzzy import NonFiniteInputError

    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"gcs {args.command}: error: {_one_line(e)}", file=sys.stderr)
        return e.exit_code
    except NonFiniteInputError as e:
        print(f"gcs {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"gcs {args.command}: interrupted", file=sys.stderr)
        return 130


def _one_line(e: Exception) -> str:
    """The message on one line (a message quoting a file's text could carry a newline)."""
    return " ".join(line.strip() for line in str(e).splitlines() if line.strip())


if __name__ == "__main__":
    # `python -m gcs.cli` runs this file as __main__; use the one gcs.cli module
    # so that the exception classes the commands raise are the ones caught here.
    from gcs.cli import main as _main

    sys.exit(_main())
