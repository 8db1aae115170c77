"""MAVLink signing key files: 32 bytes as 64 hex digits on one line, mode 0600.

``gcs secrets init DIR`` writes ``DIR/mavlink-signing.key``; ``gcs demo`` writes a
throwaway one in its output folder; the fleet config's ``[signing] key_file``,
``python -m sim.rover --signing-key-file`` and ``gcs signing setup --key-file``
read one. A missing, unreadable or malformed file is a UserError naming the file
(one line, exit code 2).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from fleetbase.errors import UserError
from protocols.codec.signing import check_key, key_to_hex, parse_key_hex

DEFAULT_NAME = "mavlink-signing.key"


class SigningKeyError(UserError, ValueError):
    """A signing key file that cannot be used; the message names the file."""


def load_key_file(path: str | Path, what: str = "signing key file") -> bytes:
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise SigningKeyError(f"{what} {path}: no such file (create one with `gcs secrets init DIR`)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"{what} {path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if len(text.strip().splitlines()) > 1:
        raise SigningKeyError(f"{what} {path}: expected one line of 64 hex digits")
    try:
        return check_key(parse_key_hex(text))
    except ValueError as exc:
        raise SigningKeyError(f"{what} {path}: {exc}") from None


def write_key_file(path: str | Path, key: bytes | None = None) -> bytes:
    """Write ``key`` (default: 32 random bytes) to ``path`` with mode 0600; returns the key."""
    key = check_key(secrets.token_bytes(32) if key is None else key)
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(key_to_hex(key) + "\n")
    os.chmod(path, 0o600)
    return key
