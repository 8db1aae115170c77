"""The Zenoh session policy every process of the project uses (GCS, bridge,
router, map publisher, simulated rovers, CLI clients), and the one way to open
a session with it:

* multicast scouting off, shared memory off, explicit endpoints only;
* a process listens only on the endpoints it is given (a peer's default
  ``tcp/[::]:0`` listener is switched off), never on a wildcard address
  (``0.0.0.0``, ``[::]``, no host) unless its config allows it explicitly, and
  then it says so loudly in its log;
* secure unless told otherwise (``fleetbase.zenoh_security``): ``tls/``
  endpoints only, the fleet CA, the role's certificate (mTLS) and usrpwd
  credentials; the router also gets the usrpwd dictionary and the access
  control of DIR/router.json5. ``ZenohSecurity.plain()`` is the explicit
  insecure choice (plain tcp, no auth).

It lived in protocols/ until the transport layer had a home: it is not a wire
contract (the key expressions and payloads, protocols.keys and
protocols.mapwire, are) but how a process joins the network, and it imports the
zenoh package, which the bottom layer protocols/ keeps out of.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import dataclass

from fleetbase.links import LinkError
from fleetbase.zenoh_security import ROUTER_CONFIG_FILE, ROUTER_USERS_FILE, SecurityError, ZenohSecurity

log = logging.getLogger("fleetbase.zenoh_session")

WILDCARD_HOSTS = ("", "0.0.0.0", "[::]", "::", "*", "[::0]", "[0:0:0:0:0:0:0:0]")


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """(protocol, host) of ``PROTO/HOST:PORT[#params]`` (IPv6 hosts keep their brackets)."""
    proto, _, rest = str(endpoint).partition("/")
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    if addr.startswith("["):
        host = addr[: addr.find("]") + 1] if "]" in addr else addr
    else:
        host = addr.rpartition(":")[0] if ":" in addr else addr
    return proto, host


def check_endpoints(listen, connect, security: ZenohSecurity) -> None:
    """SecurityError for a wildcard listen without permission, or a non-TLS endpoint on a
    secure session; a loud warning for an allowed wildcard listen."""
    for ep in listen:
        proto, host = endpoint_host(ep)
        if host in WILDCARD_HOSTS:
            if not security.allow_wildcard_listen:
                raise SecurityError(f"refusing to listen on {ep!r}: a wildcard address opens this process to every "
                                    "network; name one interface address (e.g. tls/192.168.1.10:7447), or allow it "
                                    "explicitly (allow_wildcard_listen)")
            log.warning("LISTENING ON A WILDCARD ADDRESS %s (every interface), as the config allows", ep)
    if not security.insecure:
        for ep in (*listen, *connect):
            if endpoint_host(ep)[0] != "tls":
                raise SecurityError(f"endpoint {ep!r} is not TLS: a secure session uses tls/HOST:PORT endpoints "
                                    "(or pass --insecure for a throwaway local test)")


def _insert(c, key: str, value) -> None:
    c.insert_json5(key, json.dumps(value))


def _apply_security(c, mode: str, security: ZenohSecurity) -> None:
    tls = "transport/link/tls/"
    _insert(c, tls + "root_ca_certificate", str(security.ca_cert))
    _insert(c, tls + "connect_certificate", str(security.cert))
    _insert(c, tls + "connect_private_key", str(security.key))
    _insert(c, tls + "enable_mtls", True)  # a client presents its certificate only with this on
    _insert(c, "transport/auth/usrpwd/user", security.user)
    _insert(c, "transport/auth/usrpwd/password", security.password)
    if mode == "router":
        _insert(c, tls + "listen_certificate", str(security.cert))
        _insert(c, tls + "listen_private_key", str(security.key))
        _insert(c, "transport/auth/usrpwd/dictionary_file", str(security.secrets_dir / ROUTER_USERS_FILE))


@dataclass(frozen=True)
class LinkTuning:
    """How fast a session notices a dead link and dials again (zenoh's ``transport/link/tx/lease``,
    ``keep_alive`` = keep-alives per lease, ``connect/retry``). zenoh's defaults (10 s lease, retry up
    to 4 s apart) suit one host; a multi-site router mesh uses :data:`MESH_TUNING`."""

    lease_ms: int = 1500
    keep_alive: int = 6
    retry_init_ms: int = 250
    retry_max_ms: int = 1000

    def apply(self, c) -> None:
        _insert(c, "transport/link/tx/lease", int(self.lease_ms))
        _insert(c, "transport/link/tx/keep_alive", int(self.keep_alive))
        _insert(c, "connect/retry", {"period_init_ms": int(self.retry_init_ms), "period_max_ms": int(self.retry_max_ms),
                                     "period_increase_factor": 2.0})


#: a cut router-to-router link noticed within 1.5 s (keep-alive every 250 ms), redialled every <= 1 s
MESH_TUNING = LinkTuning()


def zenoh_config(mode: str, connect=(), listen=(), security: ZenohSecurity | None = None,
                 tuning: LinkTuning | None = None):
    """zenoh.Config in ``mode`` ("peer", "client", "router") with the project's policy.
    ``security`` None is the plain (insecure) policy: the process entry points decide
    (``fleetbase.zenoh_security.session_security``), secure by default. ``tuning``: lease,
    keep-alive and redial periods (None: zenoh's defaults)."""
    import zenoh

    security = security or ZenohSecurity.plain()
    check_endpoints(listen, connect, security)
    if mode == "router" and not security.insecure:
        path = security.secrets_dir / ROUTER_CONFIG_FILE
        try:
            c = zenoh.Config.from_file(str(path))
        except (zenoh.ZError, OSError) as exc:
            raise SecurityError(f"cannot load the router config {path}: {exc}") from None
    else:
        c = zenoh.Config()
    _insert(c, "mode", mode)
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    _insert(c, "connect/endpoints", list(connect))
    _insert(c, "listen/endpoints", list(listen))  # also when empty: a peer would listen on tcp/[::]:0
    if not security.insecure:
        _apply_security(c, mode, security)
    if tuning is not None:
        tuning.apply(c)
    return c


def open_zenoh(mode: str, connect=(), listen=(), open_timeout_s: float = 10.0, stop: threading.Event | None = None,
               security: ZenohSecurity | None = None, tuning: LinkTuning | None = None):
    """Open a session with the project's policy; in client mode keep retrying
    until a router answers, ``open_timeout_s`` passes (LinkError) or ``stop`` is set."""
    import zenoh

    config = zenoh_config(mode, connect, listen, security, tuning)
    deadline = time.monotonic() + open_timeout_s
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                raise LinkError(f"could not open a Zenoh session (mode {mode}, connect={list(connect)}, "
                                f"listen={list(listen)}): {exc}") from None
            time.sleep(0.2)
            config = zenoh_config(mode, connect, listen, security, tuning)  # zenoh.open consumes its config
