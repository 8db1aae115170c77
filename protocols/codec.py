"""Sans-I/O MAVLink codec: bytes in, events out; values in, bytes out.

One :class:`MavCodec` per link (per byte stream) and per source identity. It
wraps the generated ``MAVLink`` class of the project dialect
(``protocols/mavlink/fleet_v20.py``, a superset of common.xml) with no file:
nothing here touches a socket, the clock or the environment, and ``mavutil``
is never imported (it sets ``MAVLINK_DIALECT`` in ``os.environ``).

``feed(data)`` returns a list of frozen event dataclasses (see ``EVENT_TYPES``)
and never raises on peer input: everything the peer got wrong is dropped and
counted in :attr:`MavCodec.counters`:

=================  ============================================================
counter            what was dropped
=================  ============================================================
``bad_crc``        a candidate frame whose checksum did not match
``bad_frame``      a frame that failed otherwise (bad incompat flags, signature,
                   payload that does not unpack)
``garbage_bytes``  bytes skipped while looking for a frame start (a count of
                   bytes, not of frames)
``truncated``      a frame cut off at the end of a datagram (datagram mode only;
                   on a byte stream a cut frame shows up as ``bad_crc``)
``unknown_id``     a frame whose message id is not in the dialect (its CRC
                   cannot be checked, so its bytes are consumed as a frame)
``other_target``   a frame addressed (``target_system`` != 0) to a system this
                   codec does not accept
``invalid_value``  a frame whose values are not usable: NaN/inf or out-of-range
                   setpoints, latitudes outside +-90 deg, ...
``ignored``        a valid frame of a type outside the profile (counted per
                   type in :attr:`MavCodec.ignored_types`)
``invalid_beams``  single OBSTACLE_DISTANCE readings (not frames) that are
                   impossible (below min_distance, above max_distance + 1 and
                   not UINT16_MAX); they are decoded as NaN (unknown), the rest
                   of the frame is kept. Not part of ``dropped``.
=================  ============================================================

After a bad CRC the parser rescans the rejected bytes from the second byte on,
so a stray 0xFD in line noise does not swallow the good frames behind it.

Encoder helpers return the bytes of one MAVLink 2 frame with this codec's
system/component id and its own sequence counter. They raise ``ValueError``
when *we* ask for something that cannot be sent (NaN setpoint, out-of-range
ids): that is a bug on our side, not peer junk.

Not thread-safe: feed and encode from one thread (hand bytes over with a queue).
"""

from __future__ import annotations

import math
import struct
from collections import Counter, namedtuple
from collections.abc import Callable, Collection, Sequence
from dataclasses import asdict, dataclass
from typing import Union

import numpy as np

from protocols import profile as P
from protocols.mavlink import fleet_v20 as _d

__all__ = [
    "MavCodec",
    "CodecCounters",
    "Heartbeat",
    "GlobalPosition",
    "LocalPosition",
    "Attitude",
    "SysStatus",
    "StatusText",
    "CommandLong",
    "CommandAck",
    "SetMode",
    "PositionTargetLocalNed",
    "MineDetectorScan",
    "ObstacleDistance",
    "OBSTACLE_DISTANCE_LEN",
    "OBSTACLE_DISTANCE_UNKNOWN_CM",
    "Event",
    "EVENT_TYPES",
]


# --------------------------------------------------------------------------- events


@dataclass(frozen=True, slots=True)
class Heartbeat:
    sysid: int
    compid: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & P.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def is_rover(self) -> bool:
        return self.mav_type == P.MAV_TYPE_GROUND_ROVER


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT in SI units. ``heading_rad`` is NED yaw (clockwise
    from north) in [0, 2 pi), or None when the sender does not know it."""

    sysid: int
    compid: int
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    heading_rad: float | None


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """LOCAL_POSITION_NED: metres from the vehicle's own EKF origin."""

    sysid: int
    compid: int
    time_boot_ms: int
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


@dataclass(frozen=True, slots=True)
class Attitude:
    """ATTITUDE: yaw is NED (clockwise from north), rates in body frame."""

    sysid: int
    compid: int
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float


@dataclass(frozen=True, slots=True)
class SysStatus:
    sysid: int
    compid: int
    voltage_v: float | None
    battery_remaining_pct: int | None
    load_pct: float
    drop_rate_comm_pct: float
    errors_comm: int


@dataclass(frozen=True, slots=True)
class StatusText:
    sysid: int
    compid: int
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class CommandLong:
    sysid: int
    compid: int
    target_system: int
    target_component: int
    command: int
    confirmation: int
    params: tuple[float, float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class CommandAck:
    sysid: int
    compid: int
    command: int
    result: int  # a MavResult value; kept int so unknown results survive
    target_system: int
    target_component: int


@dataclass(frozen=True, slots=True)
class SetMode:
    sysid: int
    compid: int
    target_system: int
    base_mode: int
    custom_mode: int


@dataclass(frozen=True, slots=True)
class PositionTargetLocalNed:
    """SET_POSITION_TARGET_LOCAL_NED as received (already checked: every field
    the type_mask uses is finite and within the profile's sanity bounds).

    For our speed/turn-rate setpoint (frame BODY_NED, type_mask 0x5C7) use
    :attr:`forward_m_s` and :attr:`yaw_rate_rad_s` (NED: positive = clockwise
    seen from above, i.e. a right turn). ``time_boot_ms`` carries the GCS
    compute-time stamp (see ``profile.TIME_BOOT_MS_MODULUS``)."""

    sysid: int
    compid: int
    target_system: int
    target_component: int
    time_boot_ms: int
    coordinate_frame: int
    type_mask: int
    x_m: float
    y_m: float
    z_m: float
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    yaw_rad: float
    yaw_rate_rad_s: float

    @property
    def uses_velocity(self) -> bool:
        return not (self.type_mask & P.TYPEMASK_VEL_IGNORE)

    @property
    def uses_yaw_rate(self) -> bool:
        return not (self.type_mask & P.TYPEMASK_YAW_RATE_IGNORE)

    @property
    def acceleration_ignored(self) -> bool:
        # ArduPilot: acc_ignore = type_mask & ACC_IGNORE (any of the three bits).
        return bool(self.type_mask & P.TYPEMASK_ACC_IGNORE)

    @property
    def is_speed_turn_rate(self) -> bool:
        """True for what ArduPilot Rover treats as a speed + turn-rate target."""
        return (
            self.coordinate_frame in P.SETPOINT_ACCEPTED_FRAMES
            and self.acceleration_ignored
            and bool(self.type_mask & P.TYPEMASK_POS_IGNORE)
            and self.uses_velocity
            and bool(self.type_mask & P.TYPEMASK_YAW_IGNORE)
            and self.uses_yaw_rate
        )

    @property
    def forward_m_s(self) -> float:
        """Speed as ArduPilot computes it: |(vx, vy)| with the sign of vx."""
        speed = math.hypot(self.vx_m_s, self.vy_m_s)
        return -speed if self.vx_m_s < 0 else speed


@dataclass(frozen=True, slots=True)
class MineDetectorScan:
    """MINE_DETECTOR_SCAN (fleet.xml, id 43500). Mine position in the rover
    body frame (forward, right); NaN when ``detected`` is False."""

    sysid: int
    compid: int
    time_boot_ms: int
    detector_radius_m: float
    detected: bool
    forward_m: float
    right_m: float


#: Length of OBSTACLE_DISTANCE.distances and its "unknown / not used" value.
OBSTACLE_DISTANCE_LEN = 72
OBSTACLE_DISTANCE_UNKNOWN_CM = 65535


@dataclass(frozen=True, slots=True, eq=False)
class ObstacleDistance:
    """OBSTACLE_DISTANCE (330), decoded the way ArduPilot's AP_Proximity_MAV reads it.

    ``ranges_m`` (n,) float64, read-only: metres; ``nan`` = unknown / not used
    (UINT16_MAX, or an impossible reading, counted in ``invalid_beams``);
    ``inf`` = no obstacle within ``max_distance_m`` (the wire's max_distance + 1).
    ``n = min(round(360 / |increment|), 72)``: the slots ArduPilot reads.

    ``beam_angles_rad`` (n,) float64, read-only: each slot's direction in the
    sensor's ``frame``, in the **world convention: counter-clockwise positive,
    0 = forward**, wrapped to (-pi, pi]. The wire's angles are clockwise
    positive (slot j at ``angle_offset + j * increment`` degrees, as ArduPilot
    computes ``mid_angle``), so ``beam_angles_rad[j] = -radians(angle_offset_deg
    + j * increment_deg)``. For ``frame`` MAV_FRAME_BODY_FRD (12) that is the
    body frame of :mod:`sim.sensors` and ``OccupancyMap.update_fan``: a world
    bearing is ``theta + beam_angles_rad[j]``. ``increment_deg`` is the one
    used (increment_f when non-zero, else the uint8 increment)."""

    sysid: int
    compid: int
    time_usec: int
    sensor_type: int
    frame: int
    min_distance_m: float
    max_distance_m: float
    increment_deg: float
    angle_offset_deg: float
    ranges_m: np.ndarray
    beam_angles_rad: np.ndarray

    @property
    def is_body_frame(self) -> bool:
        return self.frame == _d.MAV_FRAME_BODY_FRD

    @property
    def known(self) -> np.ndarray:
        """(n,) bool: slots that carry a reading (a return or 'nothing in range')."""
        return ~np.isnan(self.ranges_m)


Event = Union[
    Heartbeat,
    GlobalPosition,
    LocalPosition,
    Attitude,
    SysStatus,
    StatusText,
    CommandLong,
    CommandAck,
    SetMode,
    PositionTargetLocalNed,
    MineDetectorScan,
    ObstacleDistance,
]
EVENT_TYPES = Event.__args__  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True)
class CodecCounters:
    """A snapshot of what a codec decoded and dropped (see module doc)."""

    frames: int = 0
    events: int = 0
    bad_crc: int = 0
    bad_frame: int = 0
    garbage_bytes: int = 0
    truncated: int = 0
    unknown_id: int = 0
    other_target: int = 0
    invalid_value: int = 0
    ignored: int = 0
    invalid_beams: int = 0

    @property
    def dropped(self) -> int:
        """Frames dropped for any reason other than 'valid but not in profile'."""
        return self.bad_crc + self.bad_frame + self.truncated + self.unknown_id + self.other_target + self.invalid_value

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


_COUNTER_NAMES: tuple[str, ...] = tuple(CodecCounters.__dataclass_fields__)


class _Invalid(Exception):
    """A decoded frame whose values are unusable (internal: counted, dropped)."""


def _finite(*values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise _Invalid


# ----------------------------------------------------------------- message -> event


def _heartbeat(m, s, c):
    return Heartbeat(s, c, m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status)


def _global_position(m, s, c):
    if not (-900_000_000 <= m.lat <= 900_000_000 and -1_800_000_000 <= m.lon <= 1_800_000_000):
        raise _Invalid
    heading = None if m.hdg == 65535 or m.hdg > 36000 else math.radians(m.hdg / 100.0) % (2 * math.pi)
    return GlobalPosition(
        s, c, m.time_boot_ms, m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0, m.relative_alt / 1000.0,
        m.vx / 100.0, m.vy / 100.0, m.vz / 100.0, heading,
    )


def _local_position(m, s, c):
    _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz)
    return LocalPosition(s, c, m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz)


def _attitude(m, s, c):
    _finite(m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
    return Attitude(s, c, m.time_boot_ms, m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)


def _sys_status(m, s, c):
    voltage = None if m.voltage_battery == 65535 else m.voltage_battery / 1000.0
    remaining = None if m.battery_remaining < 0 else int(m.battery_remaining)
    return SysStatus(s, c, voltage, remaining, m.load / 10.0, m.drop_rate_comm / 100.0, m.errors_comm)


def _statustext(m, s, c):
    text = m.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", errors="replace")
    return StatusText(s, c, m.severity, text.rstrip("\x00"))


def _command_long(m, s, c):
    params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
    return CommandLong(s, c, m.target_system, m.target_component, m.command, m.confirmation, params)


def _command_ack(m, s, c):
    return CommandAck(s, c, m.command, m.result, m.target_system, m.target_component)


def _set_mode(m, s, c):
    return SetMode(s, c, m.target_system, m.base_mode, m.custom_mode)


def _position_target(m, s, c):
    mask = m.type_mask
    # A group of fields is used only when none of its ignore bits is set
    # (ArduPilot tests ``type_mask & GROUP`` for non-zero).
    if not mask & P.TYPEMASK_POS_IGNORE:
        _finite(m.x, m.y, m.z)
    if not mask & P.TYPEMASK_VEL_IGNORE:
        _finite(m.vx, m.vy, m.vz)
        if math.hypot(m.vx, m.vy) > P.SETPOINT_MAX_SPEED_M_S or abs(m.vz) > P.SETPOINT_MAX_SPEED_M_S:
            raise _Invalid
    if not mask & P.TYPEMASK_ACC_IGNORE:
        _finite(m.afx, m.afy, m.afz)
    if not mask & P.TYPEMASK_YAW_IGNORE:
        _finite(m.yaw)
    if not mask & P.TYPEMASK_YAW_RATE_IGNORE:
        _finite(m.yaw_rate)
        if abs(m.yaw_rate) > P.SETPOINT_MAX_YAW_RATE_RAD_S:
            raise _Invalid
    return PositionTargetLocalNed(
        s, c, m.target_system, m.target_component, m.time_boot_ms, m.coordinate_frame, mask,
        m.x, m.y, m.z, m.vx, m.vy, m.vz, m.yaw, m.yaw_rate,
    )


def _mine_scan(m, s, c):
    if m.detected not in (0, 1):
        raise _Invalid
    _finite(m.detector_radius_m)
    if m.detector_radius_m < 0:
        raise _Invalid
    if m.detected:
        _finite(m.forward_m, m.right_m)
    return MineDetectorScan(s, c, m.time_boot_ms, m.detector_radius_m, bool(m.detected), m.forward_m, m.right_m)


def _obstacle_distance(m, s, c, counter: Counter):
    inc = m.increment_f if m.increment_f != 0 else float(m.increment)
    _finite(inc, m.angle_offset)
    # ArduPilot drops a frame with no increment; |increment| > 360 has no meaning;
    # max_distance 65534/65535 leaves no room for "max + 1 = nothing".
    if inc == 0 or abs(inc) > 360.0 or abs(m.angle_offset) > 360.0:
        raise _Invalid
    if m.max_distance == 0 or m.max_distance >= OBSTACLE_DISTANCE_UNKNOWN_CM - 1 or m.min_distance > m.max_distance:
        raise _Invalid
    n = min(int(360.0 / abs(inc) + 0.5), OBSTACLE_DISTANCE_LEN)
    cm = np.asarray(m.distances[:n], dtype=np.int64)
    unknown = cm == OBSTACLE_DISTANCE_UNKNOWN_CM
    nothing = cm == m.max_distance + 1
    bad = ~unknown & ~nothing & ((cm < m.min_distance) | (cm > m.max_distance))
    if bad.any():
        counter["invalid_beams"] += int(bad.sum())
    r = cm * 0.01
    r[nothing] = np.inf
    r[unknown | bad] = np.nan
    cw = math.radians(m.angle_offset) + np.arange(n) * math.radians(inc)
    ang = -cw
    ang = np.mod(ang + np.pi, 2 * np.pi) - np.pi
    ang[ang <= -np.pi] += 2 * np.pi
    r.flags.writeable = False
    ang.flags.writeable = False
    return ObstacleDistance(
        s, c, m.time_usec, m.sensor_type, m.frame, m.min_distance * 0.01, m.max_distance * 0.01, float(inc),
        float(m.angle_offset), r, ang,
    )


#: Explicit dispatch table: message id -> converter. Every other valid message
#: of the dialect is counted as ``ignored``.
_DECODERS: dict[int, Callable] = {
    _d.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    _d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    _d.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    _d.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    _d.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    _d.MAVLINK_MSG_ID_STATUSTEXT: _statustext,
    _d.MAVLINK_MSG_ID_COMMAND_LONG: _command_long,
    _d.MAVLINK_MSG_ID_COMMAND_ACK: _command_ack,
    _d.MAVLINK_MSG_ID_SET_MODE: _set_mode,
    _d.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _position_target,
    _d.MAVLINK_MSG_ID_MINE_DETECTOR_SCAN: _mine_scan,
    _d.MAVLINK_MSG_ID_OBSTACLE_DISTANCE: _obstacle_distance,
}
#: Decoders that also count per-item problems (take the codec's counter).
_COUNTING_DECODERS = frozenset({_d.MAVLINK_MSG_ID_OBSTACLE_DISTANCE})


class _FastMsg:
    """Mixin for the fast path's light message objects (namedtuples with the
    dialect's field names in wire order): what ``_deliver`` asks of a message."""

    __slots__ = ()
    _type = ""

    def get_type(self) -> str:
        return self._type


def _fast_spec(msgtype):
    nt = namedtuple(msgtype.msgname.title().replace("_", ""), msgtype.ordered_fieldnames)
    cls = type(nt.__name__, (nt, _FastMsg), {"__slots__": (), "_type": msgtype.msgname})
    return cls, msgtype.unpacker.size, bytes((msgtype.crc_extra,))


#: The fast path: message id -> (light message class, payload size, crc_extra)
#: for the frames that make up nearly all traffic at fleet scale (per rover
#: and tick: GLOBAL_POSITION_INT up, the setpoint down; HEARTBEAT at 1 Hz).
#: pymavlink's ``parse_char`` costs ~20 us per frame in pure Python; struct +
#: pymavlink's own CRC ~3 us. Only plain MAVLink 2 frames (incompat_flags 0:
#: no signing) of messages without arrays or strings; everything else, and any
#: frame whose CRC fails, goes through pymavlink unchanged. Same events, same
#: counters (tests/test_protocols_codec_fast.py checks it against pymavlink).
_FAST_TYPES = (_d.MAVLink_heartbeat_message, _d.MAVLink_global_position_int_message,
               _d.MAVLink_set_position_target_local_ned_message)
_FAST: dict[int, tuple] = {t.id: _fast_spec(t) for t in _FAST_TYPES}
_UNPACK: dict[int, Callable] = {t.id: t.unpacker.unpack for t in _FAST_TYPES}
assert all(sum(t.lengths) == len(t.lengths) for t in _FAST_TYPES)  # no arrays: wire tuple = fields


_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bit)
_CRC = struct.Struct("<H")


def _declared_order(msgtype, wire_values):
    """Wire-order values -> the generated constructor's (declared) order."""
    by_name = dict(zip(msgtype.ordered_fieldnames, wire_values))
    return [by_name[f] for f in msgtype.fieldnames]


def _crc16(buf: bytes) -> int:
    """CRC-16/MCRF4XX of ``buf`` (header + payload + crc_extra), pymavlink's own."""
    return _d.x25crc(buf).crc


def _check_id(name: str, value: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 255:
        raise ValueError(f"{name} must be an int in 0..255, got {value!r}")
    return value


def _check_finite(**values: float) -> None:
    for name, v in values.items():
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")


# ------------------------------------------------------------------------ the codec


class MavCodec:
    """MAVLink 2 codec for one link, speaking as ``(system_id, component_id)``.

    ``accept_targets``: system ids whose addressed frames this link accepts
    (frames with ``target_system`` 0, broadcast, are always accepted). Defaults
    to ``{system_id}``; a process that hosts several vehicles on one link
    passes all of their ids.

    ``datagrams``: True when each ``feed()`` call carries whole frames (a UDP
    datagram, a Zenoh sample). Bytes left over at the end of a call are then a
    truncated frame: counted and discarded, so one bad datagram cannot corrupt
    the next. False for byte streams (TCP, serial), where frames may span calls.
    """

    def __init__(
        self,
        *,
        system_id: int,
        component_id: int,
        accept_targets: Collection[int] | None = None,
        datagrams: bool = False,
        fast_path: bool = True,
    ) -> None:
        if _d.MAVLINK_IGNORE_CRC:
            raise RuntimeError("environment variable MAV_IGNORE_CRC is set: pymavlink would skip CRC checks; unset it")
        self.system_id = _check_id("system_id", system_id)
        self.component_id = _check_id("component_id", component_id)
        targets = {system_id} if accept_targets is None else set(accept_targets)
        for t in targets:
            _check_id("accept_targets entry", t)
        self.accept_targets: frozenset[int] = frozenset(targets)
        self.datagrams = bool(datagrams)
        self._parser = _d.MAVLink(None, system_id, component_id)
        self._parser.robust_parsing = True
        self._packer = _d.MAVLink(None, system_id, component_id)
        self._n = Counter()
        self._ignored_types: Counter[str] = Counter()
        #: decode HEARTBEAT / GLOBAL_POSITION_INT / SET_POSITION_TARGET_LOCAL_NED
        #: with struct when they come as plain MAVLink 2 frames (see ``_FAST``);
        #: False: everything through pymavlink (the reference the tests compare with)
        self.fast_path = fast_path

    # ---------------------------------------------------------------- receiving

    @property
    def counters(self) -> CodecCounters:
        return CodecCounters(**{k: self._n[k] for k in CodecCounters.__dataclass_fields__})

    def counters_dict(self) -> dict[str, int]:
        """``counters`` as a plain dict plus ``"dropped"`` (what the fleet status
        carries per link), without building the dataclass snapshot: ~5x cheaper,
        which counts for 1000 links twice a second."""
        get = self._n.get  # .get: Counter[k] of an absent key goes through a Python __missing__
        out = {k: get(k, 0) for k in _COUNTER_NAMES}
        out["dropped"] = (out["bad_crc"] + out["bad_frame"] + out["truncated"] + out["unknown_id"]
                          + out["other_target"] + out["invalid_value"])
        return out

    @property
    def dropped(self) -> int:
        """``counters.dropped`` without building the snapshot."""
        n = self._n
        return (n["bad_crc"] + n["bad_frame"] + n["truncated"] + n["unknown_id"] + n["other_target"]
                + n["invalid_value"])

    @property
    def ignored_types(self) -> dict[str, int]:
        """Valid frames outside the profile, by message name (e.g. PARAM_REQUEST_LIST)."""
        return dict(self._ignored_types)

    @property
    def pending_bytes(self) -> int:
        """Bytes held back waiting for the rest of a frame (stream mode)."""
        return self._parser.buf_len()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Event]:
        """Parse bytes; return the events they complete, in order. Never raises
        on bad input (see the counters)."""
        events: list[Event] = []
        data = bytes(data)
        if self.fast_path and not self._parser.buf_len():
            used = self._fast(data, events)
            if used == len(data):
                return events
            data = data[used:]
        self._parse(data, events)
        if self.datagrams and self._parser.buf_len():
            # A frame start whose frame did not fit in the datagram: either a
            # cut frame or a false start in junk. Drop its first byte and rescan
            # the rest, until the datagram is used up.
            self._n["truncated"] += 1
            while self._parser.buf_len():
                p = self._parser
                rest = bytes(p.buf[p.buf_index + 1 :])
                self._reset_parser()
                self._parse(rest, events)
            self._reset_parser()
        return events

    def _parse(self, chunk: bytes, events: list[Event]) -> None:
        parser = self._parser
        while True:
            try:
                msg = parser.parse_char(chunk)
            except (_d.MAVError, struct.error, IndexError, ValueError, TypeError, UnicodeDecodeError):
                # robust_parsing turns decode errors into BAD_DATA; anything that
                # still escapes pymavlink is peer junk as well: reset and go on.
                self._n["bad_frame"] += 1
                self._reset_parser()
                msg = None
            chunk = b""
            if msg is None:
                return
            self._handle(msg, events)

    def _reset_parser(self) -> None:
        p = self._parser
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = _d.HEADER_LEN_V1 + 2
        p.have_prefix_error = False

    def _rescan_from(self, rejected: bytes) -> None:
        """Put the bytes of a rejected frame (minus its first byte) back in front
        of the parser's buffer, so a frame start hidden inside is found."""
        p = self._parser
        rest = p.buf[p.buf_index :]
        p.buf = bytearray(rejected[1:]) + rest
        p.buf_index = 0
        p.expected_length = _d.HEADER_LEN_V1 + 2

    def _handle(self, msg, events: list[Event]) -> None:
        n = self._n
        mid = msg.get_msgId()
        if mid == _d.MAVLINK_MSG_ID_BAD_DATA:
            reason = msg.reason
            if reason == "Bad prefix":
                n["garbage_bytes"] += len(msg.data)
                return
            if reason.startswith("invalid MAVLink CRC"):
                n["bad_crc"] += 1
            else:
                n["bad_frame"] += 1
            self._rescan_from(bytes(msg.data))
            return
        if mid == _d.MAVLINK_MSG_ID_UNKNOWN:
            n["unknown_id"] += 1
            return
        header = msg.get_header()
        self._deliver(mid, msg, header.srcSystem, header.srcComponent, events)

    def _deliver(self, mid: int, msg, src: int, comp: int, events: list[Event]) -> None:
        """A frame with a good CRC, decoded (by pymavlink or the fast path):
        target check, dispatch, counters. ``msg`` has the dialect's field names."""
        n = self._n
        n["frames"] += 1
        target = getattr(msg, "target_system", 0)
        if target and target not in self.accept_targets:
            n["other_target"] += 1
            return
        decoder = _DECODERS.get(mid)
        if decoder is None:
            n["ignored"] += 1
            self._ignored_types[msg.get_type()] += 1
            return
        try:
            if mid in _COUNTING_DECODERS:
                event = decoder(msg, src, comp, n)
            else:
                event = decoder(msg, src, comp)
        except _Invalid:
            n["invalid_value"] += 1
            return
        n["events"] += 1
        events.append(event)

    def _fast(self, data: bytes, events: list[Event]) -> int:
        """The fast path (see ``_FAST``): decode the leading run of plain
        MAVLink 2 frames of the hot types in ``data``; return the offset of the
        first byte it does not handle (a frame start of another type, a signed
        frame, a bad CRC, a cut frame, junk: pymavlink takes over from there)."""
        i, end_all = 0, len(data)
        fast, crc16, deliver = _FAST, _crc16, self._deliver
        while i + 12 <= end_all and data[i] == 0xFD and data[i + 2] == 0:  # magic, incompat_flags 0
            mid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            spec = fast.get(mid)
            if spec is None:
                break
            plen = data[i + 1]
            end = i + 12 + plen
            if end > end_all:
                break
            cls, size, extra = spec
            if crc16(data[i + 1 : end - 2] + extra) != data[end - 2] | (data[end - 1] << 8):
                break
            payload = data[i + 10 : end - 2]
            if plen < size:
                payload += bytes(size - plen)  # MAVLink 2 trailing-zero truncation
            elif plen > size:
                payload = payload[:size]  # as pymavlink: bytes past the known fields are ignored
            deliver(mid, cls._make(_UNPACK[mid](payload)), data[i + 5], data[i + 6], events)
            i = end
        return i

    # ----------------------------------------------------------------- encoding

    def _pack(self, msg) -> bytes:
        mav = self._packer
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(buf)

    def _pack_fast(self, msgtype, *wire_values) -> bytes:
        """The frame pymavlink's ``msg.pack`` makes (MAVLink 2, trailing zeros of
        the payload stripped, at least one byte kept, CRC with crc_extra), built
        with struct: for the per-tick frames (setpoint, GLOBAL_POSITION_INT,
        HEARTBEAT). ``wire_values`` in wire order. Falls back to pymavlink when
        the packer signs or the fast path is off; tests compare the bytes."""
        mav = self._packer
        if not self.fast_path or mav.signing.sign_outgoing:
            return self._pack(msgtype(*_declared_order(msgtype, wire_values)))
        payload = msgtype.unpacker.pack(*wire_values).rstrip(b"\0") or b"\0"
        mid = msgtype.id
        head = _HEADER_V2.pack(0xFD, len(payload), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, mid & 0xFFFF,
                               mid >> 16)
        mav.seq = (mav.seq + 1) % 256
        body = head + payload
        return body + _CRC.pack(_crc16(body[1:] + _FAST[mid][2]))

    def heartbeat(self, *, mav_type: int, autopilot: int, base_mode: int, custom_mode: int, system_status: int) -> bytes:
        return self._pack_fast(_d.MAVLink_heartbeat_message, custom_mode, mav_type, autopilot, base_mode, system_status, 3)

    def gcs_heartbeat(self) -> bytes:
        """HEARTBEAT as a ground station sends it."""
        return self.heartbeat(
            mav_type=P.MAV_TYPE_GCS, autopilot=P.MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0,
            system_status=P.MAV_STATE_ACTIVE,
        )

    def rover_heartbeat(self, *, mode: int, armed: bool) -> bytes:
        """HEARTBEAT as ArduPilot Rover sends it (see profile for the flags)."""
        base = P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode in (P.RoverMode.AUTO, P.RoverMode.RTL, P.RoverMode.GUIDED):
            base |= P.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            base |= P.MAV_MODE_FLAG_SAFETY_ARMED
        status = P.MAV_STATE_STANDBY if mode == P.RoverMode.HOLD else P.MAV_STATE_ACTIVE
        return self.heartbeat(
            mav_type=P.MAV_TYPE_GROUND_ROVER, autopilot=P.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode=base,
            custom_mode=int(mode), system_status=status,
        )

    def command_long(
        self,
        *,
        target_system: int,
        command: int,
        params: Sequence[float] = (),
        target_component: int = P.AUTOPILOT_COMPONENT_ID,
        confirmation: int = 0,
    ) -> bytes:
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        return self._pack(
            _d.MAVLink_command_long_message(
                _check_id("target_system", target_system), _check_id("target_component", target_component),
                command, confirmation, *p,
            )
        )

    def arm(self, *, target_system: int, arm: bool = True) -> bytes:
        """COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM (400), param1 1/0."""
        return self.command_long(
            target_system=target_system, command=P.MAV_CMD_COMPONENT_ARM_DISARM, params=(1.0 if arm else 0.0,)
        )

    def do_set_mode(self, *, target_system: int, mode: int) -> bytes:
        """COMMAND_LONG MAV_CMD_DO_SET_MODE (176), param1 1 (custom mode), param2 mode."""
        return self.command_long(
            target_system=target_system, command=P.MAV_CMD_DO_SET_MODE,
            params=(float(P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode)),
        )

    def set_mode(self, *, target_system: int, mode: int) -> bytes:
        """SET_MODE message (11) with the custom-mode flag; ArduPilot acks it with
        COMMAND_ACK.command = 11."""
        return self._pack(
            _d.MAVLink_set_mode_message(_check_id("target_system", target_system), P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode))
        )

    def set_message_interval(self, *, target_system: int, message_id: int, interval_s: float | None) -> bytes:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511). ``interval_s`` None disables the stream."""
        if interval_s is None:
            us = float(P.MESSAGE_INTERVAL_DISABLE_US)
        else:
            _check_finite(interval_s=interval_s)
            if interval_s <= 0:
                raise ValueError(f"interval_s must be > 0 (or None to disable), got {interval_s!r}")
            us = float(round(interval_s * 1e6))
        return self.command_long(
            target_system=target_system, command=P.MAV_CMD_SET_MESSAGE_INTERVAL, params=(float(message_id), us)
        )

    def command_ack(self, *, command: int, result: int, target_system: int = 0, target_component: int = 0) -> bytes:
        return self._pack(
            _d.MAVLink_command_ack_message(
                command, int(result), 0, 0, _check_id("target_system", target_system),
                _check_id("target_component", target_component),
            )
        )

    def setpoint(
        self,
        *,
        target_system: int,
        forward_m_s: float,
        yaw_rate_rad_s: float,
        time_boot_ms: int = 0,
        target_component: int = P.AUTOPILOT_COMPONENT_ID,
    ) -> bytes:
        """Speed + turn-rate setpoint: SET_POSITION_TARGET_LOCAL_NED, frame
        BODY_NED, type_mask 0x5C7, vx = forward speed (negative = reverse),
        yaw_rate in NED (positive = clockwise = right turn)."""
        _check_finite(forward_m_s=forward_m_s, yaw_rate_rad_s=yaw_rate_rad_s)
        if abs(forward_m_s) > P.SETPOINT_MAX_SPEED_M_S:
            raise ValueError(f"forward_m_s {forward_m_s} beyond +-{P.SETPOINT_MAX_SPEED_M_S}")
        if abs(yaw_rate_rad_s) > P.SETPOINT_MAX_YAW_RATE_RAD_S:
            raise ValueError(f"yaw_rate_rad_s {yaw_rate_rad_s} beyond +-{P.SETPOINT_MAX_YAW_RATE_RAD_S}")
        return self._pack_fast(
            _d.MAVLink_set_position_target_local_ned_message,
            int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS, 0.0, 0.0, 0.0, float(forward_m_s), 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, float(yaw_rate_rad_s), P.SPEED_TURN_RATE_TYPE_MASK, _check_id("target_system", target_system),
            _check_id("target_component", target_component), P.MAV_FRAME_BODY_NED,
        )

    def position_target_raw(self, **fields) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED with any field values, unchecked: for
        tests and fault injection (other masks, NaN, frames ArduPilot rejects)."""
        defaults = dict(
            time_boot_ms=0, target_system=0, target_component=P.AUTOPILOT_COMPONENT_ID,
            coordinate_frame=P.MAV_FRAME_BODY_NED, type_mask=P.SPEED_TURN_RATE_TYPE_MASK,
            x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0,
        )
        unknown = set(fields) - set(defaults)
        if unknown:
            raise ValueError(f"unknown SET_POSITION_TARGET_LOCAL_NED fields: {sorted(unknown)}")
        defaults.update(fields)
        return self._pack(_d.MAVLink_set_position_target_local_ned_message(**defaults))

    def global_position_int(
        self,
        *,
        time_boot_ms: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        relative_alt_m: float,
        vn_m_s: float,
        ve_m_s: float,
        vd_m_s: float,
        heading_rad: float | None,
    ) -> bytes:
        _check_finite(lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m, relative_alt_m=relative_alt_m,
                      vn_m_s=vn_m_s, ve_m_s=ve_m_s, vd_m_s=vd_m_s)
        if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
            raise ValueError(f"lat/lon out of range: {lat_deg}, {lon_deg}")
        hdg = 65535 if heading_rad is None else int(round(math.degrees(heading_rad % (2 * math.pi)) * 100)) % 36000
        return self._pack_fast(
            _d.MAVLink_global_position_int_message,
            int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)),
            int(round(alt_m * 1000)), int(round(relative_alt_m * 1000)), _i16(vn_m_s * 100), _i16(ve_m_s * 100),
            _i16(vd_m_s * 100), hdg,
        )

    def local_position_ned(
        self, *, time_boot_ms: int, north_m: float, east_m: float, down_m: float,
        vn_m_s: float, ve_m_s: float, vd_m_s: float,
    ) -> bytes:
        _check_finite(north_m=north_m, east_m=east_m, down_m=down_m, vn_m_s=vn_m_s, ve_m_s=ve_m_s, vd_m_s=vd_m_s)
        return self._pack(
            _d.MAVLink_local_position_ned_message(
                int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS, north_m, east_m, down_m, vn_m_s, ve_m_s, vd_m_s
            )
        )

    def attitude(
        self, *, time_boot_ms: int, roll_rad: float, pitch_rad: float, yaw_rad: float,
        roll_rate_rad_s: float, pitch_rate_rad_s: float, yaw_rate_rad_s: float,
    ) -> bytes:
        _check_finite(roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad, roll_rate_rad_s=roll_rate_rad_s,
                      pitch_rate_rad_s=pitch_rate_rad_s, yaw_rate_rad_s=yaw_rate_rad_s)
        return self._pack(
            _d.MAVLink_attitude_message(
                int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS, roll_rad, pitch_rad, yaw_rad,
                roll_rate_rad_s, pitch_rate_rad_s, yaw_rate_rad_s,
            )
        )

    def sys_status(
        self, *, voltage_v: float | None = None, battery_remaining_pct: int | None = None,
        load_pct: float = 0.0, drop_rate_comm_pct: float = 0.0, errors_comm: int = 0,
    ) -> bytes:
        voltage = 65535 if voltage_v is None else int(round(voltage_v * 1000))
        remaining = -1 if battery_remaining_pct is None else int(battery_remaining_pct)
        return self._pack(
            _d.MAVLink_sys_status_message(
                0, 0, 0, int(round(load_pct * 10)), voltage, -1, remaining,
                int(round(drop_rate_comm_pct * 100)), int(errors_comm), 0, 0, 0, 0,
            )
        )

    def statustext(self, *, severity: int, text: str) -> bytes:
        raw = text.encode("utf-8")[: P.STATUSTEXT_MAX_LEN]
        return self._pack(_d.MAVLink_statustext_message(severity, raw))

    def mine_detector_scan(
        self, *, time_boot_ms: int, detector_radius_m: float, detected: bool,
        forward_m: float = math.nan, right_m: float = math.nan,
    ) -> bytes:
        _check_finite(detector_radius_m=detector_radius_m)
        if detected:
            _check_finite(forward_m=forward_m, right_m=right_m)
        else:
            forward_m = right_m = math.nan
        return self._pack(
            _d.MAVLink_mine_detector_scan_message(
                int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS, detector_radius_m, 1 if detected else 0, forward_m, right_m
            )
        )

    def obstacle_distance(
        self,
        *,
        time_usec: int,
        ranges_m: Sequence[float],
        angle_offset_deg: float,
        increment_deg: float,
        min_distance_m: float,
        max_distance_m: float,
        sensor_type: int = _d.MAV_DISTANCE_SENSOR_LASER,
        frame: int = _d.MAV_FRAME_BODY_FRD,
    ) -> bytes:
        """OBSTACLE_DISTANCE (330) from up to 72 readings in metres, slot 0 at
        ``angle_offset_deg`` and each next slot ``increment_deg`` further
        **clockwise** (wire convention; ``DistanceFan.obstacle_distance_layout()``
        gives both for a fan). A reading is rounded to cm; ``nan`` -> UINT16_MAX
        (unknown), ``inf`` or above ``max_distance_m`` -> max_distance + 1
        (nothing). Unused slots are UINT16_MAX. ``increment_f`` carries the
        increment; the legacy uint8 ``increment`` gets it rounded (0 when it
        does not fit in 1..255). Raises ValueError for readings below
        ``min_distance_m`` or more readings than ArduPilot reads
        (``round(360 / |increment|)``)."""
        _check_finite(angle_offset_deg=angle_offset_deg, increment_deg=increment_deg,
                      min_distance_m=min_distance_m, max_distance_m=max_distance_m)
        if increment_deg == 0 or abs(increment_deg) > 360.0:
            raise ValueError(f"increment_deg must be non-zero and within +-360, got {increment_deg!r}")
        if abs(angle_offset_deg) > 360.0:
            raise ValueError(f"angle_offset_deg must be within +-360, got {angle_offset_deg!r}")
        min_cm, max_cm = int(round(min_distance_m * 100)), int(round(max_distance_m * 100))
        if not 0 <= min_cm <= max_cm or not 0 < max_cm < OBSTACLE_DISTANCE_UNKNOWN_CM - 1:
            raise ValueError(f"need 0 <= min_distance_m <= max_distance_m, max in (0, 655.33] m; "
                             f"got {min_distance_m!r}, {max_distance_m!r}")
        r = np.asarray(ranges_m, dtype=float).ravel()
        slots = min(int(360.0 / abs(increment_deg) + 0.5), OBSTACLE_DISTANCE_LEN)
        if r.size > slots:
            raise ValueError(f"{r.size} readings, but increment {increment_deg} deg gives only {slots} slots")
        unknown = np.isnan(r)
        with np.errstate(invalid="ignore"):
            cm = np.where(unknown | np.isinf(r), 0.0, np.round(r * 100.0))
            nothing = np.isposinf(r) | (cm > max_cm)
            below = ~unknown & ~nothing & (cm < min_cm)
        if below.any():
            raise ValueError(f"readings below min_distance_m {min_distance_m}: {r[below].tolist()}")
        out = np.full(OBSTACLE_DISTANCE_LEN, OBSTACLE_DISTANCE_UNKNOWN_CM, dtype=np.int64)
        vals = np.where(nothing, max_cm + 1, cm).astype(np.int64)
        vals[unknown] = OBSTACLE_DISTANCE_UNKNOWN_CM
        out[: r.size] = vals
        inc_u8 = int(round(increment_deg)) if 1 <= round(increment_deg) <= 255 else 0
        return self._pack(
            _d.MAVLink_obstacle_distance_message(
                int(time_usec) % (1 << 64), int(sensor_type), out.tolist(), inc_u8, min_cm, max_cm,
                float(increment_deg), float(angle_offset_deg), int(frame),
            )
        )

    def obstacle_distance_raw(self, **fields) -> bytes:
        """OBSTACLE_DISTANCE with any field values, unchecked (tests, fault injection)."""
        defaults = dict(time_usec=0, sensor_type=_d.MAV_DISTANCE_SENSOR_LASER,
                        distances=[OBSTACLE_DISTANCE_UNKNOWN_CM] * OBSTACLE_DISTANCE_LEN, increment=0,
                        min_distance=0, max_distance=2000, increment_f=5.0, angle_offset=0.0,
                        frame=_d.MAV_FRAME_BODY_FRD)
        unknown = set(fields) - set(defaults)
        if unknown:
            raise ValueError(f"unknown OBSTACLE_DISTANCE fields: {sorted(unknown)}")
        defaults.update(fields)
        return self._pack(_d.MAVLink_obstacle_distance_message(**defaults))

    def mine_detector_scan_raw(self, **fields) -> bytes:
        """MINE_DETECTOR_SCAN with any field values, unchecked (tests, fault injection)."""
        defaults = dict(time_boot_ms=0, detector_radius_m=1.5, detected=0, forward_m=math.nan, right_m=math.nan)
        unknown = set(fields) - set(defaults)
        if unknown:
            raise ValueError(f"unknown MINE_DETECTOR_SCAN fields: {sorted(unknown)}")
        defaults.update(fields)
        return self._pack(_d.MAVLink_mine_detector_scan_message(**defaults))


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))
