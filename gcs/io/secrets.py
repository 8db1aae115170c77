"""`gcs secrets init DIR`: everything a secured deployment needs, in one directory.

A CA (ECDSA P-256, 10 years) and per-role certificates signed by it (common name
= role; the router's also carries 127.0.0.1 / localhost and any --router-address
as subject alternative names), usrpwd passwords and the router's dictionary,
the router's json5 config with the access control (fleetbase.zenoh_security),
roles.json and the fleet's MAVLink 2 signing key. Files 0600, directory 0700.
The layout is documented in fleetbase.zenoh_security.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import secrets
from pathlib import Path

from fleetbase import zenoh_security as zs
from fleetbase.errors import UserError

VALID_DAYS = 3650


def _write(path: Path, data: bytes | str) -> None:
    """Create ``path`` with mode 0600 (never readable by others, not even for a moment)."""
    if isinstance(data, str):
        data = data.encode()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "fleet-gcs"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem_key(key) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _certificate(subject_cn: str, key, issuer_cn: str, issuer_key, *, ca: bool, sans=()):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID

    now = datetime.datetime.now(datetime.timezone.utc)
    b = (x509.CertificateBuilder().subject_name(_name(subject_cn)).issuer_name(_name(issuer_cn))
         .public_key(key.public_key()).serial_number(x509.random_serial_number())
         .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True))
    if ca:
        b = b.add_extension(x509.KeyUsage(True, False, False, False, False, True, True, False, False), critical=True)
    else:
        b = b.add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                            critical=False)
        names = [x509.DNSName(subject_cn)]
        for s in sans:
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(s)))
            except ValueError:
                names.append(x509.DNSName(s))
        b = b.add_extension(x509.SubjectAlternativeName(names), critical=False)
    return b.sign(issuer_key, hashes.SHA256())


def parse_sysids(spec: str, where: str) -> tuple[int, ...]:
    """``1-3,5`` -> (1, 2, 3, 5); UserError naming ``where``."""
    out: list[int] = []
    try:
        for part in spec.split(","):
            lo, sep, hi = part.strip().partition("-")
            ids = range(int(lo), int(hi) + 1) if sep else [int(lo)]
            out += [int(i) for i in ids]
        if not out or any(not 1 <= i <= 255 for i in out):
            raise ValueError
    except ValueError:
        raise UserError(f"{where}: {spec!r} is not a list of sysids 1..255 like 1-3,5") from None
    return tuple(dict.fromkeys(out))


def rover_hosts(rovers: str | None, hosts: list[str]) -> dict[str, tuple[int, ...]]:
    """Rover host roles: ``--rovers 1-3`` gives rover-1, rover-2, rover-3 (one sysid each);
    ``--rover-hosts sim=1-3`` one role ``sim`` for sysids 1..3 (repeatable)."""
    out: dict[str, tuple[int, ...]] = {}
    if rovers:
        out.update({f"rover-{s}": (s,) for s in parse_sysids(rovers, "--rovers")})
    for h in hosts:
        name, sep, spec = h.partition("=")
        if not sep or not zs.ROLE_RE.fullmatch(name) or name in zs.FIXED_ROLES:
            raise UserError(f"--rover-hosts {h!r}: expected NAME=SYSIDS (NAME a-z0-9_- not one of "
                            f"{', '.join(zs.FIXED_ROLES)}), e.g. sim=1-3")
        out[name] = parse_sysids(spec, f"--rover-hosts {h}")
    return out or {f"rover-{s}": (s,) for s in (1, 2, 3)}


def router_config(fleet, hosts: dict, directory: Path) -> str:
    """DIR/router.json5: what `gcs router --secrets DIR` (or zenohd -c) runs with."""
    d = directory.resolve()
    cfg = {
        "mode": "router",
        "listen": {"endpoints": ["tls/127.0.0.1:7447"]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "shared_memory": {"enabled": False},
            "link": {"tls": {"root_ca_certificate": str(d / zs.CA_CERT_FILE), "enable_mtls": True,
                             "listen_certificate": str(d / "router.crt"), "listen_private_key": str(d / "router.key"),
                             "connect_certificate": str(d / "router.crt"), "connect_private_key": str(d / "router.key")}},
            "auth": {"usrpwd": {"user": "router", "password": (d / "router.password").read_text().strip(),
                                "dictionary_file": str(d / zs.ROUTER_USERS_FILE)}},
        },
        "access_control": zs.access_control(fleet, hosts),
    }
    head = (f"// Zenoh router config for fleet {fleet!r}, written by `gcs secrets init`.\n"
            "// TLS with mutual authentication (every client shows a certificate of this fleet's CA),\n"
            "// user/password authentication, and access control: default deny, one subject per role\n"
            "// (certificate common name AND user name). Run it with `gcs router --secrets DIR` (the listen\n"
            "// endpoints then come from --listen) or `zenohd -c router.json5`.\n")
    return head + json.dumps(cfg, indent=2) + "\n"


def init_secrets(directory: Path, fleet: str | list[str], hosts: dict, *, force: bool = False,
                 router_addresses=()) -> list[str]:
    """Write the secrets directory; returns the roles. UserError if it exists and is not empty (without force).
    ``fleet``: one fleet name or several (bench: one Zenoh fleet per 250 rovers); ``hosts``: rover host
    name -> sysids of the first fleet, or {fleet: sysids}."""
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    from protocols import keys

    try:
        for f in [fleet] if isinstance(fleet, str) else fleet:
            keys.validate_fleet(f)
    except ValueError as exc:
        raise UserError(f"--fleet: {exc}") from None
    if directory.exists() and any(directory.iterdir()) and not force:
        raise UserError(f"{directory} exists and is not empty: refusing to overwrite secrets (use --force)")
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = "fleet-gcs CA " + (fleet if isinstance(fleet, str) else ",".join(fleet))[:40]
    ca = _certificate(ca_name, ca_key, ca_name, ca_key, ca=True)
    _write(directory / "ca.key", _pem_key(ca_key))
    _write(directory / zs.CA_CERT_FILE, ca.public_bytes(serialization.Encoding.PEM))
    roles = [*zs.FIXED_ROLES, *hosts]
    users = []
    for role in roles:
        key = ec.generate_private_key(ec.SECP256R1())
        sans = ("127.0.0.1", "localhost", "::1", *router_addresses) if role == "router" else ()
        cert = _certificate(role, key, ca_name, ca_key, ca=False, sans=sans)
        _write(directory / f"{role}.key", _pem_key(key))
        _write(directory / f"{role}.crt", cert.public_bytes(serialization.Encoding.PEM))
        password = secrets.token_urlsafe(24)
        _write(directory / f"{role}.password", password + "\n")
        users.append(f"{role}:{password}\n")
    _write(directory / zs.ROUTER_USERS_FILE, "".join(users))
    roles_json = {"fleet": fleet, "rover_hosts": {h: s if isinstance(s, dict) else list(s) for h, s in hosts.items()}}
    _write(directory / zs.ROLES_FILE, json.dumps(roles_json, indent=2) + "\n")
    _write(directory / zs.ROUTER_CONFIG_FILE, router_config(fleet, hosts, directory))
    _write(directory / zs.SIGNING_KEY_FILE, secrets.token_bytes(32).hex() + "\n")
    return roles
