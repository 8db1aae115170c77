"""`gcs signing setup`: put a MAVLink 2 signing key on a real vehicle."""

from __future__ import annotations

import argparse
import sys

HELP = """\
Sends SETUP_SIGNING (MAVLink message 256) with the key of --key-file to the vehicle
--sysid on --url, then waits until the vehicle's HEARTBEAT arrives signed with
that key (exit 0), or gives up after --timeout-s (exit 1).

The key travels in clear inside SETUP_SIGNING. Send it only over a link you trust:
a USB cable, a wire to the vehicle's first serial port, ArduPilot SITL's first TCP
port (tcp://127.0.0.1:5760), never a radio or a shared network. ArduPilot accepts
SETUP_SIGNING on a link the operator trusts and then signs on every port and
requires signed frames on all of them except its first, USB-like port (SERIAL0),
which still accepts unsigned frames: keep that port physically private.

Then give the same key file to the ground station, in the fleet config:
    [signing]
    key_file = "secrets/mavlink-signing.key"
"""


def register(sub):
    p = sub.add_parser("signing", help="MAVLink 2 signing keys: `gcs signing setup` puts one on a vehicle")
    s = p.add_subparsers(dest="signing_command", required=True)
    q = s.add_parser("setup", help="send a vehicle its signing key (SETUP_SIGNING) over a link you trust",
                     description=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    q.add_argument("--url", required=True, metavar="URL",
                   help="a trusted link to the vehicle: tcp://HOST:PORT, serial:///dev/ttyACM0?baud=115200, "
                        "udp://HOST:PORT or udpin://HOST:PORT")
    q.add_argument("--sysid", required=True, type=int, help="the vehicle's MAVLink system id (SYSID_THISMAV)")
    q.add_argument("--key-file", required=True, help="the key: 64 hex digits on one line (`gcs secrets init DIR` "
                   "writes DIR/mavlink-signing.key)")
    q.add_argument("--timeout-s", type=float, default=15.0, help="give up after this many seconds (default 15)")
    q.set_defaults(func=run_command)


def run_command(args) -> int:
    from fleetbase.links import LinkError
    from fleetbase.signing_key import load_key_file
    from fleetbase.urls import UrlError, ZenohUrl, parse_url
    from gcs.cli import UsageError
    from gcs.io.signing_setup import setup_signing
    from protocols import keys

    key = load_key_file(args.key_file, "--key-file")
    try:
        url = parse_url(args.url)
        sysid = keys.validate_sysid(args.sysid)
    except (UrlError, ValueError) as exc:
        raise UsageError(f"--url/--sysid: {exc}") from None
    if isinstance(url, ZenohUrl):
        raise UsageError(f"--url {args.url!r}: the key travels in clear; use a direct link you trust, not zenoh://")
    if not args.timeout_s > 0:
        raise UsageError(f"--timeout-s must be > 0, got {args.timeout_s}")
    try:
        result = setup_signing(url, sysid, key, timeout_s=args.timeout_s)
    except LinkError as exc:
        print(f"gcs signing: error: {exc}", file=sys.stderr)
        return 1
    print(result.message, file=sys.stdout if result.ok else sys.stderr)
    return 0 if result.ok else 1
