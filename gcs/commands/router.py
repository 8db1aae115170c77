"""`gcs router`: a Zenoh router in this process (what rovers and `gcs run` connect to as clients)."""

from __future__ import annotations

import logging


def register(sub):
    from gcs.io.router import add_arguments

    p = sub.add_parser("router", help="run a Zenoh router (no zenohd needed); prints 'ready' once listening",
                       description="A Zenoh router in one process: multicast scouting and shared memory off, "
                       "explicit endpoints. Rovers and `gcs run` connect to it in client mode. "
                       "Ends on Ctrl-C / SIGTERM. Same as `python -m gcs.io.router`.")
    add_arguments(p)
    p.set_defaults(func=run_command)


def run_command(args) -> int:
    from gcs.io.router import check_endpoints, serve

    check_endpoints(args)
    logging.getLogger().setLevel(args.log_level)
    return serve(args)
