"""`gcs bridge`: put a MAVLink vehicle (UDP/TCP/serial) onto the Zenoh key space."""

from __future__ import annotations

import signal
import sys
import threading

from fleetbase import zenoh_security


def register(sub):
    p = sub.add_parser("bridge", help="put a MAVLink vehicle reached over UDP/TCP/serial onto the Zenoh key space")
    p.add_argument("--mavlink", required=True, metavar="URL",
                   help="udpin:0.0.0.0:14550, udp://HOST:PORT, tcp://HOST:PORT or serial:///dev/ttyUSB0?baud=57600")
    p.add_argument("--fleet", required=True)
    p.add_argument("--sysid", required=True, type=int, help="the vehicle's MAVLink system id (SYSID_THISMAV)")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="the router (default tls/127.0.0.1:7447; tcp/ with --insecure)")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="peer mode only; never a wildcard address unless --allow-wildcard-listen")
    p.add_argument("--zenoh-mode", choices=("peer", "client"), default="client")
    p.add_argument("--zenoh-open-timeout-s", type=float, default=10.0)
    zenoh_security.add_arguments(p)
    p.set_defaults(func=run_command)


def run_command(args) -> int:
    from gcs.cli import UsageError
    from gcs.io.bridge import BridgeConfig, run_bridge
    from fleetbase.links import LinkError
    from fleetbase.urls import UrlError, ZenohUrl, parse_url
    from protocols import keys

    try:
        url = parse_url(args.mavlink)
        if isinstance(url, ZenohUrl):
            raise UrlError(f"--mavlink {args.mavlink!r}: the bridge needs a MAVLink transport, not zenoh://")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    security = zenoh_security.from_args(args, "gcs bridge")
    zenoh_security.check_rover_host(security, args.fleet, [args.sysid])
    connect = tuple(args.zenoh_connect)
    if args.zenoh_mode == "client" and not connect:
        connect = (f"{security.scheme}/127.0.0.1:7447",)
    try:
        cfg = BridgeConfig(url, keys.validate_fleet(args.fleet), keys.validate_sysid(args.sysid), args.zenoh_mode,
                           connect, tuple(args.zenoh_listen), args.zenoh_open_timeout_s, security)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        run_bridge(cfg, stop)
    except LinkError as exc:
        print(f"gcs bridge: error: {exc}", file=sys.stderr)
        return 1
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0
