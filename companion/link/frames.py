"""THE conversion between MAVLink's units and frames and the core's local 2-D world frame.

MAVLink speaks NED: headings in degrees (or centidegrees) clockwise from north, positions
as lat/lon in degE7, altitudes in mm, speeds in cm/s, roll positive right-wing-down. The
pure core (companion/batch.py) works in a local ENU-style plane: metres, x east, y north,
angles in radians counter-clockwise from east, and a coordinated-turn roll whose sign is
that of the turn rate (positive = CCW = a LEFT bank). Every crossing of that boundary
goes through this module, so a sign or a factor of 100 can be wrong in one place only.

The local plane is a flat-earth tangent plane about an origin (the autopilot's first
HOME_POSITION), with the WGS-84 meridian and prime-vertical radii at the origin:
accurate to ~0.1 m over a few km, which is the avoidance problem's whole scale. The origin
is arbitrary (tracks and the mission path are converted with the same one), so it is
latched once and never moved in flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.geometry import wrap_angle

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3
_HALF_PI = 0.5 * math.pi


def ned_deg_to_enu_rad(heading_deg: float) -> float:
    """A NED heading/course (deg clockwise from north) as radians CCW from east in [-π, π)."""
    return float(wrap_angle(_HALF_PI - math.radians(heading_deg)))


def enu_rad_to_ned_deg(course_rad: float) -> float:
    """An ENU course (rad CCW from east) as a NED course in degrees, in [0, 360).

    The result is strictly below 360 (ArduPlane DENIES 360 for 43002): a value that rounds
    up to 360.0 is returned as 0.0. The angle is wrapped in radians first, so any finite
    input gives a finite course (degrees of a huge angle would overflow to inf, and
    inf % 360 is NaN).
    """
    deg = math.degrees(float(wrap_angle(_HALF_PI - course_rad))) % 360.0
    return 0.0 if deg >= 360.0 else deg


def cdeg_to_enu_rad(cdeg: int) -> float:
    """A NED heading in centidegrees (GLOBAL_POSITION_INT.hdg) as an ENU angle."""
    return ned_deg_to_enu_rad(cdeg / 100.0)


def ned_yaw_to_enu_rad(yaw_rad: float) -> float:
    """ATTITUDE.yaw (rad clockwise from north) as an ENU angle (rad CCW from east)."""
    return float(wrap_angle(_HALF_PI - yaw_rad))


def ned_velocity_cm_to_enu(vx_cm_s: float, vy_cm_s: float) -> tuple[float, float]:
    """GLOBAL_POSITION_INT vx (north), vy (east) in cm/s as ENU (east, north) m/s."""
    return vy_cm_s / 100.0, vx_cm_s / 100.0


def enu_roll_to_ned(roll_rad: float) -> float:
    """The core's roll (positive = left bank) as MAVLink/FRD roll (positive = right bank)."""
    return -roll_rad


def ned_roll_to_enu(roll_rad: float) -> float:
    """MAVLink/FRD roll (positive = right bank) as the core's roll (positive = left bank)."""
    return -roll_rad


def deg_e7_to_deg(value: int) -> float:
    return value * 1e-7


def deg_to_deg_e7(deg: float) -> int:
    return round(deg * 1e7)


def mm_to_m(value: int) -> float:
    return value / 1000.0


@dataclass(frozen=True)
class LocalFrame:
    """Flat-earth tangent plane about (lat0, lon0): lat/lon degrees <-> (x east, y north) m."""

    lat0_deg: float
    lon0_deg: float
    _m_per_deg: tuple[float, float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat0_deg) and abs(self.lat0_deg) < 89.0):
            raise ValueError(f"origin latitude must be finite and within ±89°, got "
                             f"{self.lat0_deg!r}")
        if not (math.isfinite(self.lon0_deg) and abs(self.lon0_deg) <= 180.0):
            raise ValueError(f"origin longitude must be within ±180°, got {self.lon0_deg!r}")
        # (north, east) metres per degree at the origin (meridian and normal radii), computed
        # once: the SITL converts on every state read.
        s = math.sin(math.radians(self.lat0_deg))
        w = 1.0 - _WGS84_E2 * s * s
        r_n = _WGS84_A / math.sqrt(w)
        object.__setattr__(self, "_m_per_deg", (
            math.radians(r_n * (1.0 - _WGS84_E2) / w),
            math.radians(r_n * math.cos(math.radians(self.lat0_deg)))))


    @classmethod
    def from_deg_e7(cls, lat_e7: int, lon_e7: int) -> LocalFrame:
        return cls(deg_e7_to_deg(lat_e7), deg_e7_to_deg(lon_e7))

    def to_local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(x east, y north) metres of a lat/lon in degrees."""
        m_n, m_e = self._m_per_deg
        dlon = (lon_deg - self.lon0_deg + 180.0) % 360.0 - 180.0  # across the antimeridian
        return dlon * m_e, (lat_deg - self.lat0_deg) * m_n

    def to_latlon(self, x_m: float, y_m: float) -> tuple[float, float]:
        """(lat, lon) degrees of a local point (x east, y north)."""
        m_n, m_e = self._m_per_deg
        lon = (self.lon0_deg + x_m / m_e + 180.0) % 360.0 - 180.0
        return self.lat0_deg + y_m / m_n, lon

    def to_ne(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north, east) metres of a lat/lon: the axis order of JSBSim and the SITL."""
        x, y = self.to_local(lat_deg, lon_deg)
        return y, x

    def ne_to_latlon(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(lat, lon) degrees of a (north, east) point."""
        return self.to_latlon(east_m, north_m)

    def local_of_deg_e7(self, lat_e7: int, lon_e7: int) -> tuple[float, float]:
        return self.to_local(deg_e7_to_deg(lat_e7), deg_e7_to_deg(lon_e7))
