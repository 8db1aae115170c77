"""Who a process is on the Zenoh network, and what the router lets each role do.

A secrets directory (made by ``gcs secrets init DIR``) holds, for every role, a
certificate signed by the fleet's CA, its private key and a password::

    DIR/ca.crt                      the fleet CA (ca.key: keep it offline once the fleet is set up)
    DIR/<role>.crt, <role>.key      the role's TLS certificate (common name = role) and key
    DIR/<role>.password             one line: the role's usrpwd password (user name = role)
    DIR/router-users.txt            the router's usrpwd dictionary (user:password per line)
    DIR/router.json5                the router's config: TLS, mTLS, usrpwd, access control
    DIR/roles.json                  fleet name and the sysids each rover host serves
    DIR/mavlink-signing.key         the fleet's MAVLink 2 signing key (64 hex chars)

Roles: ``router``; ``gcs`` (the ground station); ``operator`` (commands the
fleet through the GCS's queryable, reads everything); ``watcher`` (reads status,
map and telemetry, nothing else); and one role per rover host (a sim process
or a bridge) that may speak only for the sysids it hosts.

:func:`session_security` turns (secrets dir, role) or an explicit insecure
choice into a :class:`ZenohSecurity`, the part of the session policy that
``fleetbase.zenoh_session.zenoh_config`` applies. No I/O here but reading the
secrets directory's small files.
"""

from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass
from pathlib import Path

from fleetbase.errors import UserError
from protocols import keys

log = logging.getLogger("fleetbase.zenoh_security")

FIXED_ROLES = ("router", "gcs", "operator", "watcher")
ROLE_RE = re.compile(r"[a-z][a-z0-9_-]{0,31}")
SIGNING_KEY_FILE = "mavlink-signing.key"
ROLES_FILE = "roles.json"
ROUTER_CONFIG_FILE = "router.json5"
ROUTER_USERS_FILE = "router-users.txt"
CA_CERT_FILE = "ca.crt"
HOW_TO_CREATE = "create them with `gcs secrets init DIR` (or pass --insecure for a throwaway local test)"


class SecurityError(UserError):
    """Missing or unusable credentials, or a wildcard listen without permission (exit code 2)."""


@dataclass(frozen=True)
class ZenohSecurity:
    """The security part of a session's config. ``insecure``: plain tcp, no auth
    (only behind an explicit flag). Otherwise TLS with the fleet CA, this role's
    certificate (mTLS) and usrpwd credentials; the router also gets the ACL."""

    insecure: bool
    role: str = ""
    ca_cert: Path | None = None
    cert: Path | None = None
    key: Path | None = None
    user: str = ""
    password: str = ""
    secrets_dir: Path | None = None
    allow_wildcard_listen: bool = False

    @classmethod
    def plain(cls, allow_wildcard_listen: bool = False) -> "ZenohSecurity":
        return cls(insecure=True, allow_wildcard_listen=allow_wildcard_listen)

    @property
    def scheme(self) -> str:
        """The link protocol of this policy's endpoints."""
        return "tcp" if self.insecure else "tls"


def _read_one_line(path: Path, what: str) -> str:
    try:
        text = path.read_text().strip()
    except OSError as exc:
        raise SecurityError(f"cannot read the {what} {path}: {exc.strerror}; {HOW_TO_CREATE}") from None
    if not text or "\n" in text:
        raise SecurityError(f"{path}: the {what} must be one non-empty line")
    return text


def load_role(secrets_dir: str | Path, role: str) -> ZenohSecurity:
    """The credentials of ``role`` in ``secrets_dir``; SecurityError naming the missing file."""
    d = Path(secrets_dir)
    if not d.is_dir():
        raise SecurityError(f"secrets directory {d} does not exist; {HOW_TO_CREATE}")
    if not ROLE_RE.fullmatch(role or ""):
        raise SecurityError(f"invalid role {role!r}: use 1-32 characters a-z 0-9 _ - starting with a letter")
    files = {"CA certificate": d / CA_CERT_FILE, "certificate": d / f"{role}.crt", "private key": d / f"{role}.key"}
    for what, path in files.items():
        if not path.is_file():
            known = ", ".join(sorted(p.stem for p in d.glob("*.crt") if p.name != CA_CERT_FILE)) or "none"
            raise SecurityError(f"no {what} for role {role!r} in {d} ({path.name} missing; roles there: {known}); "
                                f"{HOW_TO_CREATE}")
    password = _read_one_line(d / f"{role}.password", f"password of role {role!r}")
    return ZenohSecurity(False, role, files["CA certificate"].resolve(), files["certificate"].resolve(),
                         files["private key"].resolve(), role, password, d.resolve())


_warned: set[str] = set()


def session_security(secrets_dir, role: str | None, insecure: bool, *, who: str, where: str = "",
                     allow_wildcard_listen: bool = False) -> ZenohSecurity:
    """The policy of a process from its flags/config: ``insecure`` (loud warning), or the
    credentials of ``role`` in ``secrets_dir``. Neither: SecurityError saying what is missing."""
    if insecure:
        if secrets_dir:
            raise SecurityError(f"--insecure contradicts --secrets {secrets_dir}")
        if who not in _warned:  # once per process, however many sessions it opens
            _warned.add(who)
            log.warning("INSECURE: %s runs Zenoh WITHOUT TLS, authentication or access control; anyone who reaches "
                        "its endpoints can command the fleet. Use only for a throwaway local test.", who)
        return ZenohSecurity.plain(allow_wildcard_listen)
    if not secrets_dir:
        raise SecurityError("no Zenoh credentials: pass --secrets DIR --role ROLE (or [security] secrets_dir "
                            f"and role in the fleet config){where}; {HOW_TO_CREATE}")
    if not role:
        raise SecurityError(f"--secrets {secrets_dir} needs --role (gcs, operator, watcher or a rover host)")
    sec = load_role(secrets_dir, role)
    return ZenohSecurity(**{**sec.__dict__, "allow_wildcard_listen": allow_wildcard_listen})


def read_roles(secrets_dir: str | Path) -> dict:
    """DIR/roles.json: ``{"fleet": str, "rover_hosts": {name: [sysid, ...]}}``."""
    path = Path(secrets_dir) / ROLES_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise SecurityError(f"cannot read {path}: {exc}; {HOW_TO_CREATE}") from None


def check_rover_host(security: ZenohSecurity, fleet: str, sysids, host: str | None = None) -> None:
    """SecurityError when the rover-host role of ``security`` does not serve every sysid of ``sysids``
    in ``fleet`` (per DIR/roles.json), or when rover host ``host`` (``--host``) is not the role's own
    name: the router would drop their frames without a word."""
    if security.insecure or security.secrets_dir is None:
        return
    if host is not None and host != security.role:
        raise SecurityError(f"--host {host!r} with role {security.role!r}: the router lets a rover host put only "
                            f"on its own host key (fleet/{fleet}/host/{security.role}/...); use --host {security.role}")
    roles = read_roles(security.secrets_dir)
    hosts = roles.get("rover_hosts", {})
    if security.role not in hosts:
        raise SecurityError(f"role {security.role!r} is not a rover host in {security.secrets_dir / ROLES_FILE} "
                            f"(rover hosts: {', '.join(hosts) or 'none'})")
    served = hosts[security.role]
    first = roles.get("fleet")
    first = first if isinstance(first, str) else (first or [None])[0]
    mine = set(served.get(fleet, ()) if isinstance(served, dict) else (served if fleet == first else ()))
    missing = sorted(set(sysids) - mine)
    if missing:
        raise SecurityError(f"role {security.role!r} serves sysids {sorted(mine) or 'none'} of fleet {fleet!r}, "
                            f"not {missing} ({security.secrets_dir / ROLES_FILE}); use that host's role or "
                            "`gcs secrets init --rover-hosts NAME=SYSIDS`")


# ---------------------------------------------------------------------------------------------
# The router's access control (zenoh ``access_control``): default deny, one subject per role
# matched by BOTH its certificate common name (mTLS) and its usrpwd user name (peer routers: the
# common name only, see access_control).

_DECLS_EGRESS = ["declare_subscriber", "declare_queryable", "liveliness_token", "declare_liveliness_subscriber"]
#: what one router of a multi-site mesh exchanges with another (every message type on the fleet's
#: keys): router peers are trusted as a whole (the router credential: mTLS + usrpwd), each one
#: applies the role rules to the clients connected to it
ROUTER_PEER_MESSAGES = ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
                        "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


def _rule(rid: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs}


def cmd_key(fleet: str) -> str:
    """The GCS's command queryable (declared by the command side of the GCS)."""
    return f"{keys.ROOT}/{keys.validate_fleet(fleet)}/cmd"


def _role_rules(fleet: str, role: str, sysids: tuple[int, ...]) -> list[dict]:
    up, down, alive = keys.all_mavlink_up(fleet), keys.all_mavlink_down(fleet), keys.all_alive(fleet)
    hup, hdown = keys.all_host_up(fleet), keys.all_host_down(fleet)  # rover hosts (protocols.hostwire)
    status, map_, cmd = keys.status(fleet), keys.map_key(fleet), cmd_key(fleet)
    everything = f"{keys.ROOT}/{fleet}/**"
    reads = [up, hup, status, map_, keys.map_rovers_key(fleet)]
    r = lambda flow, msgs, kes: _rule(f"{role}-{fleet}-{flow}-{msgs[0]}", flow, msgs, kes)  # noqa: E731
    if role == "router":  # a peer router of the mesh: it enforces this ACL on its own clients
        return [_rule(f"router-{fleet}-{flow}", flow, ROUTER_PEER_MESSAGES, [everything])
                for flow in ("ingress", "egress")]
    if role == "gcs":  # gcs_all: a hot-standby pair's tokens and mission state (gcs.io.standby)
        pair = keys.gcs_all(fleet)
        return [r("ingress", ["put"], [down, hdown, status, map_, keys.map_rovers_key(fleet), pair]),
                r("ingress", ["declare_subscriber"], [up, hup, pair]),
                r("ingress", ["declare_liveliness_subscriber", "liveliness_query"], [alive, pair]),
                r("ingress", ["liveliness_token"], [pair]),
                r("ingress", ["declare_queryable", "reply"], [cmd, map_]),
                r("egress", ["put"], [up, hup, pair]), r("egress", ["query"], [cmd, map_]),
                r("egress", _DECLS_EGRESS + ["reply"], [everything])]
    if role == "operator":
        return [r("ingress", ["declare_subscriber"], [everything]), r("ingress", ["query"], [cmd, map_]),
                r("ingress", ["declare_liveliness_subscriber", "liveliness_query"], [alive]),
                r("egress", ["put", "reply"] + _DECLS_EGRESS, [everything])]
    if role == "watcher":
        return [r("ingress", ["declare_subscriber"], reads), r("ingress", ["query"], [map_, status]),
                r("ingress", ["declare_liveliness_subscriber", "liveliness_query"], [alive]),
                r("egress", ["put", "reply"], reads), r("egress", _DECLS_EGRESS, [everything])]
    own_up = [keys.mavlink_up(fleet, s) for s in sysids]
    own_down = [keys.mavlink_down(fleet, s) for s in sysids]
    # a rover host declares ONE wildcard subscriber on the fleet's down keys (zenoh_fleet's
    # FIFO); the router forwards it only the puts of its own down keys (egress rule). In the
    # rover-host form (protocols.hostwire) it puts only on its own host up key (host = role) and
    # receives only its own host down key.
    host_up, host_down = keys.host_up(fleet, role), keys.host_down(fleet, role)
    return [r("ingress", ["put"], [*own_up, host_up]),
            r("ingress", ["liveliness_token"], [keys.alive(fleet, s) for s in sysids]),
            r("ingress", ["declare_subscriber"], [down, *own_down, host_down]),
            r("egress", ["put"], [*own_down, host_down]), r("egress", _DECLS_EGRESS, [everything])]


def access_control(fleets: str | list[str], rover_hosts: dict) -> dict:
    """The router's ``access_control`` table for ``fleets`` (one name or several): default deny;
    roles router (a peer router of a multi-site mesh), gcs, operator, watcher on every fleet, and
    every rover host of ``rover_hosts``: name -> its sysids (of the first fleet) or {fleet: sysids}."""
    fleets = [fleets] if isinstance(fleets, str) else list(fleets)
    for f in fleets:
        keys.validate_fleet(f)
    roles = {"router": {f: () for f in fleets}, "gcs": {f: () for f in fleets}, "operator": {f: () for f in fleets},
             "watcher": {f: () for f in fleets},
             **{h: (dict(s) if isinstance(s, dict) else {fleets[0]: tuple(s)}) for h, s in rover_hosts.items()}}
    rules, subjects, policies = [], [], []
    for role, per_fleet in roles.items():
        mine = [rule for f, sysids in per_fleet.items() for rule in _role_rules(f, role, tuple(sysids))]
        rules += mine
        subject = {"id": f"subject-{role}", "cert_common_names": [role], "usernames": [role]}
        if role == "router":  # a router's link to a peer it connected to carries no user name (usrpwd
            del subject["usernames"]  # authenticates the connecting side only): the CA-signed certificate
        subjects.append(subject)
        policies.append({"id": f"policy-{role}", "rules": [x["id"] for x in mine], "subjects": [f"subject-{role}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


# ---------------------------------------------------------------------------------------------
# The command-line face of the policy, the same in every process.


def add_arguments(p, default_role: str | None = None) -> None:
    """--secrets DIR, --role ROLE, --insecure and --allow-wildcard-listen on parser ``p``."""
    g = p.add_argument_group("Zenoh security (secure by default: TLS, mTLS, user/password, router ACL)")
    g.add_argument("--secrets", metavar="DIR", help="the secrets directory made by `gcs secrets init DIR`")
    g.add_argument("--role", default=default_role,
                   help="whose credentials to use from DIR" + (f" (default {default_role})" if default_role else ""))
    g.add_argument("--insecure", action="store_true",
                   help="plain tcp, no authentication, no access control: a throwaway local test only")
    g.add_argument("--allow-wildcard-listen", action="store_true",
                   help="allow listening on 0.0.0.0 / [::] (every interface); logged loudly")


def from_args(a, who: str) -> ZenohSecurity:
    """The policy for the parsed flags of :func:`add_arguments`."""
    return session_security(a.secrets, a.role, a.insecure, who=who,
                            allow_wildcard_listen=getattr(a, "allow_wildcard_listen", False))
