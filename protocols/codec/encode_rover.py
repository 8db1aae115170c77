"""What a vehicle sends: its HEARTBEAT as ArduPilot Rover sends it, COMMAND_ACK,
telemetry (position, attitude, status, text) and sensor reports
(MINE_DETECTOR_SCAN, OBSTACLE_DISTANCE), plus unchecked ``*_raw`` variants for
tests and fault injection."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from protocols import profile as P
from protocols.mavlink import fleet_v20 as _d

from .encode import Encoder, check_finite, check_id
from .events import OBSTACLE_DISTANCE_LEN, OBSTACLE_DISTANCE_UNKNOWN_CM


class RoverEncoder(Encoder):
    """A vehicle's frames (a mixin of ``MavCodec``)."""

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

    def command_ack(self, *, command: int, result: int, target_system: int = 0, target_component: int = 0) -> bytes:
        return self._pack(
            _d.MAVLink_command_ack_message(
                command, int(result), 0, 0, check_id("target_system", target_system),
                check_id("target_component", target_component),
            )
        )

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
        check_finite(lat_deg=lat_deg, lon_deg=lon_deg, alt_m=alt_m, relative_alt_m=relative_alt_m,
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
        check_finite(north_m=north_m, east_m=east_m, down_m=down_m, vn_m_s=vn_m_s, ve_m_s=ve_m_s, vd_m_s=vd_m_s)
        return self._pack_fast(
            _d.MAVLink_local_position_ned_message,
            int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS, north_m, east_m, down_m, vn_m_s, ve_m_s, vd_m_s,
        )

    def attitude(
        self, *, time_boot_ms: int, roll_rad: float, pitch_rad: float, yaw_rad: float,
        roll_rate_rad_s: float, pitch_rate_rad_s: float, yaw_rate_rad_s: float,
    ) -> bytes:
        check_finite(roll_rad=roll_rad, pitch_rad=pitch_rad, yaw_rad=yaw_rad, roll_rate_rad_s=roll_rate_rad_s,
                      pitch_rate_rad_s=pitch_rate_rad_s, yaw_rate_rad_s=yaw_rate_rad_s)
        return self._pack_fast(
            _d.MAVLink_attitude_message,
            int(time_boot_ms) % P.TIME_BOOT_MS_MODULUS, roll_rad, pitch_rad, yaw_rad,
            roll_rate_rad_s, pitch_rate_rad_s, yaw_rate_rad_s,
        )

    def sys_status(
        self, *, voltage_v: float | None = None, battery_remaining_pct: int | None = None,
        load_pct: float = 0.0, drop_rate_comm_pct: float = 0.0, errors_comm: int = 0,
    ) -> bytes:
        voltage = 65535 if voltage_v is None else int(round(voltage_v * 1000))
        remaining = -1 if battery_remaining_pct is None else int(battery_remaining_pct)
        # wire order: the uint32s, the uint16s / int16, battery_remaining (int8), the extensions
        return self._pack_fast(
            _d.MAVLink_sys_status_message,
            0, 0, 0, int(round(load_pct * 10)), voltage, -1, int(round(drop_rate_comm_pct * 100)), int(errors_comm),
            0, 0, 0, 0, remaining, 0, 0, 0,
        )

    def statustext(self, *, severity: int, text: str) -> bytes:
        raw = text.encode("utf-8")[: P.STATUSTEXT_MAX_LEN]
        return self._pack(_d.MAVLink_statustext_message(severity, raw))

    def mine_detector_scan(
        self, *, time_boot_ms: int, detector_radius_m: float, detected: bool,
        forward_m: float = math.nan, right_m: float = math.nan,
    ) -> bytes:
        check_finite(detector_radius_m=detector_radius_m)
        if detected:
            check_finite(forward_m=forward_m, right_m=right_m)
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
        check_finite(angle_offset_deg=angle_offset_deg, increment_deg=increment_deg,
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
