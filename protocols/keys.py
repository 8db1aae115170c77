"""The Zenoh key space. Every key string of the project is built here.

    fleet/<fleet>/rover/<sysid>/mavlink/up     rover -> GCS: raw MAVLink 2 frames,
                                               one or more whole frames per sample
    fleet/<fleet>/rover/<sysid>/mavlink/down   GCS -> rover: same framing
    fleet/<fleet>/rover/<sysid>/alive          liveliness token: the rover is present
    fleet/<fleet>/host/<host>/mavlink/up       rover host -> GCS: one sample per host and tick carrying
                                               the frames of all its rovers (protocols.hostwire)
    fleet/<fleet>/host/<host>/mavlink/down     GCS -> rover host: one sample per GCS tick, the frames
                                               for all its rovers (protocols.hostwire)
    fleet/<fleet>/status                       fleet status, JSON, schema "fleet-status/1"
    fleet/<fleet>/map                          reserved for the map (payload defined
                                               by the mapping side)

``<fleet>`` and ``<host>`` are 1-64 characters of ``[A-Za-z0-9_-]`` (no ``/``, ``*``, ``$``,
``?``, ``#`` or spaces, so it can never widen a key expression); ``<sysid>`` is
a decimal MAVLink system id 1..255 without leading zeros. Samples on the
``mavlink`` keys always contain whole frames, so receivers use a datagram-mode
codec (``MavCodec(datagrams=True)``), one per key.

Fleet status payload (``fleet-status/1``), UTF-8 JSON object::

    {"schema": "fleet-status/1", "fleet": str, "time_s": float,
     "rovers": [{"sysid": int, ...}, ...], ...}

Producers may add fields; consumers must ignore fields they do not know and
reject a payload whose "schema" they do not know (``check_status_schema``).
``fleet-status/2`` (protocols.status_columns) is the same payload with the rovers column-wise,
what `gcs run` publishes for a big fleet; ``check_status_schema`` reads both into the form above.
A breaking change gets a new schema string ("fleet-status/2").
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any

from protocols.profile import SYSID_MAX, SYSID_MIN

ROOT = "fleet"
STATUS_SCHEMA = "fleet-status/1"

_FLEET_RE = re.compile(r"[A-Za-z0-9_-]{1,64}")
_SYSID_RE = re.compile(r"[1-9][0-9]{0,2}")


def validate_fleet(fleet: str) -> str:
    """Return ``fleet`` if it is a valid fleet name, else raise ValueError."""
    if not isinstance(fleet, str) or not _FLEET_RE.fullmatch(fleet):
        raise ValueError(f"invalid fleet name {fleet!r}: use 1-64 characters from A-Z a-z 0-9 _ -")
    return fleet


def validate_sysid(sysid: int) -> int:
    """Return ``sysid`` if it is a valid vehicle system id (1..255), else raise ValueError."""
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not SYSID_MIN <= sysid <= SYSID_MAX:
        raise ValueError(f"invalid sysid {sysid!r}: must be an integer in {SYSID_MIN}..{SYSID_MAX}")
    return sysid


def parse_sysid(text: str) -> int:
    """Parse a sysid from text (a key chunk, a CLI argument)."""
    if not isinstance(text, str) or not _SYSID_RE.fullmatch(text):
        raise ValueError(f"invalid sysid {text!r}: must be an integer in {SYSID_MIN}..{SYSID_MAX}")
    return validate_sysid(int(text))


def validate_host(host: str) -> str:
    """Return ``host`` if it is a valid rover-host name (the fleet rules), else raise ValueError."""
    if not isinstance(host, str) or not _FLEET_RE.fullmatch(host):
        raise ValueError(f"invalid host name {host!r}: use 1-64 characters from A-Z a-z 0-9 _ -")
    return host


def _rover(fleet: str, sysid: int) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/rover/{validate_sysid(sysid)}"


def mavlink_up(fleet: str, sysid: int) -> str:
    """Key on which rover ``sysid`` publishes its MAVLink frames."""
    return _rover(fleet, sysid) + "/mavlink/up"


def mavlink_down(fleet: str, sysid: int) -> str:
    """Key on which the GCS publishes MAVLink frames for rover ``sysid``."""
    return _rover(fleet, sysid) + "/mavlink/down"


def alive(fleet: str, sysid: int) -> str:
    """Liveliness token key of rover ``sysid``."""
    return _rover(fleet, sysid) + "/alive"


def host_up(fleet: str, host: str) -> str:
    """Key on which rover host ``host`` publishes the frames of all its rovers (protocols.hostwire)."""
    return f"{ROOT}/{validate_fleet(fleet)}/host/{validate_host(host)}/mavlink/up"


def host_down(fleet: str, host: str) -> str:
    """Key on which the GCS publishes the frames for all the rovers of host ``host``."""
    return f"{ROOT}/{validate_fleet(fleet)}/host/{validate_host(host)}/mavlink/down"


def status(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/status"


def gcs_all(fleet: str) -> str:
    """Everything a hot-standby ground-station pair says to each other (gcs.io.standby)."""
    return f"{ROOT}/{validate_fleet(fleet)}/gcs/**"


def gcs_active(fleet: str, epoch: int | None = None, instance: str | None = None) -> str:
    """The liveliness token of the active ground station: ``.../gcs/active/<epoch>/<instance>``;
    without arguments the wildcard the standby watches."""
    base = f"{ROOT}/{validate_fleet(fleet)}/gcs/active"
    return f"{base}/*/*" if epoch is None else f"{base}/{int(epoch)}/{instance}"


def gcs_member(fleet: str, instance: str | None = None) -> str:
    """A ground station's member token (active or standby); without ``instance`` the wildcard."""
    return f"{ROOT}/{validate_fleet(fleet)}/gcs/member/{instance or '*'}"


def gcs_state(fleet: str) -> str:
    """The active ground station's mission state (gcs.fleet.mission_state, JSON mission-state/1)."""
    return f"{ROOT}/{validate_fleet(fleet)}/gcs/state"


def map_key(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/map"


# Key expressions for subscribers (wildcards over rovers of one fleet).


def all_mavlink_up(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/rover/*/mavlink/up"


def all_mavlink_down(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/rover/*/mavlink/down"


def all_host_up(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/host/*/mavlink/up"


def all_host_down(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/host/*/mavlink/down"


def all_alive(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/rover/*/alive"


@dataclass(frozen=True)
class RoverKey:
    """A parsed rover key: which fleet, which rover, which channel."""

    fleet: str
    sysid: int
    channel: str  # "mavlink/up", "mavlink/down" or "alive"


_CHANNELS = ("mavlink/up", "mavlink/down", "alive")


def parse_rover_key(key: str) -> RoverKey:
    """Inverse of mavlink_up / mavlink_down / alive. Raises ValueError naming
    the key when it is not one of ours."""
    parts = str(key).split("/")
    if len(parts) < 5 or parts[0] != ROOT or parts[2] != "rover":
        raise ValueError(f"not a rover key: {key!r}")
    channel = "/".join(parts[4:])
    if channel not in _CHANNELS:
        raise ValueError(f"unknown rover channel {channel!r} in key {key!r}")
    try:
        return RoverKey(validate_fleet(parts[1]), parse_sysid(parts[3]), channel)
    except ValueError as exc:
        raise ValueError(f"bad rover key {key!r}: {exc}") from None


def encode_status(payload: dict[str, Any], compact: bool = False) -> bytes:
    """Serialise a fleet status dict; adds/overrides ``"schema"``. ``compact``: schema
    fleet-status/2, the rovers column-wise (protocols.status_columns; a big fleet's status)."""
    body = dict(payload)
    body["schema"] = STATUS_SCHEMA
    if compact:
        from protocols.status_columns import COMPACT_SCHEMA, rovers_to_columns

        body["schema"] = COMPACT_SCHEMA
        if not isinstance(body.get("rovers"), dict):  # already columns: gcs.fleet.status_columns
            body["rovers"] = rovers_to_columns(body.get("rovers", []))
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode("utf-8")


def check_status_schema(payload: bytes | str) -> dict[str, Any]:
    """Parse a fleet status payload; raise ValueError if it is not JSON or not schema
    ``fleet-status/1`` or ``fleet-status/2``. A fleet-status/2 payload comes back as
    fleet-status/1 reads it (``rovers`` a list of objects; ``schema`` says which it was)."""
    from protocols.status_columns import COMPACT_SCHEMA, columns_to_rovers

    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"fleet status is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ValueError("fleet status must be a JSON object")
    if obj.get("schema") == COMPACT_SCHEMA:
        obj["rovers"] = columns_to_rovers(obj.get("rovers"))
        return obj
    if obj.get("schema") != STATUS_SCHEMA:
        raise ValueError(f"unknown fleet status schema {obj.get('schema')!r}, expected {STATUS_SCHEMA!r} "
                         f"or {COMPACT_SCHEMA!r}")
    return obj


# Rover positions for map watchers (defined by the mapping side).
#
#   fleet/<fleet>/map/rovers   UTF-8 JSON, schema "fleet-rovers/1":
#     {"schema": "fleet-rovers/1", "time_s": float,
#      "rovers": [{"name": str, "x_m": float, "y_m": float, "heading_rad": float}, ...]}
#   x_m / y_m in the map's world frame (x east, y north, metres); heading CCW from +x.
#   Published with congestion control DROP, a few times per second; consumers ignore
#   unknown fields and reject an unknown schema.

MAP_ROVERS_SCHEMA = "fleet-rovers/1"


def map_rovers_key(fleet: str) -> str:
    return f"{ROOT}/{validate_fleet(fleet)}/map/rovers"


def encode_map_rovers(time_s: float, rovers: list[dict[str, Any]]) -> bytes:
    return json.dumps({"schema": MAP_ROVERS_SCHEMA, "time_s": float(time_s), "rovers": rovers},
                      separators=(",", ":")).encode("utf-8")


def decode_map_rovers(payload: bytes) -> dict[str, Any]:
    try:
        d = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"map rovers payload is not JSON: {e}") from None
    if not isinstance(d, dict) or d.get("schema") != MAP_ROVERS_SCHEMA or not isinstance(d.get("rovers"), list):
        raise ValueError(f"map rovers payload: unknown schema {d.get('schema') if isinstance(d, dict) else d!r}")
    for r in d["rovers"]:
        if not isinstance(r, dict) or not all(isinstance(r.get(k), (int, float)) for k in ("x_m", "y_m")):
            raise ValueError("map rovers payload: each rover needs numeric x_m, y_m")
    return d
