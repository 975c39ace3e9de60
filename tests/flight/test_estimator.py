"""The estimators on the real measurement chain, without sockets: SITL plant + sensor model ->
pymavlink encoding -> px4_link.Decoder (frames) -> estimator, flown by the controller on truth."""
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.flight.controller import Controller, deviation
from rossgc_mav.flight.estimation.estimators import InsEkf, StateKf, make_estimator
from rossgc_mav.flight.messages import GpsMeasurement
from rossgc_mav.core.frames import state_to_ned
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.links.px4 import Decoder
from sim.plant import Plant
from sim.sensors import SensorModel

DT = 0.004  # 250 Hz sensor period
REF = np.r_[1.0, -0.5, 0.3, 0, 0, 0.4, np.zeros(6)]  # a move with climb and yaw


def _declination(sensors):
    n, e, _ = sensors.earth_field_ned
    return math.atan2(e, n)


class Chain:
    def __init__(self, vehicle, model, seed=0):
        self.plant = Plant(vehicle, rate_hz=500.0, ground_z_m=None, initial_thrusts_N=model.hover_thrust,
                           rng=np.random.default_rng(seed))
        self.sensors = SensorModel(vehicle.gravity_m_s2, rng=np.random.default_rng(seed + 1))
        self.mav = mavlink2.MAVLink(None)
        self.decoder = Decoder(PX4_SITL_ORIGIN)
        self.ctl = Controller(model, nominal_gain(vehicle))

    def messages(self, k, truth, gps_every, state_every):
        t_us = round(truth.time_s * 1e6)
        out = []
        if gps_every and k % gps_every == 0:
            g = self.sensors.gps(truth)
            out.append(self.mav.hil_gps_encode(t_us, g.fix_type, g.lat_degE7, g.lon_degE7, g.alt_mm, g.eph_cm,
                                               g.epv_cm, g.vel_cm_s, *g.vel_ned_cm_s, g.cog_cdeg,
                                               g.satellites_visible, 0, 0))
        if state_every and k % state_every == 0:
            g = self.sensors.ground_truth(truth)
            out.append(self.mav.hil_state_quaternion_encode(
                t_us, [float(x) for x in g.quaternion], *map(float, g.rates_frd_rad_s), g.lat_degE7,
                g.lon_degE7, g.alt_mm, *g.vel_ned_cm_s, 0, 0, *g.accel_frd_mG))
        s = self.sensors.imu(truth)
        out.append(self.mav.hil_sensor_encode(
            t_us, *map(float, s.accel_frd_m_s2), *map(float, s.gyro_frd_rad_s), *map(float, s.mag_frd_gauss),
            float(s.abs_pressure_hPa), 0.0, float(s.pressure_alt_m), float(s.temperature_degC),
            s.fields_updated, 0))
        return out

    def fly(self, est, seconds, gps_every=25, state_every=0, gps_off=(math.inf, math.inf)):
        """Returns (times, truths, estimates); the vehicle is flown on truth, so the test sees the
        estimator alone."""
        rows = []
        for k in range(round(seconds / DT)):
            truth = self.plant.truth()
            for msg in self.messages(k, truth, gps_every, state_every):
                r = self.decoder.decode(msg)
                if r.kind == "imu":
                    est.on_imu(r.data)
                elif r.kind == "gps" and not gps_off[0] <= truth.time_s < gps_off[1]:
                    est.on_gps(r.data)
                elif r.kind == "state":
                    est.on_state(r.data)
            rows.append((truth, est.estimate(truth.time_s)))
            self.plant.set_controls(self.ctl.step(truth.time_s, deviation(truth.state, REF), use_nn=False).controls)
            self.plant.advance(2)
        return rows


def _errors(rows, after_s):
    e = np.array([est.state - tr.state for tr, est in rows if tr.time_s >= after_s])
    e[:, 3:6] = (e[:, 3:6] + np.pi) % (2 * np.pi) - np.pi
    return np.abs(e).max(axis=0)


def test_ins_ekf_tracks_a_manoeuvre(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=_declination(ch.sensors))
    rows = ch.fly(ekf, 8.0)
    # the link's decoder holds the first sample after the jump until the next one confirms it
    assert not rows[1][1].healthy and "GPS" in rows[1][1].reason
    assert all(est.healthy for tr, est in rows if tr.time_s >= 0.5)
    err = _errors(rows, 1.0)
    assert err[0:3].max() < 0.08  # m
    assert err[3:6].max() < 0.02  # rad
    assert err[6:9].max() < 0.08  # m/s
    assert err[9:12].max() < 0.05  # rad/s (gyro noise 5 mrad/s)
    assert np.abs(rows[-1][0].state[:3] - REF[:3]).max() > 0.2  # it was still moving: not a hover test
    cov = rows[-1][1].cov_diag
    assert np.all(cov > 0) and np.sqrt(cov[0:3]).max() < 0.5


def test_magnetometer_sets_yaw_through_the_declination(vehicle, model):
    ch = Chain(vehicle, model)
    wrong = 0.2
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=_declination(ch.sensors) + wrong)
    err = _errors(ch.fly(ekf, 3.0), 1.0)
    # a declination 0.2 rad off is a heading 0.2 rad off (yaw NWU = -heading NED)
    assert err[5] == pytest.approx(wrong, abs=0.03)


def test_gps_gap_turns_unhealthy_and_recovers(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=_declination(ch.sensors))
    rows = ch.fly(ekf, 4.0, gps_off=(1.0, 2.5))
    by_t = {round(tr.time_s, 3): est for tr, est in rows}
    assert by_t[0.9].healthy
    assert not by_t[2.0].healthy and "GPS" in by_t[2.0].reason and by_t[2.0].age_s > 0.5
    assert by_t[3.5].healthy
    assert _errors(rows, 3.0)[0:3].max() < 0.1


def test_gps_outlier_is_gated(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=_declination(ch.sensors))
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
    rows = ch.fly(kf, 4.0, gps_every=0, state_every=5)
    assert all(est.healthy for tr, est in rows if tr.time_s >= 0.1)
    err = _errors(rows, 0.5)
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
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=_declination(ch.sensors))
    ch.fly(ekf, 1.0)
    assert ekf.estimate(ekf.t_s).healthy
    ch.plant.advance(2 * 500)  # 2 s without a single message
    rows = ch.fly(ekf, 1.0)
    assert ekf.counters.restarts == 1
    # the link's decoder holds the first sample after the jump until the next one confirms it
    assert not rows[1][1].healthy and "GPS" in rows[1][1].reason
    assert rows[-1][1].healthy
    assert _errors(rows[-50:], 0.0)[0:3].max() < 0.1


@pytest.mark.parametrize("source", ["sensors", "state"])
def test_filters_start_over_when_the_clock_is_reset(vehicle, model, source):
    first = Chain(vehicle, model)
    est = make_estimator(source, gravity_m_s2=vehicle.gravity_m_s2, mag_declination_rad=_declination(first.sensors))
    kw = {"gps_every": 0, "state_every": 5} if source == "state" else {}
    first.fly(est, 2.0, **kw)
    rows = Chain(vehicle, model, seed=5).fly(est, 2.0, **kw)  # a new simulator run: time starts at 0 again
    assert est.counters.restarts == 1
    assert rows[-1][1].healthy and rows[-1][1].t_s < 2.0
    assert _errors(rows[-50:], 0.0)[0:3].max() < 0.1


def test_unknown_declination_waits_for_it(vehicle, model):
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=None)
    rows = ch.fly(ekf, 0.2)
    assert not rows[-1][1].healthy and "declination" in rows[-1][1].reason and ekf.t_s is None
    ekf.set_mag_declination(_declination(ch.sensors))
    rows = ch.fly(ekf, 2.0)
    assert rows[-1][1].healthy and _errors(rows, 1.5)[5] < 0.03
    with pytest.raises(ValueError, match="already set"):
        ekf.set_mag_declination(0.0)
