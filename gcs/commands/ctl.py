"""`gcs ctl`: send one operator command to a running `gcs run` (Zenoh queryable ``fleet/<fleet>/cmd``,
request / reply contract in protocols/command.py) and print its reply.

    gcs ctl readmit 3 --fleet sim          re-arm a rover that waits for the operator (rebooted, disarmed, ...)
    gcs ctl hold left                      put one rover in HOLD (stays armed); by sysid or role name
    gcs ctl release left                   back into the formation (arm, GUIDED; rejoins at the capped speed)
    gcs ctl leader-loss promote            the leader-loss policy: hold | promote

Prints the reply's reason; exit code 0 when accepted, 1 when refused or when no reply came
within ``--timeout-s`` (is `gcs run` running, with a [zenoh] section, on this fleet?). A plain
Zenoh client with the project's session policy, secure by default (client of tls/127.0.0.1:7447
with the operator role's credentials from --secrets DIR; only the operator role may send commands).
"""

from __future__ import annotations

import argparse
import sys

from fleetbase import zenoh_security

DEFAULT_CONNECT = "tls/127.0.0.1:7447"
ROVER_COMMANDS = ("readmit", "hold", "release")


def register(sub):
    p = sub.add_parser("ctl", help="send an operator command to a running `gcs run` (readmit, hold, release, "
                       "leader-loss)", description=__doc__.split("`: ", 1)[1],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cmd", choices=(*ROVER_COMMANDS, "leader-loss"), help="the command")
    p.add_argument("arg", help="ROVER (sysid or role name) for readmit / hold / release; POLICY (hold | promote) "
                   "for leader-loss")
    p.add_argument("--fleet", default="sim", help="fleet name (the config's fleet.name; default sim)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to (repeat; default {DEFAULT_CONNECT})")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    p.add_argument("--mode", choices=("client", "peer"), default="client",
                   help="Zenoh session mode (default client: through a router)")
    p.add_argument("--timeout-s", type=float, default=5.0, help="wait this long for the reply (default 5)")
    zenoh_security.add_arguments(p, default_role="operator")
    p.set_defaults(func=run_command)


def request_of(args):
    from protocols.command import Request

    if args.cmd == "leader-loss":
        return Request(args.cmd, policy=args.arg)
    return Request(args.cmd, rover=int(args.arg) if args.arg.isdigit() else args.arg)


def open_session(args):
    """The one place `gcs ctl` opens its Zenoh session (the project's session policy)."""
    from fleetbase.zenoh_session import check_endpoints, open_zenoh

    security = zenoh_security.from_args(args, "gcs ctl")
    connect = args.connect or ([DEFAULT_CONNECT.replace("tls/", f"{security.scheme}/")] if args.mode == "client" else [])
    check_endpoints(args.listen, connect, security)  # a UserError (exit 2), not "could not open"
    return open_zenoh(args.mode, connect, args.listen, min(args.timeout_s, 10.0), security=security)


def send(session, fleet: str, req, timeout_s: float):
    """The reply (protocols.command.Reply) to ``req``, or None if none came in time."""
    from protocols.command import CommandError, command_key, decode_reply, encode_request

    for reply in session.get(command_key(fleet), payload=encode_request(req), timeout=timeout_s):
        ok = getattr(reply, "ok", None)
        if ok is None:
            continue
        try:
            return decode_reply(ok.payload.to_bytes())
        except CommandError:
            continue
    return None


def run_command(args) -> int:
    from fleetbase.links import LinkError
    from gcs.cli import UsageError
    from protocols import keys

    if not args.timeout_s > 0:
        raise UsageError(f"--timeout-s must be > 0, got {args.timeout_s}")
    try:
        keys.validate_fleet(args.fleet)
    except ValueError as exc:
        raise UsageError(f"--fleet: {exc}") from None
    req = request_of(args)
    try:
        session = open_session(args)
    except LinkError as exc:
        print(f"gcs ctl: error: {exc}", file=sys.stderr)
        return 1
    try:
        reply = send(session, args.fleet, req, args.timeout_s)
    finally:
        session.close()
    if reply is None:
        print(f"gcs ctl: no reply from fleet {args.fleet!r} within {args.timeout_s:g} s (is `gcs run` running with "
              f"a [zenoh] section?)", file=sys.stderr)
        return 1
    if not reply.ok:
        print(f"gcs ctl: refused: {reply.reason}", file=sys.stderr)
        return 1
    print(reply.reason)
    return 0
