"""The command-line side of a plain Zenoh client command (`gcs status`, `gcs ctl`, `gcs web`): the
shared flags and the default router endpoint (tls/, or tcp/ with --insecure)."""

from __future__ import annotations

DEFAULT_CONNECT = "tls/127.0.0.1:7447"  #: tcp/ with --insecure


def add_session_arguments(p) -> None:
    """--fleet, --connect, --listen and --mode, as every client command names them."""
    p.add_argument("--fleet", default="sim", help="fleet name (the config's fleet.name; default sim)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to (repeat; default {DEFAULT_CONNECT})")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="Zenoh endpoint to listen on")
    p.add_argument("--mode", choices=("client", "peer"), default="client",
                   help="Zenoh session mode (default client: through a router)")


def default_connect(security, client: bool = True) -> list[str]:
    """The endpoints to connect to when none is given: the local router, in ``security``'s scheme."""
    return [DEFAULT_CONNECT.replace("tls/", f"{security.scheme}/")] if client else []
