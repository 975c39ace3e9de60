"""The small-gain ceiling of a lifted loop (certify.sampled.small_gain_limit): a necessary condition every
schema-2 certificate must meet (a certified L above it would be unsound), and an unstable loop has none."""
import numpy as np
import pytest

from certify.sampled import Timing, small_gain_limit, worst_linear_nn
from rossgc_mav.artifacts.flight_setup import default_vehicle
from rossgc_mav.artifacts.sampled_certificate import load_sampled_certificate
from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.paths import DATA_ROOT
from rossgc_mav.core.vehicle import load_vehicle


@pytest.mark.parametrize("name", ["iris-sampled.json", "iris-sampled-maxL.json", "jmavsim-quad-sampled.json"])
def test_shipped_schema2_certificates_stay_below_the_small_gain_ceiling(name):
    path = DATA_ROOT / "certificates" / name
    cert = load_sampled_certificate(path)
    m = QuadModel.from_vehicle(load_vehicle(default_vehicle(str(path))))
    t = Timing(cert.timing["period_s"], cert.timing["delay_periods"], cert.timing["motor_tau_s"])
    ceiling, w = small_gain_limit(m, cert.nominal_gain, cert.integral_gain, t)
    assert 0 < cert.lipschitz_bound < ceiling
    assert 0 < w <= np.pi


def test_the_ceiling_is_zero_for_a_loop_the_delay_destabilises_and_linear_nns_below_it_are_stable():
    v = load_vehicle(DATA_ROOT / "vehicles" / "iris-codesign.toml")  # the continuous-time co-designed gain
    m = QuadModel.from_vehicle(v)
    assert small_gain_limit(m, nominal_gain(v), None, Timing(0.004, 2, 0.02))[0] == 0.0
    lqi = load_vehicle(DATA_ROOT / "vehicles" / "iris-lqi.toml")
    K, Ki = nominal_gain(lqi), np.asarray(lqi.integral_gain)
    t = Timing(0.004, 2, 0.02)
    ceiling, _ = small_gain_limit(QuadModel.from_vehicle(lqi), K, Ki, t)
    assert worst_linear_nn(QuadModel.from_vehicle(lqi), K, Ki, t, 0.9 * ceiling, restarts=3, iters=60)[0] < 1.0
