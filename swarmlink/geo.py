"""Geodesy at the edge: WGS-84 points, local tangent planes, and PX4's local frame.

This module owns the maths that maps a vehicle's own local NED frame into the mission frame
(NED metres about the mission origin). It is pure: numpy and math only, no sockets, clocks or
logging, and no pymavlink (which stays in the pymavlink backend: ``transport/mavlink_dialect.py``).

Two kinds of "local NED" appear:

* The **mission frame** is a local tangent plane: a point's WGS-84 ECEF position relative to
  the mission origin, rotated into north/east/down at that origin. Exact for any distance; at
  km scale it differs from "down = origin altitude - altitude" only by the Earth's curvature
  (d^2 / 2R, 8 cm at 1 km), which is what a tangent plane means.
* A **PX4 local frame** (LOCAL_POSITION_NED) is what PX4's ``MapProjection`` computes about the
  EKF origin (GPS_GLOBAL_ORIGIN): an azimuthal equidistant projection on a sphere of radius
  6 371 000 m for north/east, and ``down = origin altitude - altitude``. ``px4_local_to_geodetic``
  inverts it exactly, so GLOBAL_POSITION_INT and LOCAL_POSITION_NED agree.

``LocalFrameMap`` chains the two: PX4 local -> latitude/longitude/altitude -> ECEF -> mission NED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = [
    "PX4_EARTH_RADIUS_M",
    "WGS84_A_M",
    "WGS84_F",
    "GeodeticPoint",
    "LocalFrameMap",
    "Vec3",
    "ecef_from_geodetic",
    "geodetic_from_ecef",
    "geodetic_from_ned",
    "geodetic_to_px4_local",
    "ned_from_geodetic",
    "ned_rotation",
    "px4_local_to_geodetic",
]

Vec3 = npt.NDArray[np.float64]

#: WGS-84 semi-major axis [m] and flattening.
WGS84_A_M = 6_378_137.0
WGS84_F = 1.0 / 298.257223563
_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
_B_M = WGS84_A_M * (1.0 - WGS84_F)
_EP2 = _E2 / (1.0 - _E2)  # second eccentricity squared
#: Radius of the sphere PX4's ``lib/geo`` MapProjection uses [m].
PX4_EARTH_RADIUS_M = 6_371_000.0


@dataclass(frozen=True)
class GeodeticPoint:
    """A WGS-84 position."""

    lat_deg: float
    """Latitude [deg], -90..90."""
    lon_deg: float
    """Longitude [deg], -180..180."""
    alt_m: float
    """Altitude [m AMSL]. (PX4 and MAVLink give AMSL; we treat it as ellipsoidal height, which
    shifts every point of a swarm by the same geoid offset and so cancels in relative frames.)"""

    def __post_init__(self) -> None:
        values = (self.lat_deg, self.lon_deg, self.alt_m)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"geodetic point must be finite; got {values}")
        if not (-90.0 <= self.lat_deg <= 90.0 and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(
                f"latitude must be in [-90, 90] and longitude in [-180, 180] deg; "
                f"got ({self.lat_deg}, {self.lon_deg})"
            )


def ecef_from_geodetic(point: GeodeticPoint) -> Vec3:
    """Earth-centred, Earth-fixed position of ``point``: (3,) float64 [m; ECEF]."""
    lat = math.radians(point.lat_deg)
    lon = math.radians(point.lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    n = WGS84_A_M / math.sqrt(1.0 - _E2 * sin_lat * sin_lat)
    r = (n + point.alt_m) * cos_lat
    return np.array(
        [r * math.cos(lon), r * math.sin(lon), (n * (1.0 - _E2) + point.alt_m) * sin_lat],
        dtype=np.float64,
    )


def geodetic_from_ecef(ecef_m: Vec3) -> GeodeticPoint:
    """Inverse of ``ecef_from_geodetic`` (Bowring's start, then Newton steps; sub-mm).

    Args:
        ecef_m: (3,) float64 [m; ECEF].
    """
    x, y, z = (float(v) for v in ecef_m)
    lon = math.atan2(y, x)
    p = math.hypot(x, y)
    if p < 1e-9:  # on the polar axis
        lat = math.copysign(math.pi / 2.0, z)
        return GeodeticPoint(math.degrees(lat), 0.0, abs(z) - _B_M)
    theta = math.atan2(z * WGS84_A_M, p * _B_M)
    lat = math.atan2(z + _EP2 * _B_M * math.sin(theta) ** 3, p - _E2 * WGS84_A_M * math.cos(theta) ** 3)
    for _ in range(3):
        sin_lat = math.sin(lat)
        n = WGS84_A_M / math.sqrt(1.0 - _E2 * sin_lat * sin_lat)
        alt = p / math.cos(lat) - n
        lat = math.atan2(z, p * (1.0 - _E2 * n / (n + alt)))
    sin_lat = math.sin(lat)
    n = WGS84_A_M / math.sqrt(1.0 - _E2 * sin_lat * sin_lat)
    if abs(lat) < math.radians(89.0):
        alt = p / math.cos(lat) - n
    else:
        alt = z / sin_lat - n * (1.0 - _E2)
    return GeodeticPoint(math.degrees(lat), math.degrees(lon), alt)


def ned_rotation(origin: GeodeticPoint) -> npt.NDArray[np.float64]:
    """Rotation from ECEF to north/east/down at ``origin``: (3, 3) float64, rows N, E, D."""
    lat = math.radians(origin.lat_deg)
    lon = math.radians(origin.lon_deg)
    sl, cl = math.sin(lat), math.cos(lat)
    so, co = math.sin(lon), math.cos(lon)
    return np.array(
        [
            [-sl * co, -sl * so, cl],
            [-so, co, 0.0],
            [-cl * co, -cl * so, -sl],
        ],
        dtype=np.float64,
    )


def ned_from_geodetic(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    """``point`` in the tangent-plane NED frame about ``origin``: (3,) float64 [m; NED]."""
    return ned_rotation(origin) @ (ecef_from_geodetic(point) - ecef_from_geodetic(origin))


def geodetic_from_ned(ned_m: Vec3, origin: GeodeticPoint) -> GeodeticPoint:
    """Inverse of ``ned_from_geodetic``.

    Args:
        ned_m: (3,) float64 [m; tangent-plane NED about ``origin``].
    """
    ecef = ecef_from_geodetic(origin) + ned_rotation(origin).T @ np.asarray(ned_m, dtype=np.float64)
    return geodetic_from_ecef(ecef)


def px4_local_to_geodetic(local_ned_m: Vec3, origin: GeodeticPoint) -> GeodeticPoint:
    """Where PX4 says a local position is, given its EKF origin (``MapProjection::reproject``).

    Args:
        local_ned_m: (3,) float64 [m; PX4 local NED about ``origin``].
        origin: the vehicle's GPS_GLOBAL_ORIGIN.
    """
    north, east, down = (float(v) for v in local_ned_m)
    ref_lat = math.radians(origin.lat_deg)
    ref_lon = math.radians(origin.lon_deg)
    x = north / PX4_EARTH_RADIUS_M
    y = east / PX4_EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c == 0.0:
        lat, lon = ref_lat, ref_lon
    else:
        sin_c, cos_c = math.sin(c), math.cos(c)
        sin_ref, cos_ref = math.sin(ref_lat), math.cos(ref_lat)
        lat = math.asin(cos_c * sin_ref + x * sin_c * cos_ref / c)
        lon = ref_lon + math.atan2(y * sin_c, c * cos_ref * cos_c - x * sin_ref * sin_c)
    lon_deg = math.remainder(math.degrees(lon), 360.0)
    return GeodeticPoint(math.degrees(lat), lon_deg, origin.alt_m - down)


def geodetic_to_px4_local(point: GeodeticPoint, origin: GeodeticPoint) -> Vec3:
    """Inverse of ``px4_local_to_geodetic`` (``MapProjection::project``): (3,) [m; PX4 NED]."""
    ref_lat = math.radians(origin.lat_deg)
    ref_lon = math.radians(origin.lon_deg)
    lat = math.radians(point.lat_deg)
    lon = math.radians(point.lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    cos_d_lon = math.cos(lon - ref_lon)
    arg = max(-1.0, min(1.0, math.sin(ref_lat) * sin_lat + math.cos(ref_lat) * cos_lat * cos_d_lon))
    c = math.acos(arg)
    k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
    north = k * (math.cos(ref_lat) * sin_lat - math.sin(ref_lat) * cos_lat * cos_d_lon)
    east = k * cos_lat * math.sin(lon - ref_lon)
    return np.array(
        [north * PX4_EARTH_RADIUS_M, east * PX4_EARTH_RADIUS_M, origin.alt_m - point.alt_m],
        dtype=np.float64,
    )


@dataclass(frozen=True)
class LocalFrameMap:
    """Maps one vehicle's PX4 local NED frame to and from the mission frame.

    Positions go through latitude/longitude (exact). Velocities are used unchanged: both frames
    are NED, and their axes differ only by the tilt between the tangent planes at the vehicle
    and at the mission origin (1.6e-4 rad per km of separation, i.e. 0.016 % of a speed at
    1 km), far below what PX4's velocity control resolves.
    """

    vehicle_origin: GeodeticPoint
    """The vehicle's EKF origin (GPS_GLOBAL_ORIGIN)."""
    mission_origin: GeodeticPoint
    """The origin of the mission frame."""

    def to_mission(self, local_ned_m: Vec3) -> Vec3:
        """(3,) [m; PX4 local NED] -> (3,) [m; mission NED]."""
        return ned_from_geodetic(px4_local_to_geodetic(local_ned_m, self.vehicle_origin), self.mission_origin)

    def to_local(self, mission_ned_m: Vec3) -> Vec3:
        """(3,) [m; mission NED] -> (3,) [m; PX4 local NED]."""
        return geodetic_to_px4_local(geodetic_from_ned(mission_ned_m, self.mission_origin), self.vehicle_origin)
