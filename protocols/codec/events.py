"""The codec's events (frozen dataclasses, one per decoded message kind) and
its counters snapshot. Nothing here parses or packs: see decode.py (message ->
event), receive.py (bytes -> messages) and the encoders."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Union

import numpy as np

from protocols import profile as P
from protocols.mavlink import fleet_v20 as _d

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
class ParamValue:
    """PARAM_VALUE: one vehicle parameter (ArduPilot answers PARAM_REQUEST_READ with it)."""

    sysid: int
    compid: int
    name: str
    value: float
    param_type: int
    count: int
    index: int


@dataclass(frozen=True, slots=True)
class EkfStatus:
    """EKF_STATUS_REPORT (ardupilotmega 193): ``flags`` is a bit set of EKF_STATUS_FLAGS."""

    sysid: int
    compid: int
    flags: int
    velocity_variance: float
    pos_horiz_variance: float

    @property
    def position_ok(self) -> bool:
        """A horizontal absolute position and not in constant-position mode (what Rover's
        ekf_position_ok() asks for, as far as the report shows it)."""
        return bool(self.flags & P.EKF_POS_HORIZ_ABS) and not self.flags & P.EKF_CONST_POS_MODE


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
class SetupSigning:
    """SETUP_SIGNING (256): a new signing key for the target system (all zero with
    initial_timestamp 0: signing off). ArduPilot takes it on a link it trusts."""

    sysid: int
    compid: int
    target_system: int
    target_component: int
    secret_key: bytes
    initial_timestamp: int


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
    SetupSigning,
    ParamValue,
    EkfStatus,
]
EVENT_TYPES = Event.__args__  # type: ignore[attr-defined]


@dataclass(frozen=True, slots=True)
class CodecCounters:
    """A snapshot of what a codec decoded and dropped (see :mod:`protocols.codec`)."""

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
    unsigned: int = 0          # signing (protocols.codec.signing): no signature where one is required
    bad_signature: int = 0     # not signed with our key
    replayed: int = 0          # timestamp not above its stream's last
    old_timestamp: int = 0     # a new stream more than a minute behind our clock

    @property
    def dropped(self) -> int:
        """Frames dropped for any reason other than 'valid but not in profile'."""
        return (self.bad_crc + self.bad_frame + self.truncated + self.unknown_id + self.other_target
                + self.invalid_value + self.unsigned + self.bad_signature + self.replayed + self.old_timestamp)

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


COUNTER_NAMES: tuple[str, ...] = tuple(CodecCounters.__dataclass_fields__)
