"""Home and the local tangent plane: local NED (m) <-> geodetic (deg, deg, m AMSL), flat earth.

The local NED frame's origin is home on the ground; for the few kilometres a SITL flight covers, a flat earth
(radius 6378137 m, WGS-84's equatorial radius) is exact to well below GPS resolution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6378137.0


@dataclass(frozen=True)
class Home:
    """Home position: the geodetic origin of the local NED frame."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0

    def to_geodetic(self, pos_ned_m: tuple[float, float, float]) -> tuple[float, float, float]:
        """Local NED (m) -> (lat deg, lon deg, alt AMSL m)."""
        n, e, d = pos_ned_m
        lat = self.lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_amsl_m - d

    def to_local(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt AMSL m) -> local NED (m)."""
        n = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        e = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg))
        return n, e, self.alt_amsl_m - alt_amsl_m
