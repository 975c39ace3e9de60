"""The SITL plant integrates the project's one model (QuadModel.f) with motors, alpha and ground."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rossgc_mav.core.actuators import command_from_thrust
from sim.plant import AlphaSpec, Plant

Z10 = np.array([0, 0, 10.0, 0, 0, 0, 0, 0, 0, 0, 0, 0])


def _hover_plant(vehicle, **kw):
    p = Plant(vehicle, initial_state=Z10, initial_thrusts_N=[vehicle.hover_thrust_N] * 4, **kw)
    p.set_thrust_targets([vehicle.hover_thrust_N] * 4)
    return p


def test_rk4_trajectory_matches_quadmodel_f(vehicle, model):
    s0 = np.array([1.0, -0.5, 20.0, 0.3, -0.2, 0.5, 1.0, -2.0, 0.5, 0.8, -0.6, 0.4])
    u = np.array([3.0, 4.5, 3.5, 4.0])
    a = np.array([0.04, -0.03, 0.02, -0.05])
    p = Plant(vehicle, rate_hz=1000, alpha=AlphaSpec("fixed", tuple(a)), motor_lag=False,
              initial_state=s0, initial_thrusts_N=u)
    p.set_thrust_targets(u)
    p.advance(500)
    ref = solve_ivp(lambda t, s: model.f(s, u, a), (0, 0.5), s0, rtol=1e-11, atol=1e-11).y[:, -1]
    np.testing.assert_allclose(p.truth().state, ref, atol=1e-8)
    assert p.truth().time_s == pytest.approx(0.5)


def test_alpha_model_override_is_used(vehicle, model):
    a = (0.05, 0.0, 0.0, 0.0)
    total = _hover_plant(vehicle, alpha=AlphaSpec("fixed", a), alpha_model="total")
    dev = _hover_plant(vehicle, alpha=AlphaSpec("fixed", a))  # iris: thrust_deviation
    g = vehicle.gravity_m_s2
    assert total.truth().accel_m_s2[2] == pytest.approx(0.05 * g, rel=1e-9)
    assert dev.truth().accel_m_s2[2] == pytest.approx(0.0, abs=1e-12)


def test_hover_command_is_an_equilibrium(vehicle):
    p = Plant(vehicle, initial_state=Z10)  # motors start at 0 N: spin-up then hold
    p.set_controls(np.r_[command_from_thrust(vehicle, [vehicle.hover_thrust_N] * 4), np.zeros(12)])
    p.advance(3000)
    t = p.truth()
    np.testing.assert_allclose(t.thrusts_N, vehicle.hover_thrust_N, rtol=1e-9)
    np.testing.assert_allclose(t.state[[0, 1, 3, 4, 5, 9, 10, 11]], 0, atol=1e-9)
    k = vehicle.drag_N_s_m[2] / vehicle.mass_kg
    np.testing.assert_allclose(t.accel_m_s2, [0, 0, -k * t.state[8]], atol=1e-9)  # thrust = weight: drag only
    # the sink during the 20 ms spin-up decays through drag only: small, nonzero
    assert 9.5 < t.state[2] < 10.0 and t.state[8] < 0


def test_motor_lag_is_first_order(vehicle):
    p = Plant(vehicle, initial_state=Z10)
    p.set_thrust_targets([4.0] * 4)
    n = round(vehicle.motor_time_constant_s / p.dt_s)  # one time constant
    p.advance(n)
    np.testing.assert_allclose(p.truth().thrusts_N, 4.0 * (1 - np.exp(-1)), rtol=1e-9)
    no_lag = Plant(vehicle, initial_state=Z10, motor_lag=False)
    no_lag.set_thrust_targets([4.0] * 4)
    no_lag.step()
    np.testing.assert_allclose(no_lag.truth().thrusts_N, 4.0)


def test_free_fall_then_ground_stops_it(vehicle):
    p = Plant(vehicle, initial_state=Z10)
    p.advance(500)
    t = p.truth()
    m, g, D = vehicle.mass_kg, vehicle.gravity_m_s2, vehicle.drag_N_s_m[2]
    k = D / m  # linear drag: vz = -(g/k)(1 - e^{-kt})
    assert t.state[8] == pytest.approx(-(g / k) * (1 - np.exp(-k * 0.5)), rel=1e-8)
    assert t.accel_m_s2[2] == pytest.approx(-g - k * t.state[8], rel=1e-8)
    p.advance(2500)
    t = p.truth()
    assert t.landed and t.state[2] == 0.0
    np.testing.assert_allclose(t.state[6:12], 0)
    np.testing.assert_allclose(t.accel_m_s2, 0)


def test_take_off_and_landing_from_the_ground(vehicle):
    p = Plant(vehicle)  # z = 0: on the ground
    assert p.truth().landed
    p.set_thrust_targets([0.9 * vehicle.hover_thrust_N] * 4)  # not enough to lift
    p.advance(500)
    assert p.truth().landed and p.truth().state[2] == 0.0
    p.set_thrust_targets([1.2 * vehicle.hover_thrust_N] * 4)
    p.advance(1000)
    up = p.truth()
    assert not up.landed and up.state[2] > 0.5 and up.state[8] > 0
    p.set_thrust_targets([0.5 * vehicle.hover_thrust_N] * 4)
    p.advance(5000)
    assert p.truth().landed and p.truth().state[2] == 0.0


def test_random_alpha_is_drawn_per_step_inside_the_box(vehicle):
    p = _hover_plant(vehicle, alpha=AlphaSpec("random"), rng=np.random.default_rng(1))
    draws = []
    for _ in range(200):
        p.step()
        draws.append(p.truth().alpha)
    draws = np.array(draws)
    assert np.all(draws >= np.array(vehicle.alpha_lower)) and np.all(draws <= np.array(vehicle.alpha_upper))
    assert len(np.unique(draws[:, 0])) == 200
    assert np.all(draws.std(axis=0) > 0.2 * (np.array(vehicle.alpha_upper) - vehicle.alpha_lower) / np.sqrt(12))
    # thrust_deviation keeps hover an equilibrium whatever alpha is
    np.testing.assert_allclose(p.truth().state, Z10, atol=1e-12)
    same = _hover_plant(vehicle, alpha=AlphaSpec("random"), rng=np.random.default_rng(1))
    same.advance(200)
    np.testing.assert_array_equal(same.truth().alpha, draws[-1])


def test_torque_free_tumble_conserves_rotational_energy_and_loses_mechanical(vehicle):
    s0 = np.array([0, 0, 200.0, 0.1, 0.2, 0.3, 3.0, -1.0, 2.0, 2.0, -1.5, 1.0])
    p = Plant(vehicle, initial_state=s0)  # motors off: gravity, drag and gyroscopic coupling only
    I, m, g = vehicle.inertia, vehicle.mass_kg, vehicle.gravity_m_s2
    rot, mech = [], []
    for _ in range(40):
        p.advance(50)
        s = p.truth().state
        rot.append(0.5 * np.sum(I * s[9:12] ** 2))
        mech.append(m * g * s[2] + 0.5 * m * np.sum(s[6:9] ** 2))
    np.testing.assert_allclose(rot, rot[0], rtol=1e-9)
    assert rot[0] == pytest.approx(0.5 * np.sum(I * s0[9:12] ** 2), rel=1e-9)
    assert np.all(np.diff(mech) < 0)  # drag dissipates


def test_controls_follow_output_channels_and_are_sanitised(vehicle):
    p = Plant(vehicle, initial_state=Z10, motor_lag=False)
    controls = np.zeros(16)
    controls[[m.output for m in vehicle.motors]] = [0.5, 2.0, np.nan, -1.0]
    p.set_controls(controls)
    p.step()
    np.testing.assert_allclose(p.truth().thrusts_N, [0.25 * vehicle.max_thrust_N, vehicle.max_thrust_N, 0, 0])
    with pytest.raises(ValueError, match="channels"):
        p.set_controls([0.5, 0.5])


@pytest.mark.parametrize("kw, match", [
    (dict(rate_hz=400), "below the minimum"),
    (dict(initial_state=[0, 0, -1.0] + [0] * 9), "below the ground"),
    (dict(initial_state=[0] * 11), "12 finite"),
    (dict(alpha_model="bogus"), "alpha model"),
])
def test_bad_configuration_is_refused(vehicle, kw, match):
    with pytest.raises(ValueError, match=match):
        Plant(vehicle, **kw)


@pytest.mark.parametrize("text, mode, value", [
    ("random", "random", None), ("off", "off", None), ("fixed:0.01,-0.02,0,0.05", "fixed", (0.01, -0.02, 0, 0.05)),
])
def test_alpha_spec_parses_cli_forms(text, mode, value):
    a = AlphaSpec.parse(text)
    assert (a.mode, a.value) == (mode, value)


@pytest.mark.parametrize("text", ["fixed:1,2,3", "fixed:a,b,c,d", "sometimes", "fixed:nan,0,0,0"])
def test_alpha_spec_rejects_bad_forms(text):
    with pytest.raises(ValueError, match="alpha"):
        AlphaSpec.parse(text)
