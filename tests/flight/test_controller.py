import numpy as np
import pytest

from rossgc_mav.flight.controller import DESCEND_FRACTION, Controller, deviation, heading_rotation

from rossgc_mav.core.actuators import command_from_thrust, thrust_from_command
from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import parse_vehicle


def _vehicle_variant(*edits: tuple[str, str]):
    raw = DEFAULT_VEHICLE.read_text()
    for old, new in edits:
        assert old in raw
        raw = raw.replace(old, new)
    return parse_vehicle(raw.encode(), "variant.toml")


def test_zero_deviation_gives_hover_on_the_right_channels(model, vehicle):
    c = Controller(model, nominal_gain(vehicle))
    ref = np.r_[1.0, -2.0, 3.0, 0, 0, 0.5, np.zeros(6)]
    out = c.step(0.0, deviation(ref, ref), use_nn=False)
    np.testing.assert_allclose(out.thrust_N, vehicle.hover_thrust_N)
    np.testing.assert_allclose(out.motor_cmd, np.sqrt(vehicle.hover_thrust_N / vehicle.max_thrust_N))
    np.testing.assert_allclose(out.controls[:4], out.motor_cmd)
    assert not out.controls[4:].any() and not out.saturated


def test_pd_part_is_the_models_nominal_law(model, vehicle):
    K = nominal_gain(vehicle)
    c = Controller(model, K)
    rng = np.random.default_rng(3)
    for _ in range(5):
        est, ref = rng.normal(scale=0.3, size=12), rng.normal(scale=0.3, size=12)
        ref[5] = est[5] - 0.2  # no wrap in play
        s = deviation(est, ref)
        out = c.step(0.0, s, use_nn=False)
        np.testing.assert_allclose(model.hover_thrust + out.u_pd_N, model.nominal_thrusts(s, K))
        # the allocated wrench is hover + K s
        np.testing.assert_allclose(model.M @ out.thrust_N, model.hover_wrench + K @ s, atol=1e-12)


def test_deviation_is_in_the_reference_heading_frame():
    """Rotating the whole situation about the vertical axis (positions, velocities, yaws) leaves s as
    it is at reference yaw 0: the gain made at yaw 0 holds at every heading."""
    rng = np.random.default_rng(4)
    est, ref = rng.normal(scale=0.3, size=12), rng.normal(scale=0.3, size=12)
    ref[5] = 0.0
    s0 = deviation(est, ref)
    for yaw in (0.7, np.pi / 2, -2.5):
        R = heading_rotation(yaw).T  # heading -> world: turn the situation by +yaw
        turned_est, turned_ref = est.copy(), ref.copy()
        for x in (turned_est, turned_ref):
            x[0:3], x[6:9] = R @ x[0:3], R @ x[6:9]
            x[5] += yaw
        np.testing.assert_allclose(deviation(turned_est, turned_ref), s0, atol=1e-12)
    east = np.zeros(12)
    east[1] = -1.0  # 1 m east of a reference that faces west (yaw +90 deg): 1 m behind it
    ref_west = np.zeros(12)
    ref_west[5] = np.pi / 2
    np.testing.assert_allclose(deviation(east, ref_west)[0:2], [-1.0, 0.0], atol=1e-12)


def test_yaw_error_is_wrapped():
    est, ref = np.zeros(12), np.zeros(12)
    est[5], ref[5] = np.pi - 0.01, -np.pi + 0.01
    assert deviation(est, ref)[5] == pytest.approx(-0.02)


def test_policy_added_only_when_engaged_and_broken_output_dropped(model, vehicle):
    K = nominal_gain(vehicle)
    c = Controller(model, K, policy=lambda s: np.array([0.1, -0.1, 0.2, 0.0]) + 0 * s[:4])
    z = np.zeros(12)
    on, off = c.step(0.0, deviation(z, z), use_nn=True), c.step(0.0, deviation(z, z), use_nn=False)
    np.testing.assert_allclose(on.thrust_N - off.thrust_N, [0.1, -0.1, 0.2, 0.0])
    np.testing.assert_allclose(off.u_nn_N, 0)
    bad = Controller(model, K, policy=lambda s: np.full(4, np.nan))
    np.testing.assert_allclose(bad.step(0.0, deviation(z, z), use_nn=True).thrust_N, vehicle.hover_thrust_N)


def test_saturation_and_thrust_curve_inverse(model, vehicle):
    c = Controller(model, nominal_gain(vehicle))
    est = np.zeros(12)
    est[2] = -200.0  # far below the reference: asks for more than max thrust
    out = c.step(0.0, deviation(est, np.zeros(12)), use_nn=False)
    assert out.saturated
    np.testing.assert_allclose(out.thrust_N, vehicle.max_thrust_N)
    np.testing.assert_allclose(out.motor_cmd, 1.0)
    T = np.linspace(vehicle.min_thrust_N, vehicle.max_thrust_N, 7)
    np.testing.assert_allclose(thrust_from_command(vehicle, command_from_thrust(vehicle, T)), T)


def test_nonfinite_estimate_descends_below_hover_and_leaves_the_integrator(model, vehicle):
    """A NaN in the deviation: every rotor at DESCEND_FRACTION of hover (never NaN, never hover),
    the integrator untouched; descend() gives the same command for any s."""
    Ki = np.zeros((4, 4))
    Ki[0, 2] = -0.5  # collective thrust per integrated height error [N / (m s)]
    c = Controller(model, nominal_gain(vehicle), Ki=Ki)
    est = np.zeros(12)
    est[2] = 1.0
    c.step(0.0, deviation(est, np.zeros(12)), use_nn=False)
    iota = c.iota.copy()
    assert np.abs(iota).max() > 0
    est[0] = np.nan
    out = c.step(0.004, deviation(est, np.zeros(12)), use_nn=False)
    assert np.all(np.isfinite(out.controls)) and not out.saturated
    np.testing.assert_allclose(out.thrust_N, DESCEND_FRACTION * model.hover_thrust)
    assert out.thrust_N.sum() < 0.95 * model.hover_thrust.sum()
    np.testing.assert_array_equal(c.iota, iota)
    np.testing.assert_allclose(out.motor_cmd, command_from_thrust(vehicle, DESCEND_FRACTION * model.hover_thrust))
    np.testing.assert_array_equal(out.controls[[m.output for m in vehicle.motors]], out.motor_cmd)
    far = c.descend(0.008, np.full(12, 5.0))
    np.testing.assert_array_equal(far.thrust_N, out.thrust_N)
    np.testing.assert_array_equal(c.iota, iota)


def test_output_index_and_linear_curve_come_from_the_vehicle_file():
    v = _vehicle_variant(("output = 0", "output = 7"), ('thrust_curve = "quadratic"', 'thrust_curve = "linear"'))
    m = QuadModel.from_vehicle(v)
    est = np.zeros(12)
    est[3] = 0.1  # roll right of the reference: motors differ
    out = Controller(m, nominal_gain(v)).step(0.0, deviation(est, np.zeros(12)), use_nn=False)
    assert out.controls[0] == 0.0
    assert out.controls[7] == pytest.approx(out.thrust_N[0] / v.max_thrust_N)
    np.testing.assert_allclose(out.controls[[7, 1, 2, 3]], out.motor_cmd)


def test_bad_gain_shape_is_rejected(model):
    with pytest.raises(ValueError, match=r"\(4, 12\)"):
        Controller(model, np.zeros((12, 4)))
