"""The estimators on the real measurement chain, without sockets (tests/flight/estimation_chain.py),
flown by the controller on truth. What real simulators do to the measurements:
test_estimator_realism.py."""
import numpy as np
import pytest
from estimation_chain import DT, REF, Chain, declination, errors

from rossgc_mav.core.frames import state_to_ned
from rossgc_mav.flight.estimation.estimators import make_estimator
from rossgc_mav.flight.estimation.ins_ekf import InsEkf
from rossgc_mav.flight.estimation.state_kf import StateKf
from rossgc_mav.flight.messages import GpsMeasurement


def test_ins_ekf_tracks_a_manoeuvre(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors))
    rows = ch.fly(ekf, 8.0)
    # unhealthy at first: the first fix (sent before the first IMU sample) is fused at once, the attitude
    # has not converged yet
    assert not rows[1][1].healthy and "attitude std" in rows[1][1].reason
    assert all(est.healthy for tr, est in rows if tr.time_s >= 0.5)
    err = errors(rows, 1.0)
    assert err[0:3].max() < 0.08  # m
    assert err[3:6].max() < 0.02  # rad
    assert err[6:9].max() < 0.08  # m/s
    assert err[9:12].max() < 0.05  # rad/s (gyro noise 5 mrad/s)
    assert np.abs(rows[-1][0].state[:3] - REF[:3]).max() > 0.2  # it was still moving: not a hover test
    cov = rows[-1][1].cov_diag
    assert np.all(cov > 0) and np.sqrt(cov[0:3]).max() < 0.5


def test_magnetometer_sets_yaw_through_thedeclination(vehicle, model):
    ch = Chain(vehicle, model)
    wrong = 0.2
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors) + wrong)
    err = errors(ch.fly(ekf, 3.0), 1.0)
    # a declination 0.2 rad off is a heading 0.2 rad off (yaw NWU = -heading NED)
    assert err[5] == pytest.approx(wrong, abs=0.03)


def test_gps_gap_turns_unhealthy_and_recovers(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors))
    rows = ch.fly(ekf, 4.0, gps_off=(1.0, 2.5))
    by_t = {round(tr.time_s, 3): est for tr, est in rows}
    assert by_t[0.9].healthy
    assert not by_t[2.0].healthy and "GPS" in by_t[2.0].reason and by_t[2.0].age_s > 0.5
    assert by_t[3.5].healthy
    assert errors(rows, 3.0)[0:3].max() < 0.1


def test_gps_outlier_is_gated(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors))
    rows = ch.fly(ekf, 2.0)
    truth, before = rows[-1]
    ekf.on_gps(GpsMeasurement(t_s=ekf.t_s, pos_m=truth.state[0:3] + [30.0, 0, 0], vel_m_s=truth.state[6:9],
                              pos_std_m=(0.3, 0.4)))
    after = ekf.estimate(ekf.t_s)
    assert ekf.counters.rejected == 1
    np.testing.assert_allclose(after.state[:3], before.state[:3], atol=1e-9)


def test_state_kf_predicts_between_50_hz_state_messages(vehicle, model):
    ch = Chain(vehicle, model)
    kf = make_estimator("state", gravity_m_s2=vehicle.gravity_m_s2)
    assert isinstance(kf, StateKf)
    rows = ch.fly(kf, 4.0, state_every=5)  # GPS too: a PX4-protocol peer (baro in HIL_SENSOR) is checked
    assert all(est.healthy for tr, est in rows if tr.time_s >= 0.1)
    err = errors(rows, 0.5)
    assert err[0:3].max() < 0.03 and err[3:6].max() < 0.01 and err[6:9].max() < 0.05
    assert max(est.age_s for _, est in rows[100:]) == pytest.approx(4 * DT, abs=1e-6)
    assert not kf.estimate(rows[-1][0].time_s + 0.5).healthy


def test_state_kf_fuses_partial_attitude_and_local_position(vehicle, model):
    ch = Chain(vehicle, model)
    ch.plant.advance(500)  # let it move
    kf = StateKf()
    truth = ch.plant.truth()
    pos, eul, vel, rates = state_to_ned(truth.state)
    ms = round(truth.time_s * 1e3)
    for msg in (ch.mav.attitude_encode(ms, *map(float, eul), *map(float, rates)),
                ch.mav.local_position_ned_encode(ms, *map(float, pos), *map(float, vel))):
        kf.on_state(ch.decoder.decode(msg).data)
    est = kf.estimate(truth.time_s)
    np.testing.assert_allclose(est.state, truth.state, atol=1e-5)


def test_nothing_received_is_unhealthy(vehicle):
    for est in (InsEkf(vehicle.gravity_m_s2), StateKf()):
        e = est.estimate(1.0)
        assert not e.healthy and e.reason and not np.isfinite(e.state).any()
    with pytest.raises(ValueError, match="sensors"):
        make_estimator("camera", gravity_m_s2=9.8)


def test_ins_ekf_starts_over_after_a_long_imu_gap(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors))
    ch.fly(ekf, 1.0)
    assert ekf.estimate(ekf.t_s).healthy
    ch.plant.advance(2 * 500)  # 2 s without a single message
    rows = ch.fly(ekf, 1.0)
    assert ekf.counters.restarts == 1
    # the link's decoder holds the first sample after the jump until the next one confirms it
    assert not rows[1][1].healthy and "GPS" in rows[1][1].reason
    assert rows[-1][1].healthy
    assert errors(rows[-50:], 0.0)[0:3].max() < 0.1


@pytest.mark.parametrize("source", ["sensors", "state"])
def test_filters_start_over_when_the_clock_is_reset(vehicle, model, source):
    first = Chain(vehicle, model)
    est = make_estimator(source, gravity_m_s2=vehicle.gravity_m_s2, mag_declination_rad=declination(first.sensors))
    kw = {"state_every": 5} if source == "state" else {}
    first.fly(est, 2.0, **kw)
    rows = Chain(vehicle, model, seed=5).fly(est, 2.0, **kw)  # a new simulator run: time starts at 0 again
    assert est.counters.restarts == 1
    assert rows[-1][1].healthy and rows[-1][1].t_s < 2.0
    assert errors(rows[-50:], 0.0)[0:3].max() < 0.1


def test_unknown_declination_waits_for_it(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=None)
    rows = ch.fly(ekf, 0.2)
    assert not rows[-1][1].healthy and "declination" in rows[-1][1].reason and ekf.t_s is None
    ekf.set_mag_declination(declination(ch.sensors))
    rows = ch.fly(ekf, 2.0)
    assert rows[-1][1].healthy and errors(rows, 1.5)[5] < 0.03
    with pytest.raises(ValueError, match="already set"):
        ekf.set_mag_declination(0.0)
