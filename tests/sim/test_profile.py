"""The SITL's imperfections (sim/profile.py) on the plant and the sensors, without sockets: wind,
compliant ground felt by the accelerometer, tipping, the magnetic offset, IMU/baro drift, and
the ideal profile adding none of them."""
import dataclasses
import math

import numpy as np
import pytest

from rossgc_mav.core import frames, geomag
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from sim.contact import GroundContact
from sim.plant import Plant
from sim.profile import IDEAL, MAG_OFFSET_RANGE_DEG, PROFILES, REALISTIC, SimProfile, sim_streams
from sim.px4_sim import Px4Sim
from sim.sensor_errors import SensorDrift, SensorErrors, rotate_declination
from sim.sensors import SensorModel, SensorNoise, pressure_hPa_at
from sim.wind import Wind, WindSpec

PERIOD = 4  # physics steps per 4 ms sensor period at 1000 Hz
Z10 = [0, 0, 10.0] + [0] * 9


@pytest.fixture
def make_sim(vehicle):
    sims = []

    def make(**kw):
        kw.setdefault("noise", SensorNoise.none())
        sims.append(Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), **kw))
        return sims[-1]

    yield make
    for s in sims:
        s.close()


def _specific_force_flu(sensors, truth):
    """(3,) specific force [m/s^2] on body FLU axes, from the HIL_SENSOR sample (FRD)."""
    return frames.FLIP * sensors.imu(truth).accel_frd_m_s2


# --- the ideal profile: today's plant and sensors -----------------------------------------------------
def test_ideal_is_the_library_default_and_adds_nothing(make_sim, vehicle):
    sim = make_sim(seed=4)
    assert sim.plant.wind is None and sim.plant.contact is None and sim.sensors.drift is None
    assert sim.actuation_delay_periods == 0 and sim.gps_delay_periods == 0
    np.testing.assert_array_equal(sim.sensors.earth_field_ned, geomag.earth_field_ned_gauss(PX4_SITL_ORIGIN))
    assert PROFILES["ideal"] is IDEAL and IDEAL == SimProfile("ideal")


def test_ideal_draws_what_the_plain_parts_draw(make_sim, vehicle):
    """for_vehicle(profile=IDEAL) = Plant + SensorModel seeded as before the profiles existed."""
    from sim.plant import AlphaSpec

    sim = make_sim(seed=9, alpha=AlphaSpec("random"), noise=SensorNoise())
    plant_ss, sensor_ss = np.random.SeedSequence(9).spawn(2)
    plant = Plant(vehicle, alpha=AlphaSpec("random"), rng=np.random.default_rng(plant_ss))
    sensors = SensorModel(vehicle.gravity_m_s2, rng=np.random.default_rng(sensor_ss))
    for p in (sim.plant, plant):
        p.set_thrust_targets([1.1 * vehicle.hover_thrust_N] * 4)
    for _ in range(300):
        for p in (sim.plant, plant):
            p.advance(PERIOD)
        a, b = sim.sensors.imu(sim.plant.truth()), sensors.imu(plant.truth())
        assert a.accel_frd_m_s2.tolist() == b.accel_frd_m_s2.tolist() and a.abs_pressure_hPa == b.abs_pressure_hPa
    np.testing.assert_array_equal(sim.plant.truth().state, plant.truth().state)
    assert sim.plant.truth().state[2] > 0.1  # it flew


def test_streams_keep_the_plant_and_sensor_draws_of_two(vehicle):
    old = [np.random.default_rng(s).random(3) for s in np.random.SeedSequence(5).spawn(2)]
    new = sim_streams(5)
    np.testing.assert_array_equal(new["plant"].random(3), old[0])
    np.testing.assert_array_equal(new["sensors"].random(3), old[1])


# --- wind -------------------------------------------------------------------------------------------
def _hover(vehicle, wind=None, **kw):
    p = Plant(vehicle, initial_state=Z10, initial_thrusts_N=[vehicle.hover_thrust_N] * 4, wind=wind, **kw)
    p.set_thrust_targets([vehicle.hover_thrust_N] * 4)
    return p


def test_wind_pushes_a_hovering_vehicle_downwind_reproducibly(vehicle):
    spec = WindSpec(mean_m_s=3.0, from_deg=0.0, gust_m_s=0.5, gust_time_s=1.0)  # from the north
    runs = [_hover(vehicle, Wind(spec, np.random.default_rng(s))) for s in (1, 1, 2)]
    still = _hover(vehicle)
    for _ in range(1250):  # 5 s, the wind held over each 4 ms period as the simulator holds it
        for p in runs + [still]:
            p.advance(PERIOD)
    a, b, c = (p.truth().state for p in runs)
    np.testing.assert_array_equal(a, b)  # seeded
    assert not np.array_equal(a, c)  # the gusts differ by seed
    # blowing south (NWU -x) through the drag, tau = m / D = 6 s: x = -w (t - tau (1 - e^(-t/tau))) = -4.8 m
    assert -6.0 < a[0] < -3.5 and a[6] < -1.0 and abs(a[1]) < 1.5
    np.testing.assert_allclose(still.truth().state, Z10, atol=1e-9)  # still air: hover holds


def test_wind_direction_is_drawn_from_the_seed_and_gusts_have_their_spread():
    spec = WindSpec(mean_m_s=2.0, gust_m_s=0.5, gust_time_s=0.5)
    w1, w2 = Wind(spec, np.random.default_rng(3)), Wind(spec, np.random.default_rng(4))
    assert np.linalg.norm(w1.mean_nwu_m_s) == pytest.approx(2.0) and w1.mean_nwu_m_s[2] == 0.0
    assert not np.allclose(w1.mean_nwu_m_s, w2.mean_nwu_m_s)
    g = np.array([w1.advance(0.004) for _ in range(50_000)]) - w1.mean_nwu_m_s  # 200 s, 400 correlation times
    np.testing.assert_allclose(g.std(axis=0), [0.5, 0.5, 0.25], rtol=0.15)  # vertical: half
    lag = round(0.5 / 0.004)  # one correlation time: e^-1
    r = np.mean(g[lag:, 0] * g[:-lag, 0]) / g[:, 0].var()
    assert r == pytest.approx(math.exp(-1), abs=0.12)


@pytest.mark.parametrize("kw", [dict(mean_m_s=-1.0), dict(gust_m_s=math.nan), dict(gust_time_s=0.0),
                                dict(from_deg=math.inf)])
def test_bad_wind_is_refused(kw):
    with pytest.raises(ValueError, match="wind"):
        WindSpec(**kw)


# --- ground contact as a force ----------------------------------------------------------------------
def _drop(vehicle, contact, height_m=0.3, periods=500):
    """Motors off from height_m; (truth per period, specific force FLU per period)."""
    p = Plant(vehicle, initial_state=[0, 0, height_m] + [0] * 9, contact=contact)
    clean = SensorModel(vehicle.gravity_m_s2, noise=SensorNoise.none())
    rows = []
    for _ in range(periods):
        p.advance(PERIOD)
        t = p.truth()
        rows.append((t, _specific_force_flu(clean, t)))
    return rows


def test_touchdown_shows_in_the_accelerometer_and_integrates_to_rest(vehicle):
    g, dt = vehicle.gravity_m_s2, 0.004
    rows = _drop(vehicle, GroundContact())
    f = np.array([sf for _, sf in rows])
    z = np.array([t.state[2] for t, _ in rows])
    leg_m = -GroundContact().feet_body_flu_m(vehicle)[0, 2]
    touch = int(np.argmax(z < leg_m))  # the first period ending with the feet down
    # falling: free fall (zero specific force, drag aside); the samples of the contact carry the stop
    assert np.abs(f[: touch - 1, 2]).max() < 0.5
    assert f[touch: touch + 15, 2].max() > 3 * g and f[:, 2].max() < 16 * g  # hard, but not past an IMU's range
    # an estimator integrating these samples comes to rest where the truth does
    v = np.cumsum(f[:, 2] - g) * dt
    assert abs(v[-1]) < 1e-6 and abs(0.3 + np.sum(v) * dt - z[-1]) < 0.005
    # resting: specific force +g up (FLU), level, on the ground
    last, sf = rows[-1]
    np.testing.assert_allclose(sf, [0, 0, g], atol=1e-6)
    assert last.landed and abs(last.state[2]) < 1e-6 and np.abs(last.state[3:12]).max() < 1e-6


def test_the_rigid_ideal_ground_hides_the_stop_from_the_accelerometer(vehicle):
    """What the compliant ground fixes: the ideal plant stops the body without a force."""
    g, dt = vehicle.gravity_m_s2, 0.004
    f = np.array([sf for _, sf in _drop(vehicle, None)])
    v = np.cumsum(f[:, 2] - g) * dt
    assert f[:, 2].max() < 1.01 * g and v[-1] < -2.0  # integrated: still falling at 2.4 m/s


def test_resting_on_the_ground_from_the_start_is_an_equilibrium(vehicle):
    p = Plant(vehicle, contact=GroundContact())  # z = 0, motors off
    clean = SensorModel(vehicle.gravity_m_s2, noise=SensorNoise.none())
    t0 = p.truth()
    np.testing.assert_allclose(_specific_force_flu(clean, t0), [0, 0, vehicle.gravity_m_s2], atol=1e-9)
    p.advance(2000)
    t = p.truth()
    assert t0.landed and t.landed and np.abs(t.state).max() < 1e-9
    np.testing.assert_allclose(_specific_force_flu(clean, t), [0, 0, vehicle.gravity_m_s2], atol=1e-9)


def test_an_uneven_push_on_the_ground_tips_the_vehicle(vehicle):
    right = [m.output for m in vehicle.motors if math.sin(math.radians(m.angle_deg)) < 0]  # FLU y < 0
    controls = np.zeros(16)
    controls[right] = 1.0
    tipped, rigid = Plant(vehicle, contact=GroundContact()), Plant(vehicle)
    for p in (tipped, rigid):
        p.set_controls(controls)
        p.advance(500)
    assert tipped.truth().state[3] < -0.3  # right side up: rolling left, about the left feet
    assert np.all(rigid.truth().state == 0.0)  # the rigid ground keeps it level, hiding the torque


def test_take_off_and_landing_on_the_compliant_ground(vehicle):
    p = Plant(vehicle, contact=GroundContact())
    p.set_thrust_targets([0.9 * vehicle.hover_thrust_N] * 4)  # not enough to lift
    p.advance(500)
    assert p.truth().landed and abs(p.truth().state[2]) < 0.01
    p.set_thrust_targets([1.2 * vehicle.hover_thrust_N] * 4)
    p.advance(1000)
    assert not p.truth().landed and p.truth().state[2] > 0.5
    p.set_thrust_targets([0.8 * vehicle.hover_thrust_N] * 4)
    p.advance(6000)
    assert p.truth().landed and abs(p.truth().state[2]) < 0.01


# --- magnetic field, IMU and barometer drift ----------------------------------------------------------
def test_the_field_is_rotated_off_the_model_by_the_set_declination(make_sim):
    wmm = geomag.declination_rad(PX4_SITL_ORIGIN)
    sim = make_sim(profile=dataclasses.replace(IDEAL, mag_offset_deg=1.5))
    m = sim.sensors.imu(sim.plant.truth()).mag_frd_gauss  # level, yaw 0: body axes = NED
    assert math.degrees(math.atan2(m[1], m[0]) - wmm) == pytest.approx(1.5, abs=1e-9)
    np.testing.assert_allclose(np.linalg.norm(m), np.linalg.norm(geomag.earth_field_ned_gauss(PX4_SITL_ORIGIN)))


def test_the_realistic_field_offset_is_drawn_from_the_seed(make_sim):
    wmm = geomag.declination_rad(PX4_SITL_ORIGIN)

    def offset_deg(seed):
        n, e, _ = make_sim(profile=REALISTIC, seed=seed).sensors.earth_field_ned
        return math.degrees(math.atan2(e, n) - wmm)

    offsets = [offset_deg(s) for s in (1, 2, 3, 4, 1)]
    assert all(MAG_OFFSET_RANGE_DEG[0] <= abs(o) <= MAG_OFFSET_RANGE_DEG[1] for o in offsets)
    assert offsets[0] == offsets[-1] and len(set(offsets)) == 4


def test_rotate_declination_keeps_strength_and_dip():
    f = np.array([0.2, 0.01, 0.43])
    r = rotate_declination(f, math.radians(2.0))
    assert math.degrees(math.atan2(r[1], r[0]) - math.atan2(f[1], f[0])) == pytest.approx(2.0)
    assert r[2] == f[2] and np.linalg.norm(r) == pytest.approx(np.linalg.norm(f))


def test_realistic_sensors_carry_biases_that_wander_and_ideal_ones_none(make_sim, vehicle):
    g = vehicle.gravity_m_s2
    real, ideal = make_sim(profile=REALISTIC, seed=2), make_sim(seed=2)
    rest = real.plant.truth()
    for sim, biased in ((real, True), (ideal, False)):
        s0 = sim.sensors.imu(rest)
        accel_bias = s0.accel_frd_m_s2 - [0, 0, -g]
        baro_bias = s0.abs_pressure_hPa - pressure_hPa_at(PX4_SITL_ORIGIN.alt_m)
        if not biased:
            assert np.all(accel_bias == 0) and np.all(s0.gyro_frd_rad_s == 0) and baro_bias == 0
            continue
        e = SensorErrors()
        assert 0 < np.abs(accel_bias).max() < 5 * e.accel_bias_m_s2
        assert 0 < np.abs(s0.gyro_frd_rad_s).max() < 5 * e.gyro_bias_rad_s and 0 < abs(baro_bias) < 5 * e.baro_offset_hPa
        later = sim.sensors.imu(dataclasses.replace(rest, time_s=600.0))  # ten minutes on: the walk moved them
        assert np.all(later.gyro_frd_rad_s != s0.gyro_frd_rad_s) and later.abs_pressure_hPa != s0.abs_pressure_hPa


def test_drift_walks_with_the_configured_density_and_is_seeded():
    e = SensorErrors(gyro_bias_rad_s=0.0, accel_bias_m_s2=0.0, baro_offset_hPa=0.0)
    ends = np.array([_walk_to(SensorDrift(e, np.random.default_rng(s)), 100.0) for s in range(400)])
    np.testing.assert_allclose(ends[:, 3:6].std(), e.gyro_walk_rad_s_per_sqrt_s * 10.0, rtol=0.1)
    np.testing.assert_allclose(ends[:, 9].std(), e.baro_walk_hPa_per_sqrt_s * 10.0, rtol=0.15)
    assert np.all(ends[:, 6:9] == 0)  # no magnetometer drift
    np.testing.assert_array_equal(_walk_to(SensorDrift(e, np.random.default_rng(7)), 5.0),
                                  _walk_to(SensorDrift(e, np.random.default_rng(7)), 5.0))


def _walk_to(drift, t_end_s, dt=1.0):
    for t in np.arange(0.0, t_end_s + dt / 2, dt):
        out = drift.at(float(t))
    return out


# --- the profile's own checks --------------------------------------------------------------------------
@pytest.mark.parametrize("kw, match", [
    (dict(actuation_delay_periods=-1), "actuation_delay_periods"), (dict(actuation_delay_periods=1.5), "actuation"),
    (dict(gps_delay_s=2.0), "gps_delay_s"), (dict(mag_offset_deg=math.nan), "mag_offset_deg"),
])
def test_bad_profile_values_are_named(kw, match):
    with pytest.raises(ValueError, match=match):
        SimProfile(**kw)


def test_realistic_delay_defaults_to_the_vehicles_timing(vehicle):
    assert REALISTIC.actuation_delay_s(vehicle) == pytest.approx(2 * 0.004)
    slow = dataclasses.replace(vehicle, control_period_s=0.008, actuation_delay_periods=3)
    assert REALISTIC.actuation_delay_s(slow) == pytest.approx(0.024)
    assert dataclasses.replace(REALISTIC, actuation_delay_periods=1).actuation_delay_s(slow) == pytest.approx(0.008)


def test_realistic_is_reproducible_by_seed(make_sim, vehicle):
    def run(seed):
        sim = make_sim(profile=REALISTIC, seed=seed, noise=SensorNoise())
        sim.plant.set_thrust_targets([1.05 * vehicle.hover_thrust_N] * 4)
        rows = []
        for _ in range(500):
            sim.plant.advance(PERIOD)
            rows.append(np.r_[sim.plant.truth().state, sim.sensors.imu(sim.plant.truth()).accel_frd_m_s2])
        return np.array(rows)

    a, b, c = run(11), run(11), run(12)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
