"""Geodetic <-> local NED around a home origin (lat, lon, surface).

Shared by the simulator (lat/lon on the wire) and the autopilot (missions), so it lives in bridge.
A local tangent plane on the WGS-84 ellipsoid (meridian and prime-vertical radii at the origin). Over the few
hundred metres a HIL mission covers, the error against a full ECEF conversion is far below a millimetre per
100 m, which is below any navigation fix we simulate. Altitude is -depth (DESIGN.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A = 6378137.0  # semi-major axis, m
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


@dataclass(frozen=True)
class GeoOrigin:
    """Home origin: latitude and longitude in degrees, altitude of the surface in metres (AMSL)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def _radii(self) -> tuple[float, float]:
        s = math.sin(math.radians(self.lat_deg))
        w = math.sqrt(1.0 - WGS84_E2 * s * s)
        r_meridian = WGS84_A * (1.0 - WGS84_E2) / w**3
        r_normal = WGS84_A / w
        return r_meridian, r_normal

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """Geodetic (deg, deg, m AMSL) -> NED metres from the origin (z down: depth below the origin)."""
        rm, rn = self._radii()
        north = math.radians(lat_deg - self.lat_deg) * rm
        east = math.radians(lon_deg - self.lon_deg) * rn * math.cos(math.radians(self.lat_deg))
        return north, east, -(alt_m - self.alt_m)

    def to_geodetic(self, north: float, east: float, down: float) -> tuple[float, float, float]:
        """NED metres from the origin -> (lat deg, lon deg, alt m AMSL)."""
        rm, rn = self._radii()
        lat = self.lat_deg + math.degrees(north / rm)
        lon = self.lon_deg + math.degrees(east / (rn * math.cos(math.radians(self.lat_deg))))
        return lat, lon, self.alt_m - down


# Default home: a harbour basin (Trondheim fjord), surface at 0 m AMSL as ArduSub expects.
DEFAULT_ORIGIN = GeoOrigin(63.4389, 10.3990, 0.0)

# Earth magnetic field at DEFAULT_ORIGIN (NED, gauss): about 13.4 uT north, 0.8 uT east, 50.5 uT down, i.e. a
# declination of 3.4 deg east, close to the world magnetic model's value for Trondheim. The simulator's
# magnetometer uses it; the autopilot needs its declination (as a real one needs COMPASS_DEC or a WMM table).
DEFAULT_EARTH_FIELD_NED_GAUSS = (0.134, 0.008, 0.505)


def declination_rad(field_ned: tuple[float, float, float] = DEFAULT_EARTH_FIELD_NED_GAUSS) -> float:
    """Magnetic declination (rad, east of true north) of an earth-field vector in NED."""
    return math.atan2(field_ned[1], field_ned[0])
