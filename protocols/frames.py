"""The one mapping between the controllers' world and MAVLink's frames.

World (controllers, scenarios, ``sim.kinematics``): positions ``x, y`` in
*units*, heading ``theta`` in radians counter-clockwise from +x, turn rate
``omega`` counter-clockwise positive. The world is ENU-like:

    world +x = east,  world +y = north,  theta = 0 faces east, pi/2 faces north.

MAVLink: metres, NED (north, east, down); yaw clockwise from north; a positive
``yaw_rate`` turns right (clockwise seen from above); lat/lon in degrees.

    north_m = y * metres_per_unit          east_m = x * metres_per_unit
    yaw_ned = pi/2 - theta                 theta  = pi/2 - yaw_ned
    yaw_rate_ned = -omega                  forward_m_s = v * metres_per_unit

Lat/lon use ArduPilot's flat-earth scaling around a configured home
(``Location::offset``: 1e-7 deg of latitude = 0.011131884502145034 m;
longitude scaled by cos(home latitude)), so the offsets a real rover reports
and the ones computed here agree to well under a centimetre over a fleet's
area. The home latitude's scale is used both ways, so the mapping is exactly
invertible (up to float rounding).

Every function takes scalars or numpy arrays of shape (N,) and returns the
same shape. No I/O, no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: metres per degree of latitude (ArduPilot LOCATION_SCALING_FACTOR * 1e7).
METRES_PER_DEG_LAT = 0.011131884502145034 * 1e7


_TWO_PI = 2.0 * np.pi
#: x - pi > -pi for every x >= this (the spacing of doubles near pi is 4.4e-16)
_NEAR_ZERO = 1e-12
#: |x - pi| below this: x in (1e-12, 2 pi - 1e-12), up to x - pi's rounding (4.4e-16), the common case
_NARROW = np.pi - 2e-12


def wrap_angle(a):
    """Wrap angles (scalar or array) to (-pi, pi]; the one implementation
    (gcs.control.angles and sim.kinematics use it): mod(a + pi, 2 pi) - pi, -pi mapped to pi.

    Arrays whose a + pi all lie in [-2 pi, 4 pi) (every difference of two wrapped angles, a
    heading plus one step's turn) take a shortcut with the same result bit for bit: there
    np.mod's fmod is exact (the value itself, or x - 2 pi, exact by Sterbenz's lemma) and its
    sign fix is the same one addition of 2 pi, so a few in-place steps replace np.mod
    (the costliest ufunc of the GA's step: ~27 ns per element). tests/test_wrap_angle_fast.py
    compares the two on the edges of every range."""
    a = np.asarray(a, dtype=float)
    x = a + np.pi  # never -0.0 (a + pi is +0.0 where a == -pi), so adding 0.0 below keeps every bit
    if x.ndim == 0 or x.size == 0:
        return _wrap_general(x)
    w = x - np.pi
    if np.maximum.reduce(np.abs(w), axis=None) < _NARROW:  # every x in (1e-12, 2 pi - 1e-12): mod(x) == x, w > -pi
        return w
    lo, hi = np.minimum.reduce(x, axis=None), np.maximum.reduce(x, axis=None)  # (x.min(): a Python layer more)
    if not (lo >= -_TWO_PI and hi < 2.0 * _TWO_PI):  # NaN, infinities, far angles: np.mod
        return _wrap_general(x)
    if hi >= _TWO_PI:  # [2 pi, 4 pi): fmod(x, 2 pi) = x - 2 pi, exact (first: its results are >= 0)
        x -= (x >= _TWO_PI) * _TWO_PI
    if lo < 0.0:  # [-2 pi, 0): fmod(x, 2 pi) = x, then np.mod's sign fix x + 2 pi (rounded once, as there)
        x += (x < 0.0) * _TWO_PI
    x -= np.pi  # never -0.0 either (x - pi is 0 only at x == pi)
    if lo < _NEAR_ZERO or hi >= _TWO_PI:  # else every x - pi > -pi: nothing to map to pi
        x += (x <= -np.pi) * _TWO_PI
    return x


def _wrap_general(x):
    """:func:`wrap_angle` of a + pi = ``x``, any values: np.mod, -pi mapped to pi."""
    w = np.mod(x, _TWO_PI) - np.pi
    return np.where(w <= -np.pi, w + _TWO_PI, w)


def _scalar(x):
    return float(x) if np.ndim(x) == 0 else x


def theta_to_yaw_ned(theta_rad):
    """World heading (CCW from east) -> NED yaw (CW from north), in (-pi, pi]."""
    return _scalar(wrap_angle(np.pi / 2 - np.asarray(theta_rad, dtype=float)))


def yaw_ned_to_theta(yaw_rad):
    """NED yaw (CW from north) -> world heading (CCW from east), in (-pi, pi]."""
    return _scalar(wrap_angle(np.pi / 2 - np.asarray(yaw_rad, dtype=float)))


def heading_deg_0_360(yaw_rad):
    """NED yaw -> compass heading in [0, 360) degrees (GLOBAL_POSITION_INT.hdg / 100)."""
    return _scalar(np.mod(np.degrees(np.asarray(yaw_rad, dtype=float)), 360.0))


@dataclass(frozen=True)
class WorldFrame:
    """World units <-> MAVLink metres / lat-lon, around a home point.

    ``home_lat_deg, home_lon_deg`` is world (0, 0). ``metres_per_unit``
    scales world units to metres (1.0 when the world is in metres).
    """

    home_lat_deg: float = 0.0
    home_lon_deg: float = 0.0
    home_alt_m: float = 0.0
    metres_per_unit: float = 1.0

    def __post_init__(self) -> None:
        for name in ("home_lat_deg", "home_lon_deg", "home_alt_m", "metres_per_unit"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if not -85.0 <= self.home_lat_deg <= 85.0:
            raise ValueError(f"home_lat_deg must be within +-85 deg (flat-earth scaling), got {self.home_lat_deg}")
        if not -180.0 <= self.home_lon_deg <= 180.0:
            raise ValueError(f"home_lon_deg must be within +-180 deg, got {self.home_lon_deg}")
        if self.metres_per_unit <= 0:
            raise ValueError(f"metres_per_unit must be > 0, got {self.metres_per_unit}")

    @property
    def _metres_per_deg_lon(self) -> float:
        return METRES_PER_DEG_LAT * max(math.cos(math.radians(self.home_lat_deg)), 0.01)

    # ---- positions and headings

    def world_to_ned(self, x, y, theta_rad):
        """World pose -> (north_m, east_m, yaw_ned_rad) relative to home."""
        k = self.metres_per_unit
        return (
            _scalar(np.asarray(y, dtype=float) * k),
            _scalar(np.asarray(x, dtype=float) * k),
            theta_to_yaw_ned(theta_rad),
        )

    def ned_to_world(self, north_m, east_m, yaw_rad):
        """(north_m, east_m, yaw_ned_rad) relative to home -> world (x, y, theta)."""
        k = self.metres_per_unit
        return (
            _scalar(np.asarray(east_m, dtype=float) / k),
            _scalar(np.asarray(north_m, dtype=float) / k),
            yaw_ned_to_theta(yaw_rad),
        )

    def ned_to_latlon(self, north_m, east_m):
        """Offset from home in metres -> (lat_deg, lon_deg)."""
        lat = self.home_lat_deg + np.asarray(north_m, dtype=float) / METRES_PER_DEG_LAT
        lon = self.home_lon_deg + np.asarray(east_m, dtype=float) / self._metres_per_deg_lon
        return _scalar(lat), _scalar(lon)

    def latlon_to_ned(self, lat_deg, lon_deg):
        """(lat_deg, lon_deg) -> offset from home in metres (north_m, east_m)."""
        north = (np.asarray(lat_deg, dtype=float) - self.home_lat_deg) * METRES_PER_DEG_LAT
        east = (np.asarray(lon_deg, dtype=float) - self.home_lon_deg) * self._metres_per_deg_lon
        return _scalar(north), _scalar(east)

    def world_to_global(self, x, y, theta_rad):
        """World pose -> (lat_deg, lon_deg, yaw_ned_rad)."""
        north, east, yaw = self.world_to_ned(x, y, theta_rad)
        lat, lon = self.ned_to_latlon(north, east)
        return lat, lon, yaw

    def global_to_world(self, lat_deg, lon_deg, yaw_rad):
        """(lat_deg, lon_deg, yaw_ned_rad) -> world pose (x, y, theta)."""
        north, east = self.latlon_to_ned(lat_deg, lon_deg)
        return self.ned_to_world(north, east, yaw_rad)

    # ---- commands and velocities

    def command_to_mavlink(self, v, omega):
        """World (v units/s forward, omega rad/s CCW) -> (forward_m_s, yaw_rate_rad_s NED)."""
        return (
            _scalar(np.asarray(v, dtype=float) * self.metres_per_unit),
            _scalar(-np.asarray(omega, dtype=float)),
        )

    def mavlink_to_command(self, forward_m_s, yaw_rate_rad_s):
        """(forward_m_s, yaw_rate_rad_s NED) -> world (v units/s, omega rad/s CCW)."""
        return (
            _scalar(np.asarray(forward_m_s, dtype=float) / self.metres_per_unit),
            _scalar(-np.asarray(yaw_rate_rad_s, dtype=float)),
        )

    def velocity_to_ned(self, v, theta_rad):
        """Forward speed (units/s) at world heading -> (vn_m_s, ve_m_s)."""
        v = np.asarray(v, dtype=float) * self.metres_per_unit
        th = np.asarray(theta_rad, dtype=float)
        return _scalar(v * np.sin(th)), _scalar(v * np.cos(th))
