"""Local ENU coordinates about the scenario's geodetic origin (WGS84, via pymap3d).

The slot model works in metres east and north of the zone's corner (S1); MAVLink
carries latitude, longitude and altitude. Both the SITL and the controller convert
through this one type.
"""

from __future__ import annotations

from dataclasses import dataclass

import pymap3d

DEFAULT_ORIGIN = (25.2736, 110.2900, 150.0)  # lat deg, lon deg, m AMSL (ground level)


@dataclass(frozen=True)
class Geodesy:
    """ENU (east, north, up; metres) about a geodetic origin."""

    lat0: float = DEFAULT_ORIGIN[0]
    lon0: float = DEFAULT_ORIGIN[1]
    h0: float = DEFAULT_ORIGIN[2]

    def to_geodetic(self, e: float, n: float, u: float) -> tuple[float, float, float]:
        lat, lon, h = pymap3d.enu2geodetic(e, n, u, self.lat0, self.lon0, self.h0)
        return float(lat), float(lon), float(h)

    def to_enu(self, lat: float, lon: float, h: float) -> tuple[float, float, float]:
        e, n, u = pymap3d.geodetic2enu(lat, lon, h, self.lat0, self.lon0, self.h0)
        return float(e), float(n), float(u)
