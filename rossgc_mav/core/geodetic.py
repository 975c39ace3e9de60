"""Local paper-frame positions <-> WGS-84 latitude/longitude/altitude near one origin.

The paper frame's origin (x = y = z = 0, world NWU) sits at ``GeoOrigin``. Over the few hundred
metres a quadcopter flies here an equirectangular projection on a sphere of the WGS-84 mean
radius is within centimetres of PX4's azimuthal-equidistant map projection.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GeoOrigin", "PX4_SITL_ORIGIN"]

_R_M = 6371008.8  # mean Earth radius [m]


@dataclass(frozen=True)
class GeoOrigin:
    lat_deg: float
    lon_deg: float
    alt_m: float  # AMSL of z = 0 [m]

    def to_global(self, pos_nwu_m) -> tuple[float, float, float]:
        """(lat [deg], lon [deg], alt AMSL [m]) of a paper-frame position (NWU [m])."""
        n, w, u = (float(v) for v in pos_nwu_m)
        lat = self.lat_deg + np.degrees(n / _R_M)
        lon = self.lon_deg + np.degrees(-w / (_R_M * np.cos(np.radians(self.lat_deg))))
        return float(lat), float(lon), self.alt_m + u

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """Paper-frame position (3,) NWU [m] of a global position (alt AMSL [m])."""
        n = np.radians(lat_deg - self.lat_deg) * _R_M
        e = np.radians(lon_deg - self.lon_deg) * _R_M * np.cos(np.radians(self.lat_deg))
        return np.array([n, -e, alt_m - self.alt_m])


# PX4 SITL's default home (PX4_HOME_LAT/LON/ALT): Zurich, so QGroundControl's map opens there.
PX4_SITL_ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
