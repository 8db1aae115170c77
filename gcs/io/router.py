"""A Zenoh router in one Python process: ``python -m gcs.io.router --listen tcp/127.0.0.1:7447``.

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

from fleetbase.links import LinkError
from fleetbase.zenoh_session import open_zenoh

log = logging.getLogger("gcs.io.router")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.io.router", description=__doc__.splitlines()[0])
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="e.g. tcp/127.0.0.1:7447 (repeat); default tcp/127.0.0.1:7447")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to mesh with")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    a = p.parse_args(argv)
    for ep in a.listen + a.connect:
        proto, sep, addr = ep.partition("/")
        if not sep or not proto or not addr:
            p.error(f"Zenoh endpoint {ep!r} must look like tcp/HOST:PORT")
    logging.basicConfig(level=a.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    listen = a.listen or ["tcp/127.0.0.1:7447"]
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
