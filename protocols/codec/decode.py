"""Message -> event: one converter per message kind in the profile, looked up
in an explicit table (``DECODERS``); every other valid message of the dialect
is ``ignored``. A converter raises :class:`Invalid` for a frame whose values
are unusable (NaN, out of range): counted as ``invalid_value`` and dropped."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable

import numpy as np

from protocols import profile as P
from protocols.frames import wrap_angle
from protocols.mavlink import fleet_v20 as _d

from .events import (
    OBSTACLE_DISTANCE_LEN,
    OBSTACLE_DISTANCE_UNKNOWN_CM,
    Attitude,
    CommandAck,
    CommandLong,
    EkfStatus,
    GlobalPosition,
    Heartbeat,
    LocalPosition,
    MineDetectorScan,
    ObstacleDistance,
    ParamValue,
    PositionTargetLocalNed,
    SetMode,
    SetupSigning,
    StatusText,
    SysStatus,
)

class Invalid(Exception):
    """A decoded frame whose values are unusable (internal: counted, dropped)."""


def finite(*values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise Invalid


def _heartbeat(m, s, c):
    return Heartbeat(s, c, m.type, m.autopilot, m.base_mode, m.custom_mode, m.system_status)


def _global_position(m, s, c):
    if not (-900_000_000 <= m.lat <= 900_000_000 and -1_800_000_000 <= m.lon <= 1_800_000_000):
        raise Invalid
    heading = None if m.hdg == 65535 or m.hdg > 36000 else math.radians(m.hdg / 100.0) % (2 * math.pi)
    return GlobalPosition(
        s, c, m.time_boot_ms, m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0, m.relative_alt / 1000.0,
        m.vx / 100.0, m.vy / 100.0, m.vz / 100.0, heading,
    )


def _local_position(m, s, c):
    finite(m.x, m.y, m.z, m.vx, m.vy, m.vz)
    return LocalPosition(s, c, m.time_boot_ms, m.x, m.y, m.z, m.vx, m.vy, m.vz)


def _attitude(m, s, c):
    finite(m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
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


def _param_value(m, s, c):
    name = m.param_id
    if isinstance(name, bytes):
        name = name.decode("ascii", errors="replace")
    return ParamValue(s, c, name.rstrip("\x00"), float(m.param_value), m.param_type, m.param_count, m.param_index)


def _ekf_status(m, s, c):
    return EkfStatus(s, c, int(m.flags), float(m.velocity_variance), float(m.pos_horiz_variance))


def _command_long(m, s, c):
    params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
    return CommandLong(s, c, m.target_system, m.target_component, m.command, m.confirmation, params)


def _command_ack(m, s, c):
    return CommandAck(s, c, m.command, m.result, m.target_system, m.target_component)


def _set_mode(m, s, c):
    return SetMode(s, c, m.target_system, m.base_mode, m.custom_mode)


def _setup_signing(m, s, c):
    key = bytes(m.secret_key) if not isinstance(m.secret_key, bytes) else m.secret_key
    return SetupSigning(s, c, m.target_system, m.target_component, key.ljust(32, b"\0"), m.initial_timestamp)


def _position_target(m, s, c):
    mask = m.type_mask
    # A group of fields is used only when none of its ignore bits is set
    # (ArduPilot tests ``type_mask & GROUP`` for non-zero).
    if not mask & P.TYPEMASK_POS_IGNORE:
        finite(m.x, m.y, m.z)
    if not mask & P.TYPEMASK_VEL_IGNORE:
        finite(m.vx, m.vy, m.vz)
        if math.hypot(m.vx, m.vy) > P.SETPOINT_MAX_SPEED_M_S or abs(m.vz) > P.SETPOINT_MAX_SPEED_M_S:
            raise Invalid
    if not mask & P.TYPEMASK_ACC_IGNORE:
        finite(m.afx, m.afy, m.afz)
    if not mask & P.TYPEMASK_YAW_IGNORE:
        finite(m.yaw)
    if not mask & P.TYPEMASK_YAW_RATE_IGNORE:
        finite(m.yaw_rate)
        if abs(m.yaw_rate) > P.SETPOINT_MAX_YAW_RATE_RAD_S:
            raise Invalid
    return PositionTargetLocalNed(
        s, c, m.target_system, m.target_component, m.time_boot_ms, m.coordinate_frame, mask,
        m.x, m.y, m.z, m.vx, m.vy, m.vz, m.yaw, m.yaw_rate,
    )


def _mine_scan(m, s, c):
    if m.detected not in (0, 1):
        raise Invalid
    finite(m.detector_radius_m)
    if m.detector_radius_m < 0:
        raise Invalid
    if m.detected:
        finite(m.forward_m, m.right_m)
    return MineDetectorScan(s, c, m.time_boot_ms, m.detector_radius_m, bool(m.detected), m.forward_m, m.right_m)


def _obstacle_distance(m, s, c, counter: Counter):
    inc = m.increment_f if m.increment_f != 0 else float(m.increment)
    finite(inc, m.angle_offset)
    # ArduPilot drops a frame with no increment; |increment| > 360 has no meaning;
    # max_distance 65534/65535 leaves no room for "max + 1 = nothing".
    if inc == 0 or abs(inc) > 360.0 or abs(m.angle_offset) > 360.0:
        raise Invalid
    if m.max_distance == 0 or m.max_distance >= OBSTACLE_DISTANCE_UNKNOWN_CM - 1 or m.min_distance > m.max_distance:
        raise Invalid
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
    ang = wrap_angle(-cw)
    r.flags.writeable = False
    ang.flags.writeable = False
    return ObstacleDistance(
        s, c, m.time_usec, m.sensor_type, m.frame, m.min_distance * 0.01, m.max_distance * 0.01, float(inc),
        float(m.angle_offset), r, ang,
    )


#: Explicit dispatch table: message id -> converter. Every other valid message
#: of the dialect is counted as ``ignored``.
DECODERS: dict[int, Callable] = {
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
    _d.MAVLINK_MSG_ID_SETUP_SIGNING: _setup_signing,
    _d.MAVLINK_MSG_ID_PARAM_VALUE: _param_value,
    _d.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _ekf_status,
}
#: Decoders that also count per-item problems (take the codec's counter).
COUNTING_DECODERS = frozenset({_d.MAVLINK_MSG_ID_OBSTACLE_DISTANCE})
