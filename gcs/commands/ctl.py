"""`gcs ctl`: send one operator command to a running `gcs run` (Zenoh queryable ``fleet/<fleet>/cmd``,
request / reply contract in protocols/command.py) and print its reply.

    gcs ctl pause                          every rover HOLD (stays armed); the mission clock stops
    gcs ctl resume                         back into the formation; the clock runs again
    gcs ctl abort                          every rover HOLD, then disarm; the mission ends
    gcs ctl start [--scenario arc | --path '{"kind": "line", "heading_deg": 90}'] [--duration-s 300]
                                           a formation mission (a service: [mission] kind = "none")
    gcs ctl slots right=-400,-300 left=-400,300    followers' slots (dx forward, dy left; world units)
    gcs ctl speed 6                        the formation speed v_d (world units/s)
    gcs ctl gains paper50                  a bundled gains name, or a gains file the service can read
    gcs ctl readmit 3 --fleet sim          re-arm a rover that waits for the operator (rebooted, disarmed, ...)
    gcs ctl hold left                      put one rover in HOLD (stays armed); by sysid or role name
    gcs ctl release left                   back into the formation (arm, GUIDED; rejoins at the capped speed)
    gcs ctl leader-loss promote            the leader-loss policy: hold | promote

Prints the reply's reason; exit code 0 when accepted, 1 when refused or when no reply came
within ``--timeout-s`` (is `gcs run` running, with a [zenoh] section, on this fleet? a role
other than operator gets no reply: the router's ACL drops its query). A plain Zenoh client with
the project's session policy, secure by default (client of tls/127.0.0.1:7447 with the operator
role's credentials from --secrets DIR). The query carries ``role=<role> user=<login>`` as its
attachment, which `gcs run` writes to its audit log; it is what the client says, not a proof:
the router's ACL (by certificate / user name) is what enforces the role.
"""

from __future__ import annotations

import argparse
import sys

from fleetbase import zenoh_security

from gcs.commands.zenoh_client import add_session_arguments, default_connect
ROVER_COMMANDS = ("readmit", "hold", "release")
PLAIN_COMMANDS = ("pause", "resume", "abort", "start")


def register(sub):
    p = sub.add_parser("ctl", help="send an operator command to a running `gcs run` (pause, resume, abort, start, "
                       "slots, speed, gains, readmit, hold, release, leader-loss)", description=__doc__.split("`: ", 1)[1],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cmd", choices=(*PLAIN_COMMANDS, "slots", "speed", "gains", *ROVER_COMMANDS, "leader-loss"),
                   help="the command")
    p.add_argument("arg", nargs="*", help="ROVER (sysid or role name) for readmit / hold / release; POLICY (hold | "
                   "promote) for leader-loss; ROLE=DX,DY ... for slots; V_D for speed; NAME or FILE for gains")
    p.add_argument("--scenario", help="start: the path of this scenario (bundled name or file on the service)")
    p.add_argument("--path", dest="path_json", metavar="JSON", help="start: the path, a scenario [path] table as JSON")
    p.add_argument("--duration-s", type=float, help="start: the mission's duration (fleet-clock seconds)")
    add_session_arguments(p)
    p.add_argument("--timeout-s", type=float, default=5.0, help="wait this long for the reply (default 5)")
    zenoh_security.add_arguments(p, default_role="operator")
    p.set_defaults(func=run_command)


def _one_arg(args) -> str:
    from gcs.cli import UsageError

    if len(args.arg) != 1:
        raise UsageError(f"gcs ctl {args.cmd}: give exactly one argument, got {len(args.arg)}")
    return args.arg[0]


def _slots(items) -> dict:
    from gcs.cli import UsageError

    out = {}
    for item in items:
        role, _, xy = item.partition("=")
        try:
            dx, dy = (float(c) for c in xy.split(","))
        except ValueError:
            raise UsageError(f"gcs ctl slots: {item!r} is not ROLE=DX,DY") from None
        out[role] = (dx, dy)
    if not out:
        raise UsageError("gcs ctl slots: give at least one ROLE=DX,DY")
    return out


def request_of(args):
    import json

    from gcs.cli import UsageError
    from protocols.command import Request

    if args.cmd != "start" and (args.scenario, args.path_json, args.duration_s) != (None, None, None):
        raise UsageError(f"gcs ctl {args.cmd}: --scenario, --path and --duration-s are for start only")
    if args.cmd in PLAIN_COMMANDS:
        if args.arg:
            raise UsageError(f"gcs ctl {args.cmd}: takes no argument (got {' '.join(args.arg)})")
        if args.cmd != "start":
            return Request(args.cmd)
        try:
            path = None if args.path_json is None else json.loads(args.path_json)
        except ValueError as exc:
            raise UsageError(f"gcs ctl start --path: not JSON: {exc}") from None
        return Request("start", path=path, scenario=args.scenario, duration_s=args.duration_s)
    if args.cmd == "slots":
        return Request("slots", slots=_slots(args.arg))
    arg = _one_arg(args)
    if args.cmd == "speed":
        try:
            return Request("speed", v_d=float(arg))
        except ValueError:
            raise UsageError(f"gcs ctl speed: {arg!r} is not a number") from None
    if args.cmd == "gains":
        return Request("gains", gains=arg)
    if args.cmd == "leader-loss":
        return Request(args.cmd, policy=arg)
    return Request(args.cmd, rover=int(arg) if arg.isdigit() else arg)


def credential(args) -> str:
    """The attachment `gcs run` audits: who this client says it is (the ACL enforces the role)."""
    import getpass

    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "unknown"
    return f"role={'insecure' if args.insecure else args.role} user={user}"


def open_session(args):
    """The one place `gcs ctl` opens its Zenoh session (the project's session policy)."""
    from fleetbase.zenoh_session import check_endpoints, open_zenoh

    security = zenoh_security.from_args(args, "gcs ctl")
    connect = args.connect or default_connect(security, args.mode == "client")
    check_endpoints(args.listen, connect, security)  # a UserError (exit 2), not "could not open"
    return open_zenoh(args.mode, connect, args.listen, min(args.timeout_s, 10.0), security=security)


def send(session, fleet: str, req, timeout_s: float, attachment: str | None = None):
    """The reply (protocols.command.Reply) to ``req``, or None if none came in time."""
    from protocols.command import CommandError, command_key, decode_reply, encode_request

    for reply in session.get(command_key(fleet), payload=encode_request(req), timeout=timeout_s,
                             attachment=attachment):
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
        reply = send(session, args.fleet, req, args.timeout_s, credential(args))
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
