"""The MAVLink profile: which messages, fields, units and values fleet-gcs uses.

It matches ArduPilot Rover's GUIDED mode so that a real ArduPilot rover works
unchanged. Each fact below names the ArduPilot source it was checked against
(ArduPilot master, Rover/ and libraries/GCS_MAVLink/):

- Rover/mode.h ``enum class Number``: MANUAL 0, ACRO 1, STEERING 3, HOLD 4,
  LOITER 5, ..., AUTO 10, RTL 11, SMART_RTL 12, GUIDED 15, INITIALISING 16.
- Rover/GCS_MAVLink_Rover.cpp ``frame_type()``: MAV_TYPE_GROUND_ROVER (boats
  report MAV_TYPE_SURFACE_BOAT); ``custom_mode()`` is the mode number;
  ``base_mode()`` always has MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, adds
  MAV_MODE_FLAG_SAFETY_ARMED when armed and MAV_MODE_FLAG_GUIDED_ENABLED in
  autopilot modes; ``vehicle_system_status()`` is STANDBY in HOLD, ACTIVE
  otherwise.
- libraries/GCS_MAVLink/GCS_Common.cpp ``_set_mode_common``: the mode is taken
  only when base_mode has MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (otherwise DENIED);
  an unknown or refused custom mode gives FAILED. ``handle_set_mode`` answers a
  SET_MODE message with a COMMAND_ACK whose ``command`` field is 11 (the
  SET_MODE message id), not 176.
- Rover/GCS_MAVLink_Rover.cpp ``handle_set_position_target_local_ned``: ignored
  outside GUIDED, ignored (STATUSTEXT "Ignoring SET_POSITION_TARGET_LOCAL_NED;
  set ACC_IGNORE in mask") unless every acceleration-ignore bit is set; with
  velocity used, yaw ignored and yaw rate used it calls
  ``set_desired_turn_rate_and_speed``: speed = |(vx, vy)| clipped to the
  default speed, sign from vx (negative = reverse), turn rate = yaw_rate.
  Frames accepted: LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED.
  Setpoints are never acknowledged.
- Rover/mode_guided.cpp ``Guided_TurnRateAndSpeed``: "target not received last
  3secs, stopping" -- the rover stops 3000 ms after the last setpoint (a
  constant, not a parameter).
- MAV_CMD_NAV_SET_YAW_SPEED (213) is behind
  ``AP_MAVLINK_MAV_CMD_NAV_SET_YAW_SPEED_ENABLED`` (off by default) and answers
  UNSUPPORTED; fleet-gcs never uses it.
- Arm/disarm: COMMAND_LONG 400, param1 1 = arm (ACCEPTED, or FAILED when the
  pre-arm checks fail), 0 = disarm (ACCEPTED); any other param1 UNSUPPORTED.

Wire values only; no I/O. Units are in the names.
"""

from __future__ import annotations

import enum
import math

from protocols.mavlink import fleet_v20 as _d

# --- identities --------------------------------------------------------------

MAV_TYPE_GROUND_ROVER = _d.MAV_TYPE_GROUND_ROVER  # 10
MAV_TYPE_GCS = _d.MAV_TYPE_GCS  # 6
MAV_AUTOPILOT_ARDUPILOTMEGA = _d.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
MAV_AUTOPILOT_INVALID = _d.MAV_AUTOPILOT_INVALID  # 8 (what a GCS sends)

#: Component ids. ArduPilot's autopilot is component 1; a GCS conventionally
#: uses system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER).
AUTOPILOT_COMPONENT_ID = _d.MAV_COMP_ID_AUTOPILOT1  # 1
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = _d.MAV_COMP_ID_MISSIONPLANNER  # 190

#: Valid vehicle system ids (0 is the broadcast address, not a vehicle).
SYSID_MIN = 1
SYSID_MAX = 255


class RoverMode(enum.IntEnum):
    """ArduPilot Rover custom_mode numbers (Rover/mode.h) that fleet-gcs uses."""

    MANUAL = 0
    HOLD = 4
    AUTO = 10
    RTL = 11
    GUIDED = 15


# --- heartbeat ---------------------------------------------------------------

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = _d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # 1
MAV_MODE_FLAG_GUIDED_ENABLED = _d.MAV_MODE_FLAG_GUIDED_ENABLED  # 8
MAV_MODE_FLAG_SAFETY_ARMED = _d.MAV_MODE_FLAG_SAFETY_ARMED  # 128
MAV_STATE_STANDBY = _d.MAV_STATE_STANDBY  # 3
MAV_STATE_ACTIVE = _d.MAV_STATE_ACTIVE  # 4
MAV_STATE_CRITICAL = _d.MAV_STATE_CRITICAL  # 5

HEARTBEAT_INTERVAL_S = 1.0
#: The GCS marks a rover lost after this long without HEARTBEAT (issue 3).
DEFAULT_LINK_LOST_TIMEOUT_S = 3.0

# --- commands ----------------------------------------------------------------

MAV_CMD_DO_SET_MODE = _d.MAV_CMD_DO_SET_MODE  # 176: param1 base_mode (1), param2 custom mode
MAV_CMD_COMPONENT_ARM_DISARM = _d.MAV_CMD_COMPONENT_ARM_DISARM  # 400: param1 1 arm / 0 disarm
MAV_CMD_SET_MESSAGE_INTERVAL = _d.MAV_CMD_SET_MESSAGE_INTERVAL  # 511: param1 msg id, param2 us
MAV_CMD_NAV_SET_YAW_SPEED = _d.MAV_CMD_NAV_SET_YAW_SPEED  # 213: compiled out of Rover
#: COMMAND_ACK.command when acknowledging a SET_MODE *message* (ArduPilot quirk).
SET_MODE_ACK_COMMAND = _d.MAVLINK_MSG_ID_SET_MODE  # 11

#: SET_MESSAGE_INTERVAL param2 special values (MAVLink spec).
MESSAGE_INTERVAL_DISABLE_US = -1
MESSAGE_INTERVAL_DEFAULT_US = 0


class MavResult(enum.IntEnum):
    """COMMAND_ACK.result values (MAV_RESULT)."""

    ACCEPTED = _d.MAV_RESULT_ACCEPTED  # 0
    TEMPORARILY_REJECTED = _d.MAV_RESULT_TEMPORARILY_REJECTED  # 1
    DENIED = _d.MAV_RESULT_DENIED  # 2
    UNSUPPORTED = _d.MAV_RESULT_UNSUPPORTED  # 3
    FAILED = _d.MAV_RESULT_FAILED  # 4
    IN_PROGRESS = _d.MAV_RESULT_IN_PROGRESS  # 5


# --- the setpoint our controllers produce -----------------------------------

MAV_FRAME_BODY_NED = _d.MAV_FRAME_BODY_NED  # 8
#: Frames ArduPilot Rover accepts for SET_POSITION_TARGET_LOCAL_NED.
SETPOINT_ACCEPTED_FRAMES = frozenset(
    {_d.MAV_FRAME_LOCAL_NED, _d.MAV_FRAME_LOCAL_OFFSET_NED, _d.MAV_FRAME_BODY_NED, _d.MAV_FRAME_BODY_OFFSET_NED}
)

TYPEMASK_POS_IGNORE = (
    _d.POSITION_TARGET_TYPEMASK_X_IGNORE | _d.POSITION_TARGET_TYPEMASK_Y_IGNORE | _d.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
TYPEMASK_VEL_IGNORE = (
    _d.POSITION_TARGET_TYPEMASK_VX_IGNORE | _d.POSITION_TARGET_TYPEMASK_VY_IGNORE | _d.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
TYPEMASK_ACC_IGNORE = (
    _d.POSITION_TARGET_TYPEMASK_AX_IGNORE | _d.POSITION_TARGET_TYPEMASK_AY_IGNORE | _d.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
TYPEMASK_YAW_IGNORE = _d.POSITION_TARGET_TYPEMASK_YAW_IGNORE  # 0x400
TYPEMASK_YAW_RATE_IGNORE = _d.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE  # 0x800

#: Use vx/vy/vz and yaw_rate; ignore position, acceleration and yaw.
SPEED_TURN_RATE_TYPE_MASK = TYPEMASK_POS_IGNORE | TYPEMASK_ACC_IGNORE | TYPEMASK_YAW_IGNORE
assert SPEED_TURN_RATE_TYPE_MASK == 0x5C7 == 1479

#: ArduPilot stops the rover this long after the last speed/turn-rate setpoint.
SETPOINT_TIMEOUT_S = 3.0

#: Sanity bounds for a setpoint on the wire. A value outside them (or NaN/inf)
#: is not a command but junk: the receiver drops it and counts it. They are far
#: above what any rover does; the vehicle then applies its own, tighter limits.
SETPOINT_MAX_SPEED_M_S = 50.0
SETPOINT_MAX_YAW_RATE_RAD_S = 4.0 * math.pi

#: Latency stamp convention: the GCS writes the time it *computed* the setpoint
#: into SET_POSITION_TARGET_LOCAL_NED.time_boot_ms as
#: ``int(time.monotonic() * 1000) % 2**32`` (CLOCK_MONOTONIC is system-wide on
#: Linux, so a rover process on the same host can subtract it from its own
#: receive time). ArduPilot ignores this field for BODY_NED velocity setpoints.
TIME_BOOT_MS_MODULUS = 2**32

# --- telemetry ---------------------------------------------------------------

MSG_ID_HEARTBEAT = _d.MAVLINK_MSG_ID_HEARTBEAT  # 0
MSG_ID_SYS_STATUS = _d.MAVLINK_MSG_ID_SYS_STATUS  # 1
MSG_ID_ATTITUDE = _d.MAVLINK_MSG_ID_ATTITUDE  # 30
MSG_ID_LOCAL_POSITION_NED = _d.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # 32
MSG_ID_GLOBAL_POSITION_INT = _d.MAVLINK_MSG_ID_GLOBAL_POSITION_INT  # 33
MSG_ID_SET_POSITION_TARGET_LOCAL_NED = _d.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED  # 84
MSG_ID_STATUSTEXT = _d.MAVLINK_MSG_ID_STATUSTEXT  # 253
MSG_ID_MINE_DETECTOR_SCAN = _d.MAVLINK_MSG_ID_MINE_DETECTOR_SCAN  # 43500 (fleet.xml)

#: Messages a rover can be asked to stream with SET_MESSAGE_INTERVAL.
STREAMABLE_MESSAGE_IDS = frozenset(
    {MSG_ID_HEARTBEAT, MSG_ID_SYS_STATUS, MSG_ID_ATTITUDE, MSG_ID_LOCAL_POSITION_NED, MSG_ID_GLOBAL_POSITION_INT}
)

#: The telemetry plan: what the GCS asks every rover for (interval in seconds).
#: GLOBAL_POSITION_INT alone feeds the controller at the tick rate: it carries
#: lat/lon, the NED velocity and ``hdg`` (cdeg; ArduPilot's
#: GCS_MAVLINK::send_global_position_int fills it with ``ahrs.yaw_sensor``, the
#: EKF yaw in 0..35999 cdeg, so it is always known on ArduPilot; UINT16_MAX =
#: unknown, then the GCS falls back to ATTITUDE's yaw). ATTITUDE (yaw rate,
#: fallback heading), LOCAL_POSITION_NED (must be asked for: ArduPilot does not
#: stream it by default) and SYS_STATUS are for status only, at a low rate.
#: ``gcs run`` overrides both rates from the fleet config
#: (``telemetry_interval_s``, ``slow_telemetry_interval_s``).
GCS_TICK_RATE_STREAMS = frozenset({MSG_ID_GLOBAL_POSITION_INT})
GCS_REQUESTED_INTERVALS_S = {
    MSG_ID_GLOBAL_POSITION_INT: 0.1,
    MSG_ID_ATTITUDE: 1.0,
    MSG_ID_LOCAL_POSITION_NED: 1.0,
    MSG_ID_SYS_STATUS: 1.0,
}

#: EKF_STATUS_REPORT.flags bits (ardupilotmega EKF_STATUS_FLAGS) the bring-up reads.
EKF_POS_HORIZ_ABS = _d.EKF_POS_HORIZ_ABS  # 16
EKF_CONST_POS_MODE = _d.EKF_CONST_POS_MODE  # 128
MSG_ID_PARAM_VALUE = _d.MAVLINK_MSG_ID_PARAM_VALUE  # 22
MSG_ID_EKF_STATUS_REPORT = _d.MAVLINK_MSG_ID_EKF_STATUS_REPORT  # 193

STATUSTEXT_MAX_LEN = 50
MAV_SEVERITY_WARNING = _d.MAV_SEVERITY_WARNING  # 4
MAV_SEVERITY_INFO = _d.MAV_SEVERITY_INFO  # 6
