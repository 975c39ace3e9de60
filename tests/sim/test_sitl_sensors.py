"""Sensor synthesis: specific force, rates, field, baro and GPS in NED/FRD from paper-frame truth."""
import numpy as np
import pytest

from rossgc_mav.core import frames
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from sim.plant import Plant
from sim.sensors import FIELDS_UPDATED_ALL, SensorModel, SensorNoise, pressure_hPa_at

FIELD_NED = np.array([0.21523, 0.00771, 0.42741])  # a fixed test field [gauss, NED]


def _truth(vehicle, state, thrusts=None):
    p = Plant(vehicle, initial_state=state, initial_thrusts_N=thrusts, ground_z_m=None)
    return p.truth()


@pytest.fixture
def clean(vehicle):
    return SensorModel(vehicle.gravity_m_s2, noise=SensorNoise.none(), earth_field_ned_gauss=FIELD_NED)


def test_default_field_is_the_world_magnetic_model_at_home(vehicle):
    from rossgc_mav.core import geomag

    s = SensorModel(vehicle.gravity_m_s2, noise=SensorNoise.none())
    np.testing.assert_allclose(s.earth_field_ned, geomag.earth_field_ned_gauss(PX4_SITL_ORIGIN))


def test_level_rest_and_hover_read_minus_g_in_frd(vehicle, clean):
    g = vehicle.gravity_m_s2
    ground = Plant(vehicle).truth()
    hover = _truth(vehicle, [0, 0, 5.0] + [0] * 9, [vehicle.hover_thrust_N] * 4)
    for t in (ground, hover):
        s = clean.imu(t)
        np.testing.assert_allclose(s.accel_frd_m_s2, [0, 0, -g], atol=1e-12)
        np.testing.assert_allclose(s.mag_frd_gauss, FIELD_NED, atol=1e-12)
        assert s.fields_updated == FIELDS_UPDATED_ALL


def test_free_fall_reads_zero_specific_force(vehicle, clean):
    s = clean.imu(_truth(vehicle, [0, 0, 50.0] + [0] * 9))
    np.testing.assert_allclose(s.accel_frd_m_s2, 0, atol=1e-12)


def test_tilted_and_yawed_body(vehicle, clean):
    g = vehicle.gravity_m_s2
    # rolled 0.3 rad with total thrust m g along body z: the accelerometer sees only the thrust
    phi = 0.3
    st = np.zeros(12)
    st[2], st[3] = 5.0, phi
    st[9:12] = [0.1, 0.2, -0.3]  # FLU rates
    T = vehicle.mass_kg * g  # along body z
    s = clean.imu(_truth(vehicle, st, [T / 4] * 4))
    # specific force = thrust / m along body -z (FRD), whatever the attitude
    np.testing.assert_allclose(s.accel_frd_m_s2, [0, 0, -g], atol=1e-9)
    np.testing.assert_allclose(s.gyro_frd_rad_s, [0.1, -0.2, 0.3], atol=1e-12)
    # yaw: paper psi = +90 deg (towards west) is NED yaw -90 deg: body x points west
    st = np.zeros(12)
    st[2], st[5] = 5.0, np.pi / 2
    m = clean.imu(_truth(vehicle, st)).mag_frd_gauss
    np.testing.assert_allclose(m, [-FIELD_NED[1], FIELD_NED[0], FIELD_NED[2]], atol=1e-12)


def test_baro_follows_isa_altitude(vehicle, clean):
    lo = clean.imu(_truth(vehicle, [0, 0, 0.0] + [0] * 9))
    hi = clean.imu(_truth(vehicle, [0, 0, 100.0] + [0] * 9))
    assert lo.abs_pressure_hPa == pytest.approx(pressure_hPa_at(488.0))
    assert hi.pressure_alt_m == pytest.approx(588.0, abs=1e-6)
    assert lo.abs_pressure_hPa - hi.abs_pressure_hPa == pytest.approx(11.4, abs=0.3)  # ~0.114 hPa/m here
    assert lo.temperature_degC - hi.temperature_degC == pytest.approx(0.65)


def test_gps_position_and_velocity(vehicle, clean):
    st = np.zeros(12)
    st[0:3] = [100.0, -50.0, 20.0]  # 100 m north, 50 m east, 20 m up
    st[6:9] = [3.0, 4.0, 1.0]  # north, west, up
    g = clean.gps(_truth(vehicle, st))
    back = PX4_SITL_ORIGIN.to_local(g.lat_degE7 * 1e-7, g.lon_degE7 * 1e-7, g.alt_mm * 1e-3)
    np.testing.assert_allclose(back, st[0:3], atol=0.01)
    assert g.vel_ned_cm_s == (300, -400, -100)
    assert g.vel_cm_s == 500 and g.cog_cdeg == round(np.degrees(np.arctan2(-4, 3)) % 360 * 100)
    assert g.fix_type == 3 and g.eph_cm > 0 and g.epv_cm > 0


def test_ground_truth_quaternion_is_body_frd_to_ned(vehicle, clean):
    st = np.zeros(12)
    st[2:6] = [5.0, 0.2, -0.3, 1.0]
    gt = clean.ground_truth(_truth(vehicle, st))
    _, euler_frd, _, _ = frames.state_to_ned(st)
    np.testing.assert_allclose(frames.euler_from_quat(gt.quaternion), euler_frd, atol=1e-12)
    assert gt.accel_frd_mG[2] == pytest.approx(0, abs=1)  # free fall


def test_noise_is_seeded_and_has_the_configured_spread(vehicle):
    noise = SensorNoise(accel_m_s2=0.1, gyro_rad_s=0.01, mag_gauss=0.003, baro_hPa=0.02,
                        gps_pos_m=0.5, gps_vel_m_s=0.1)
    t = Plant(vehicle).truth()
    a = SensorModel(vehicle.gravity_m_s2, noise=noise, rng=np.random.default_rng(5))
    b = SensorModel(vehicle.gravity_m_s2, noise=noise, rng=np.random.default_rng(5))
    xs = [a.imu(t) for _ in range(3000)]
    assert b.imu(t).accel_frd_m_s2.tolist() == xs[0].accel_frd_m_s2.tolist()
    acc = np.array([x.accel_frd_m_s2 for x in xs])
    np.testing.assert_allclose(acc.std(axis=0), 0.1, rtol=0.1)
    np.testing.assert_allclose(acc.mean(axis=0), [0, 0, -vehicle.gravity_m_s2], atol=0.01)
    np.testing.assert_allclose(np.std([x.gyro_frd_rad_s for x in xs], axis=0), 0.01, rtol=0.1)
    np.testing.assert_allclose(np.std([x.abs_pressure_hPa for x in xs]), 0.02, rtol=0.1)
    north = [PX4_SITL_ORIGIN.to_local(g.lat_degE7 * 1e-7, 8.545594, 488.0)[0]
             for g in (a.gps(t) for _ in range(500))]
    assert np.std(north) == pytest.approx(0.5, rel=0.15)
