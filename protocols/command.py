"""The operator's command contract: a versioned JSON request and reply on a Zenoh queryable.

Key: ``fleet/<fleet>/cmd`` (:func:`command_key`); `gcs run` declares the queryable, `gcs ctl`
(or any Zenoh client) sends one ``get`` whose payload is the request and reads one reply.

Request, UTF-8 JSON object (version 1)::

    {"v": 1, "cmd": "readmit", "rover": 3}          rover: sysid (int) or role name (str)
    {"v": 1, "cmd": "hold", "rover": "left"}
    {"v": 1, "cmd": "release", "rover": 2}
    {"v": 1, "cmd": "leader-loss", "policy": "promote"}    policy: "hold" | "promote"

Reply, UTF-8 JSON object::

    {"v": 1, "ok": true,  "cmd": "readmit", "reason": "rover 3 (left): WAITING_OPERATOR -> REQUEST_STREAMS"}
    {"v": 1, "ok": false, "cmd": "readmit", "reason": "rover 3 (left) is LOST"}

``ok`` says accepted or refused, ``reason`` always says why in one line. A request this version
cannot read (not JSON, wrong ``v``, unknown ``cmd``, missing or mistyped field) is refused with
the reason; unknown extra fields are refused too, so a typo never passes silently. A later
version adds commands under a new ``v`` (a server answers a newer ``v`` with a refusal naming
the versions it speaks). The credential of the sender is taken from the query's Zenoh
attachment (UTF-8 text), "unknown" without one; it is recorded in the audit log, not here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from protocols.keys import ROOT, validate_fleet

VERSION = 1
#: command -> its required field (besides "v" and "cmd")
COMMANDS: dict[str, str] = {"readmit": "rover", "hold": "rover", "release": "rover", "leader-loss": "policy"}
LEADER_LOSS_POLICIES = ("hold", "promote")


class CommandError(ValueError):
    """A request that cannot be read; the message is the refusal's reason."""


def command_key(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/cmd"


@dataclass(frozen=True)
class Request:
    cmd: str
    rover: int | str | None = None   # sysid or role name (rover commands)
    policy: str | None = None        # leader-loss

    def to_dict(self) -> dict:
        d: dict = {"v": VERSION, "cmd": self.cmd}
        field = COMMANDS.get(self.cmd)
        if field is not None:
            d[field] = getattr(self, field)
        return d


@dataclass(frozen=True)
class Reply:
    ok: bool
    reason: str
    cmd: str | None = None

    def to_dict(self) -> dict:
        return {"v": VERSION, "ok": self.ok, "cmd": self.cmd, "reason": self.reason}


def encode_request(req: Request) -> bytes:
    return json.dumps(req.to_dict()).encode()


def decode_request(payload: bytes | str) -> Request:
    """The request in ``payload``; CommandError (the reason to refuse it) if it is not one."""
    try:
        d = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise CommandError(f"not a JSON command: {exc}") from None
    if not isinstance(d, dict):
        raise CommandError("a command is a JSON object")
    if d.get("v") != VERSION:
        raise CommandError(f"command version {d.get('v')!r} not spoken here (versions: {VERSION})")
    cmd = d.get("cmd")
    if cmd not in COMMANDS:
        raise CommandError(f"unknown command {cmd!r} (commands: {', '.join(COMMANDS)})")
    field = COMMANDS[cmd]
    extra = sorted(set(d) - {"v", "cmd", field})
    if extra:
        raise CommandError(f"{cmd}: unknown field(s) {extra}")
    if field not in d:
        raise CommandError(f"{cmd}: missing field {field!r}")
    value = d[field]
    if field == "rover":
        if isinstance(value, bool) or not isinstance(value, (int, str)) or value == "":
            raise CommandError(f"{cmd}: 'rover' must be a sysid (integer) or a role name (string), got {value!r}")
        return Request(cmd, rover=value)
    if not isinstance(value, str):
        raise CommandError(f"{cmd}: 'policy' must be a string, got {value!r}")
    return Request(cmd, policy=value)


def encode_reply(reply: Reply) -> bytes:
    return json.dumps(reply.to_dict()).encode()


def decode_reply(payload: bytes | str) -> Reply:
    try:
        d = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise CommandError(f"not a JSON reply: {exc}") from None
    if not isinstance(d, dict) or d.get("v") != VERSION or not isinstance(d.get("ok"), bool):
        raise CommandError(f"not a version {VERSION} reply: {str(d)[:200]}")
    return Reply(d["ok"], str(d.get("reason", "")), d.get("cmd"))
