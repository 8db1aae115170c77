"""A Zenoh router in one Python process: ``gcs router --secrets DIR --listen tls/127.0.0.1:7447``.

(``python -m gcs.io.router`` is the same command.)

zenoh-python's session opened with mode "router" is a real router (no zenohd
needed). Multicast scouting and shared memory are off; endpoints explicit.
Secure by default: with ``--secrets DIR`` it runs DIR/router.json5 (TLS with
mutual authentication, user/password, access control by role; made by
``gcs secrets init DIR``); only ``--insecure`` runs it on plain tcp, loudly.
Processes going through it should be Zenoh *clients* (a router does not
forward peer-to-peer traffic). Ends cleanly on SIGINT/SIGTERM (session closed).
zenoh's 10 s SO_LINGER is turned off on every link (fleetbase.linger: a dead peer
link's close would otherwise block the router's receive threads; --keep-linger
keeps it).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

log = logging.getLogger("gcs.io.router")


DEFAULT_LISTEN = "tls/127.0.0.1:7447"  #: tcp/127.0.0.1:7447 with --insecure


def add_arguments(p: argparse.ArgumentParser) -> None:
    from fleetbase import zenoh_security

    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"e.g. {DEFAULT_LISTEN} (repeat); default {DEFAULT_LISTEN}. To reach other machines, "
                        "name one interface address (tls/192.168.1.10:7447), never 0.0.0.0")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to mesh with")
    p.add_argument("--lease-ms", type=int, default=None, metavar="MS",
                   help="transport lease: a silent (cut) link is closed after MS without traffic, keep-alives "
                        "every MS/6, peers redialled every <= 1 s (zenoh default: 10000 ms, redial <= 4 s); "
                        "a router mesh across sites uses 1500 (docs/multihost.md)")
    p.add_argument("--keep-linger", action="store_true",
                   help="keep zenoh's 10 s SO_LINGER on the links: closing a dead peer link then blocks one of the "
                        "router's two receive threads until the peer answers or 10 s pass, and with two dead links "
                        "the router forwards nothing, not even between its local clients (docs/multihost.md); "
                        "default: turned off on every link (fleetbase.linger)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    zenoh_security.add_arguments(p, default_role="router")


def check_endpoints(a) -> None:
    """Raise UsageError for an endpoint that is not PROTO/ADDRESS."""
    from gcs.errors import UsageError

    for ep in a.listen + a.connect:
        proto, sep, addr = ep.partition("/")
        if not sep or not proto or not addr:
            raise UsageError(f"Zenoh endpoint {ep!r} must look like tcp/HOST:PORT")
    if getattr(a, "lease_ms", None) is not None and not 200 <= a.lease_ms <= 600_000:
        raise UsageError(f"--lease-ms {a.lease_ms}: expected 200..600000 ms")


def main(argv=None) -> int:
    """``python -m gcs.io.router``: same as ``gcs router``."""
    from gcs.errors import UsageError

    p = argparse.ArgumentParser(prog="python -m gcs.io.router", description=__doc__.splitlines()[0])
    add_arguments(p)
    a = p.parse_args(argv)
    from fleetbase.errors import UserError

    try:
        check_endpoints(a)
    except UsageError as e:
        p.error(str(e))
    logging.basicConfig(level=a.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return serve(a)
    except UserError as e:
        print(f"python -m gcs.io.router: error: {e}", file=sys.stderr)
        return e.exit_code


def serve(a) -> int:
    """Run the router until SIGINT/SIGTERM; prints ``ready`` once listening. Exit code 1 if it cannot open."""
    from fleetbase import zenoh_security
    from fleetbase.linger import LingerGuard
    from fleetbase.links import LinkError
    from fleetbase.zenoh_session import open_zenoh

    security = zenoh_security.from_args(a, "gcs router")  # SecurityError: a UserError, exit 2
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    listen = a.listen or [DEFAULT_LISTEN.replace("tls/", f"{security.scheme}/")]
    guard = None if getattr(a, "keep_linger", False) else LingerGuard().start()  # before the first link
    try:
        session = open_zenoh("router", a.connect, listen, open_timeout_s=1.0, security=security, tuning=_tuning(a))
    except LinkError as exc:
        log.error("%s", exc)
        return 1
    try:
        log.info("Zenoh router listening on %s (%s)", ", ".join(listen),
                 "INSECURE: plain tcp, no auth, no ACL" if security.insecure else
                 f"TLS + mTLS + usrpwd + ACL from {security.secrets_dir}")
        print("ready", flush=True)
        _zenoh_log_to_stderr()
        stop.wait()
        return 0
    finally:
        session.close()
        if guard is not None:
            guard.stop()
            log.info("SO_LINGER turned off on %d link socket(s)", guard.cleared)


def _tuning(a):
    """The lease / keep-alive / redial tuning of ``--lease-ms`` (None: zenoh's defaults)."""
    from fleetbase.zenoh_session import MESH_TUNING, LinkTuning

    ms = getattr(a, "lease_ms", None)
    return None if ms is None else LinkTuning(ms, MESH_TUNING.keep_alive, MESH_TUNING.retry_init_ms,
                                              MESH_TUNING.retry_max_ms)


#: zenoh's own log: rejected TLS handshakes (warn), logins accepted or refused (debug of the accept step), clients matching no ACL subject (info)
ZENOH_LOG = "warn,zenoh_transport::unicast::establishment::accept=debug,zenoh::net::routing::interceptor::access_control=info"


def _zenoh_log_to_stderr() -> None:
    """zenoh writes its log to stdout: after ``ready`` point stdout at stderr (the router's log) and
    turn it on (RUST_LOG overrides ZENOH_LOG). Nothing else is printed to stdout after ``ready``."""
    import os

    import zenoh

    sys.stdout.flush()
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    zenoh.init_log_from_env_or(ZENOH_LOG)


if __name__ == "__main__":
    sys.exit(main())
