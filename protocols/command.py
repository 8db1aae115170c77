"""The operator's command contract: a versioned JSON request and reply on a Zenoh queryable.

Key: ``fleet/<fleet>/cmd`` (:func:`command_key`); `gcs run` declares the queryable, `gcs ctl`
(or any Zenoh client, e.g. `gcs web`) sends one ``get`` whose payload is the request and reads one reply.

Request, UTF-8 JSON object (version 1)::

    {"v": 1, "cmd": "readmit", "rover": 3}          rover: sysid (int) or role name (str)
    {"v": 1, "cmd": "hold", "rover": "left"}
    {"v": 1, "cmd": "release", "rover": 2}
    {"v": 1, "cmd": "leader-loss", "policy": "promote"}    policy: "hold" | "promote"
    {"v": 1, "cmd": "pause"}      every rover HOLD (stays armed); the mission clock stops
    {"v": 1, "cmd": "resume"}     every rover the pause held back into the formation; the clock runs again
    {"v": 1, "cmd": "abort"}      every rover HOLD, then disarm; the mission ends
    {"v": 1, "cmd": "start"}                                     the scenario's path, in formation
    {"v": 1, "cmd": "start", "scenario": "arc"}                  the path of a scenario (bundled name or file)
    {"v": 1, "cmd": "start", "path": {"kind": "line", "start": [0, 0], "heading_deg": 90}, "duration_s": 300}
    {"v": 1, "cmd": "start", "path": {"kind": "arc", "center": [0, 0], "radius": 800, "start_angle_deg": -90}}
    {"v": 1, "cmd": "slots", "slots": {"right": [-400, -300], "left": [-400, 300]}}   followers' (dx, dy)
    {"v": 1, "cmd": "speed", "v_d": 6.0}          formation speed, world units/s
    {"v": 1, "cmd": "gains", "gains": "paper50"}  a bundled gains name, or a gains file the service can read

``start``: optional ``kind`` ("formation", the default; "explore" is refused for now),
``path`` (a scenario ``[path]`` table: kind line / arc, optional ``ref_lead``) or ``scenario``
(not both), ``duration_s`` (fleet-clock seconds, > 0; default the config's). Refused while a
mission runs. ``slots``: offsets in the leader's frame (dx forward, dy left; world units, like
the scenario's ``offset``), by follower role name; refused when a slot's speed on the path's
curvature (rigid formation: v_d * hypot(k dx, 1 - k dy)) exceeds the vehicle's max speed.
``speed``: refused outside (min_speed, max_speed] of the vehicle, at or above the rejoin speed
cap, or when a slot becomes infeasible. ``gains``: refused with the gains loader's error.

Reply, UTF-8 JSON object::

    {"v": 1, "ok": true,  "cmd": "readmit", "reason": "rover 3 (left): WAITING_OPERATOR -> REQUEST_STREAMS"}
    {"v": 1, "ok": false, "cmd": "readmit", "reason": "rover 3 (left) is LOST"}

``ok`` says accepted or refused, ``reason`` always says why in one line. A request this version
cannot read (not JSON, wrong ``v``, unknown ``cmd``, missing or mistyped field) is refused with
the reason; unknown extra fields are refused too, so a typo never passes silently. A later
version adds commands under a new ``v`` (a server answers a newer ``v`` with a refusal naming
the versions it speaks).

Credential: the sender's Zenoh attachment (UTF-8 text; `gcs ctl` sends ``role=<role> user=<user>``),
"unknown" without one. It is client-declared: it is recorded in the audit log, it enforces
nothing. What enforces the role is the router's ACL (fleetbase.zenoh_security): only the
operator role may query ``fleet/<fleet>/cmd``; a watcher's query never reaches `gcs run`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from protocols.keys import ROOT, validate_fleet

VERSION = 1
#: command -> its fields: name -> (type, required)
COMMANDS: dict[str, dict[str, tuple[str, bool]]] = {
    "readmit": {"rover": ("rover", True)},
    "hold": {"rover": ("rover", True)},
    "release": {"rover": ("rover", True)},
    "leader-loss": {"policy": ("str", True)},
    "pause": {},
    "resume": {},
    "abort": {},
    "start": {"kind": ("str", False), "path": ("object", False), "scenario": ("str", False),
              "duration_s": ("number", False)},
    "slots": {"slots": ("slots", True)},
    "speed": {"v_d": ("number", True)},
    "gains": {"gains": ("str", True)},
}
LEADER_LOSS_POLICIES = ("hold", "promote")
MISSION_KINDS = ("formation", "explore")


class CommandError(ValueError):
    """A request that cannot be read; the message is the refusal's reason."""


def command_key(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/cmd"


@dataclass(frozen=True)
class Request:
    cmd: str
    rover: int | str | None = None   # sysid or role name (rover commands)
    policy: str | None = None        # leader-loss
    kind: str | None = None          # start
    path: dict | None = None         # start
    scenario: str | None = None      # start
    duration_s: float | None = None  # start
    slots: dict | None = None        # slots: role -> (dx, dy)
    v_d: float | None = None         # speed
    gains: str | None = None         # gains

    def to_dict(self) -> dict:
        d: dict = {"v": VERSION, "cmd": self.cmd}
        for name in COMMANDS.get(self.cmd, {}):
            value = getattr(self, name)
            if value is not None:
                d[name] = {k: list(v) for k, v in value.items()} if name == "slots" else value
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


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _field(cmd: str, name: str, kind: str, value):
    """``value`` checked against ``kind``; CommandError naming the command and field if it is not one."""
    if kind == "rover":
        if isinstance(value, bool) or not isinstance(value, (int, str)) or value == "":
            raise CommandError(f"{cmd}: 'rover' must be a sysid (integer) or a role name (string), got {value!r}")
        return value
    if kind == "str":
        if not isinstance(value, str) or value == "":
            raise CommandError(f"{cmd}: {name!r} must be a non-empty string, got {value!r}")
        return value
    if kind == "number":
        if not _number(value):
            raise CommandError(f"{cmd}: {name!r} must be a finite number, got {value!r}")
        return float(value)
    if kind == "object":
        if not isinstance(value, dict):
            raise CommandError(f"{cmd}: {name!r} must be a JSON object, got {value!r}")
        return value
    # slots: {role: [dx, dy]}
    if not isinstance(value, dict) or not value:
        raise CommandError(f"{cmd}: 'slots' must be a non-empty object role -> [dx, dy], got {value!r}")
    out = {}
    for role, xy in value.items():
        if not (isinstance(xy, list) and len(xy) == 2 and all(_number(c) for c in xy)):
            raise CommandError(f"{cmd}: slot of {role!r} must be [dx, dy] (two finite numbers), got {xy!r}")
        out[role] = (float(xy[0]), float(xy[1]))
    return out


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
    spec = COMMANDS[cmd]
    extra = sorted(set(d) - {"v", "cmd", *spec})
    if extra:
        raise CommandError(f"{cmd}: unknown field(s) {extra}")
    fields = {}
    for name, (kind, required) in spec.items():
        if name not in d:
            if required:
                raise CommandError(f"{cmd}: missing field {name!r}")
            continue
        fields[name] = _field(cmd, name, kind, d[name])
    if cmd == "start" and "path" in fields and "scenario" in fields:
        raise CommandError("start: give 'path' or 'scenario', not both")
    return Request(cmd, **fields)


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
