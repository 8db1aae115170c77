"""What a ground station sends: its HEARTBEAT, commands (arm, modes, message
intervals) and the speed + turn-rate setpoint."""

from __future__ import annotations

from collections.abc import Sequence

from protocols import profile as P
from protocols.mavlink import fleet_v20 as _d

from .encode import Encoder, check_finite, check_id


class GcsEncoder(Encoder):
    """The ground station's frames (a mixin of ``MavCodec``)."""

    def gcs_heartbeat(self) -> bytes:
        """HEARTBEAT as a ground station sends it."""
        return self.heartbeat(
            mav_type=P.MAV_TYPE_GCS, autopilot=P.MAV_AUTOPILOT_INVALID, base_mode=0, custom_mode=0,
            system_status=P.MAV_STATE_ACTIVE,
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
                check_id("target_system", target_system), check_id("target_component", target_component),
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
            _d.MAVLink_set_mode_message(check_id("target_system", target_system), P.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(mode))
        )

    def param_request_read(self, *, target_system: int, name: str,
                           target_component: int = P.AUTOPILOT_COMPONENT_ID) -> bytes:
        """PARAM_REQUEST_READ (20) of one parameter by name (param_index -1); the vehicle
        answers PARAM_VALUE, or nothing when it has no parameter of that name."""
        if not name or len(name) > 16 or not name.isascii():
            raise ValueError(f"parameter name must be 1..16 ASCII characters, got {name!r}")
        return self._pack(_d.MAVLink_param_request_read_message(
            check_id("target_system", target_system), check_id("target_component", target_component),
            name.encode("ascii"), -1))

    def setup_signing(self, *, target_system: int, secret_key: bytes, initial_timestamp: int,
                      target_component: int = P.AUTOPILOT_COMPONENT_ID) -> bytes:
        """SETUP_SIGNING (256): give the vehicle ``secret_key`` (32 bytes) and a start
        timestamp (``signing.timestamp_at(time.time())``). Send it only over a link you trust:
        the key travels in clear."""
        if len(secret_key) != 32:
            raise ValueError(f"secret_key must be 32 bytes, got {len(secret_key)}")
        if not 0 <= int(initial_timestamp) < 1 << 64:
            raise ValueError(f"initial_timestamp out of range: {initial_timestamp!r}")
        return self._pack(_d.MAVLink_setup_signing_message(
            check_id("target_system", target_system), check_id("target_component", target_component),
            list(secret_key), int(initial_timestamp)))

    def set_message_interval(self, *, target_system: int, message_id: int, interval_s: float | None) -> bytes:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511). ``interval_s`` None disables the stream."""
        if interval_s is None:
            us = float(P.MESSAGE_INTERVAL_DISABLE_US)
        else:
            check_finite(interval_s=interval_s)
            if interval_s <= 0:
                raise ValueError(f"interval_s must be > 0 (or None to disable), got {interval_s!r}")
            us = float(round(interval_s * 1e6))
        return self.command_long(
            target_system=target_system, command=P.MAV_CMD_SET_MESSAGE_INTERVAL, params=(float(message_id), us)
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
        check_finite(forward_m_s=forward_m_s, yaw_rate_rad_s=yaw_rate_rad_s)
        if abs(forward_m_s) > P.SETPOINT_MAX_SPEED_M_S:
            raise ValueError(f"forward_m_s {forward_m_s} beyond +-{P.SETPOINT_MAX_SPEED_M_S}")
        if abs(yaw_rate_rad_s) > P.SETPOINT_MAX_YAW_RATE_RAD_S:
            raise ValueError(f"yaw_rate_rad_s {yaw_rate_rad_s} beyond +-{P.SETPOINT_MAX_YAW_RATE_RAD_S}")
        return self._pack_fast(
            _d.MAVLink_set_position_target_local_ned_message,
            int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS, 0.0, 0.0, 0.0, float(forward_m_s), 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0, float(yaw_rate_rad_s), P.SPEED_TURN_RATE_TYPE_MASK, check_id("target_system", target_system),
            check_id("target_component", target_component), P.MAV_FRAME_BODY_NED,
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
