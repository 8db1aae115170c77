"""`gcs web`: the operator's web station: a Zenoh client of one fleet and an HTTP + WebSocket server
serving one page (map, fleet table, formation errors, the operator's buttons).

    gcs web --fleet sim --secrets secrets                       http://127.0.0.1:8080/, operator role
    gcs web --fleet sim --secrets watcher-creds --role watcher  read-only: no buttons
    gcs web --fleet sim --insecure --connect tcp/127.0.0.1:7447 --listen 127.0.0.1:8090

It listens on loopback only unless --allow-remote is given (anyone who reaches the page may command
the fleet with this station's credential; the page has no login of its own). Every asset ships in
the package: no CDN, no map tiles.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import logging
import signal
import sys

from fleetbase import zenoh_security

from gcs.commands.zenoh_client import DEFAULT_CONNECT, default_connect
DEFAULT_LISTEN = "127.0.0.1:8080"
log = logging.getLogger("gcs.web")


def register(sub):
    p = sub.add_parser("web", help="the web station: live map, fleet table and operator buttons in a browser",
                       description=__doc__.split("`: ", 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fleet", default="sim", help="fleet name (the config's fleet.name; default sim)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh router endpoint to connect to (repeat; default {DEFAULT_CONNECT})")
    p.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help=f"HTTP address of the page (default {DEFAULT_LISTEN}; loopback unless --allow-remote)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a --listen address other than loopback (logged loudly: whoever reaches it may "
                        "command the fleet)")
    p.add_argument("--rate-hz", type=float, default=5.0, help="updates pushed to the browsers per second (default 5)")
    zenoh_security.add_arguments(p, default_role="operator")
    p.set_defaults(func=run_command)


def parse_listen(text: str, allow_remote: bool) -> tuple[str, int]:
    """(host, port) of --listen; UsageError naming the flag for a bad or (without --allow-remote) remote one."""
    from gcs.errors import UsageError

    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--listen: expected HOST:PORT (e.g. {DEFAULT_LISTEN}), got {text!r}")
    try:
        ip = ipaddress.ip_address(host)
        loopback = ip.is_loopback
    except ValueError:
        loopback = host == "localhost"
    if not loopback and not allow_remote:
        raise UsageError(f"--listen {text}: not a loopback address; anyone who reaches the page may command the "
                         f"fleet: add --allow-remote to mean it")
    if not loopback:
        log.warning("gcs web: LISTENING ON %s, NOT LOOPBACK (--allow-remote): anyone who reaches it may command "
                    "the fleet with this station's credential", text)
    return host, int(port)


def run_command(args) -> int:
    from fleetbase.links import LinkError
    from fleetbase.zenoh_session import check_endpoints, open_zenoh
    from gcs.errors import UsageError
    from gcs.io.web import WebStation
    from gcs.web.view import StationView
    from protocols import keys

    try:
        keys.validate_fleet(args.fleet)
    except ValueError as exc:
        raise UsageError(f"--fleet: {exc}") from None
    if not 0 < args.rate_hz <= 30:
        raise UsageError(f"--rate-hz must be in (0, 30], got {args.rate_hz}")
    host, port = parse_listen(args.listen, args.allow_remote)
    security = zenoh_security.from_args(args, "gcs web")
    connect = args.connect or default_connect(security)
    check_endpoints([], connect, security)
    role = "" if security.insecure else (args.role or "")
    read_only = not security.insecure and role != "operator"
    try:
        session = open_zenoh("client", connect, (), 10.0, security=security)
    except LinkError as exc:
        print(f"gcs web: error: {exc}", file=sys.stderr)
        return 1
    view = StationView(args.fleet, read_only=read_only, role=role or "insecure")
    station = WebStation(session, view, host=host, port=port, rate_hz=args.rate_hz, role=role)
    try:
        asyncio.run(_main(station))
    except OSError as exc:  # the HTTP address is taken or not ours
        print(f"gcs web: error: cannot listen on {args.listen}: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()
    return 0


async def _main(station) -> None:
    from gcs.io.web import serve

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    await serve(station, stop)
