"""A Zenoh router in one Python process: ``gcs router --listen tcp/127.0.0.1:7447``.

(``python -m gcs.io.router`` is the same command.)

zenoh-python's session opened with mode "router" is a real router (no zenohd
needed). Multicast scouting and shared memory are off; endpoints explicit.
Processes going through it should be Zenoh *clients* (a router does not
forward peer-to-peer traffic). Ends cleanly on SIGINT/SIGTERM (session closed).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

log = logging.getLogger("gcs.io.router")


DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"e.g. {DEFAULT_LISTEN} (repeat); default {DEFAULT_LISTEN}")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to mesh with")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def check_endpoints(a) -> None:
    """Raise UsageError for an endpoint that is not PROTO/ADDRESS."""
    from gcs.errors import UsageError

    for ep in a.listen + a.connect:
        proto, sep, addr = ep.partition("/")
        if not sep or not proto or not addr:
            raise UsageError(f"Zenoh endpoint {ep!r} must look like tcp/HOST:PORT")


def main(argv=None) -> int:
    """``python -m gcs.io.router``: same as ``gcs router``."""
    from gcs.errors import UsageError

    p = argparse.ArgumentParser(prog="python -m gcs.io.router", description=__doc__.splitlines()[0])
    add_arguments(p)
    a = p.parse_args(argv)
    try:
        check_endpoints(a)
    except UsageError as e:
        p.error(str(e))
    logging.basicConfig(level=a.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    return serve(a)


def serve(a) -> int:
    """Run the router until SIGINT/SIGTERM; prints ``ready`` once listening. Exit code 1 if it cannot open."""
    from fleetbase.links import LinkError
    from fleetbase.zenoh_session import open_zenoh

    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    listen = a.listen or [DEFAULT_LISTEN]
    try:
        session = open_zenoh("router", a.connect, listen, open_timeout_s=1.0)
    except LinkError as exc:
        log.error("%s", exc)
        return 1
    try:
        log.info("Zenoh router listening on %s", ", ".join(listen))
        print("ready", flush=True)
        stop.wait()
        return 0
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
