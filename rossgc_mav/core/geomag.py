"""The earth's magnetic field at a place and date: the World Magnetic Model (WMM2025, through
pygeomag, whose coefficient files ship with it: nothing is fetched).

PX4 looks its declination up in a table made from the same model; the service does the same at
its home position (``rossgc serve`` without ``--mag-declination-deg``), and the built-in SITL's
default field is the model's field at its home, so the two agree out of the box. jMAVSim's fixed
field has about 2.7 deg of declination (2.75 measured at rest against the real program, where the WMM
gives 3.67 deg at PX4's home): pass ``--mag-declination-deg 2.7`` to fly it.
"""
from __future__ import annotations

import datetime as dt
import math
from functools import lru_cache

import numpy as np

from rossgc_mav.core.geodetic import GeoOrigin

__all__ = ["MODEL", "declination_rad", "decimal_year", "earth_field_ned_gauss"]

MODEL = "WMM2025"
_NT_PER_GAUSS = 1e5
_VALID_YEARS = (2025.0, 2030.0)


def decimal_year(when: dt.date | None = None) -> float:
    """Decimal year of a date (default today, UTC)."""
    d = when or dt.datetime.now(dt.timezone.utc).date()
    start = dt.date(d.year, 1, 1)
    return d.year + (d - start).days / (dt.date(d.year + 1, 1, 1) - start).days


@lru_cache(maxsize=1)
def _model():
    from pygeomag import GeoMag

    return GeoMag(coefficients_file="wmm/WMM_2025.COF")


@lru_cache(maxsize=64)
def _field(lat_deg: float, lon_deg: float, alt_m: float, year: float) -> tuple[float, float, float]:
    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0 and math.isfinite(alt_m)):
        raise ValueError(f"no magnetic field for lat {lat_deg}, lon {lon_deg}, alt {alt_m} m")
    if not _VALID_YEARS[0] <= year <= _VALID_YEARS[1]:
        raise ValueError(f"{MODEL} covers {_VALID_YEARS[0]:.0f}-{_VALID_YEARS[1]:.0f}, not {year:.2f}: "
                         "give the declination explicitly")
    r = _model().calculate(glat=lat_deg, glon=lon_deg, alt=alt_m / 1000.0, time=year)
    return r.x / _NT_PER_GAUSS, r.y / _NT_PER_GAUSS, r.z / _NT_PER_GAUSS


def earth_field_ned_gauss(home: GeoOrigin, year: float | None = None) -> np.ndarray:
    """(3,) field [gauss] in NED at home (altitude AMSL) on a decimal year (default today)."""
    return np.array(_field(float(home.lat_deg), float(home.lon_deg), float(home.alt_m),
                           decimal_year() if year is None else float(year)))


def declination_rad(home: GeoOrigin, year: float | None = None) -> float:
    """Magnetic declination [rad], east positive: the field's heading from true north."""
    n, e, _ = earth_field_ned_gauss(home, year)
    return math.atan2(e, n)
