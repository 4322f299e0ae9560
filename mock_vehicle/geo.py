"""Local NED <-> WGS84 conversion, the way PX4 does it.

PX4 maps its local frame to latitude/longitude with an azimuthal equidistant projection about
the EKF origin (``lib/geo`` MapProjection, Earth radius 6 371 000 m). Using the same formulas
means a client that reprojects GLOBAL_POSITION_INT about GPS_GLOBAL_ORIGIN recovers
LOCAL_POSITION_NED to well below a millimetre. Pure functions; no state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["EARTH_RADIUS_M", "GeoOrigin", "valid_lat_lon"]

EARTH_RADIUS_M = 6_371_000.0


#: Altitudes the mock accepts from clients [m AMSL]; beyond them a command is denied.
ALT_LIMIT_M = 100_000.0


def valid_lat_lon(lat_deg: float, lon_deg: float) -> bool:
    """Finite latitude in [-90, 90] and longitude in [-180, 180]."""
    return math.isfinite(lat_deg) and math.isfinite(lon_deg) and abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0


@dataclass(frozen=True)
class GeoOrigin:
    """The reference point of a local NED frame."""

    lat_deg: float
    """Latitude of the origin [deg, WGS84]."""
    lon_deg: float
    """Longitude of the origin [deg, WGS84]."""
    alt_m: float
    """Altitude of the origin [m AMSL]; local down = alt_m - altitude."""

    def project(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north_m, east_m) of a point about this origin."""
        ref_lat = math.radians(self.lat_deg)
        ref_lon = math.radians(self.lon_deg)
        lat = math.radians(lat_deg)
        lon = math.radians(lon_deg)
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        cos_d_lon = math.cos(lon - ref_lon)
        arg = math.sin(ref_lat) * sin_lat + math.cos(ref_lat) * cos_lat * cos_d_lon
        arg = max(-1.0, min(1.0, arg))
        c = math.acos(arg)
        k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
        north = k * (math.cos(ref_lat) * sin_lat - math.sin(ref_lat) * cos_lat * cos_d_lon)
        east = k * cos_lat * math.sin(lon - ref_lon)
        return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M

    def reproject(self, north_m: float, east_m: float) -> tuple[float, float]:
        """(lat_deg, lon_deg) of a local point about this origin."""
        ref_lat = math.radians(self.lat_deg)
        ref_lon = math.radians(self.lon_deg)
        x_rad = north_m / EARTH_RADIUS_M
        y_rad = east_m / EARTH_RADIUS_M
        c = math.hypot(x_rad, y_rad)
        if c == 0.0:
            return self.lat_deg, self.lon_deg
        sin_c, cos_c = math.sin(c), math.cos(c)
        sin_ref, cos_ref = math.sin(ref_lat), math.cos(ref_lat)
        lat = math.asin(cos_c * sin_ref + x_rad * sin_c * cos_ref / c)
        lon = ref_lon + math.atan2(y_rad * sin_c, c * cos_ref * cos_c - x_rad * sin_ref * sin_c)
        return math.degrees(lat), math.remainder(math.degrees(lon), 360.0)

    def offset(self, north_m: float, east_m: float) -> GeoOrigin:
        """The origin moved by (north_m, east_m) on the ground (same altitude)."""
        lat, lon = self.reproject(north_m, east_m)
        return GeoOrigin(lat, lon, self.alt_m)
