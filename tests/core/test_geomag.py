"""World Magnetic Model look-ups (pygeomag's bundled WMM2025 coefficients)."""
import datetime as dt
import math

import numpy as np
import pytest

from rossgc_mav.core import geomag
from rossgc_mav.core.geodetic import GeoOrigin, PX4_SITL_ORIGIN


def test_field_is_earthlike_and_declination_is_its_heading():
    for home in (PX4_SITL_ORIGIN, GeoOrigin(-33.9, 151.2, 50.0), GeoOrigin(40.7, -74.0, 10.0)):
        f = geomag.earth_field_ned_gauss(home, 2026.5)
        assert 0.22 < np.linalg.norm(f) < 0.67  # the geomagnetic field is 22,000-67,000 nT everywhere
        assert geomag.declination_rad(home, 2026.5) == pytest.approx(math.atan2(f[1], f[0]))
    # inclination: down in the north, up in the south
    assert geomag.earth_field_ned_gauss(PX4_SITL_ORIGIN, 2026.5)[2] > 0
    assert geomag.earth_field_ned_gauss(GeoOrigin(-33.9, 151.2, 50.0), 2026.5)[2] < 0


def test_declination_signs_of_known_places():
    # east of north in central Europe (about +3.7 deg at Zurich in 2026), west of north in New York (about -13)
    assert 2.5 < math.degrees(geomag.declination_rad(PX4_SITL_ORIGIN, 2026.5)) < 5.0
    assert -15.0 < math.degrees(geomag.declination_rad(GeoOrigin(40.7, -74.0, 10.0), 2026.5)) < -11.0


def test_secular_variation_is_small_and_dates_outside_the_model_are_refused():
    a = geomag.declination_rad(PX4_SITL_ORIGIN, 2025.5)
    b = geomag.declination_rad(PX4_SITL_ORIGIN, 2029.5)
    assert 0 < abs(math.degrees(b - a)) < 1.5
    with pytest.raises(ValueError, match="WMM2025 covers"):
        geomag.declination_rad(PX4_SITL_ORIGIN, 2034.0)
    with pytest.raises(ValueError, match="no magnetic field"):
        geomag.earth_field_ned_gauss(GeoOrigin(95.0, 0.0, 0.0), 2026.0)


def test_decimal_year():
    assert geomag.decimal_year(dt.date(2026, 1, 1)) == 2026.0
    assert geomag.decimal_year(dt.date(2026, 7, 2)) == pytest.approx(2026.5, abs=0.003)
