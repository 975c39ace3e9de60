"""The measurement chain the estimator tests fly, without sockets: SITL plant + sensor model ->
pymavlink encoding -> px4_link.Decoder (frames) -> estimator. What real simulators do to the
measurements is switched on here: GPS delayed and stamped when sent (jMAVSim: 200 ms), a wandering
barometer, fixes or state messages shifted (a GPS that jumps, jMAVSim's HIL_STATE_QUATERNION alt,
local NED z in mm, read as AMSL)."""
from __future__ import annotations

import collections
import math
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.flight.controller import Controller, deviation
from rossgc_mav.links.px4 import Decoder
from sim.plant import Plant
from sim.sensors import SensorModel, SensorNoise

DT = 0.004  # 250 Hz sensor period
REF = np.r_[1.0, -0.5, 0.3, 0, 0, 0.4, np.zeros(6)]  # a move with climb and yaw


def declination(sensors: SensorModel) -> float:
    """The declination [rad] of the sensor model's earth field."""
    n, e, _ = sensors.earth_field_ned
    return math.atan2(e, n)


def steps_1p4(t_s: float) -> np.ndarray:
    """The step manoeuvre: 1.4 m steps in x and z at once, out and back every 5 s."""
    r = np.zeros(12)
    r[0] = r[2] = 1.4 if int(t_s // 5.0) % 2 else 0.0
    return r


def errors(rows, after_s: float) -> np.ndarray:
    """(12,) largest |estimate - truth| of the rows at or after after_s [s], angles wrapped."""
    e = np.array([est.state - tr.state for tr, est in rows if tr.time_s >= after_s])
    e[:, 3:6] = (e[:, 3:6] + np.pi) % (2 * np.pi) - np.pi
    return np.abs(e).max(axis=0)


class Chain:
    """Plant, sensors, encoder and the link's decoder.

    Parameters
    ----------
    seed : seeds the plant and the sensor noise.
    ground : the plant starts on a ground plane at z = 0 with its motors off (else it hovers, no ground).
    gps_delay_s : a fix carries the truth of this long before its time stamp [s].
    noise : the sensor model's white noise.
    baro_walk_m_sqrt_s : random walk of the barometer altitude [m/sqrt(s)].
    """

    def __init__(self, vehicle, model, seed=0, *, ground=False, gps_delay_s=0.0, noise=SensorNoise(),
                 baro_walk_m_sqrt_s=0.0):
        self.plant = Plant(vehicle, rate_hz=500.0, ground_z_m=0.0 if ground else None,
                           initial_thrusts_N=None if ground else model.hover_thrust, rng=np.random.default_rng(seed))
        self.sensors = SensorModel(vehicle.gravity_m_s2, noise=noise, rng=np.random.default_rng(seed + 1))
        self.mav = mavlink2.MAVLink(None)
        self.decoder = Decoder(PX4_SITL_ORIGIN)
        self.ctl = Controller(model, nominal_gain(vehicle))
        self.gps_delay_s = gps_delay_s
        self.gps_shift_m = np.zeros(3)  # added to the position of every decoded fix
        self.state_shift_m = np.zeros(3)  # ... and of every decoded state message
        self._past = collections.deque()  # truths of the last gps_delay_s
        self._baro_rng, self._baro_walk, self._baro_drift = np.random.default_rng(seed + 2), baro_walk_m_sqrt_s, 0.0

    def messages(self, k, truth, gps_every, state_every):
        t_us = round(truth.time_s * 1e6)
        self._past.append(truth)
        while self._past[0].time_s < truth.time_s - self.gps_delay_s - 1e-9:
            self._past.popleft()
        out = []
        if gps_every and k % gps_every == 0:
            g = self.sensors.gps(self._past[0])
            out.append(self.mav.hil_gps_encode(t_us, g.fix_type, g.lat_degE7, g.lon_degE7, g.alt_mm, g.eph_cm,
                                               g.epv_cm, g.vel_cm_s, *g.vel_ned_cm_s, g.cog_cdeg,
                                               g.satellites_visible, 0, 0))
        if state_every and k % state_every == 0:
            g = self.sensors.ground_truth(truth)
            out.append(self.mav.hil_state_quaternion_encode(
                t_us, [float(x) for x in g.quaternion], *map(float, g.rates_frd_rad_s), g.lat_degE7,
                g.lon_degE7, g.alt_mm, *g.vel_ned_cm_s, 0, 0, *g.accel_frd_mG))
        s = self.sensors.imu(truth)
        if self._baro_walk:
            self._baro_drift += self._baro_walk * math.sqrt(DT) * self._baro_rng.standard_normal()
        out.append(self.mav.hil_sensor_encode(
            t_us, *map(float, s.accel_frd_m_s2), *map(float, s.gyro_frd_rad_s), *map(float, s.mag_frd_gauss),
            float(s.abs_pressure_hPa), 0.0, float(s.pressure_alt_m) + self._baro_drift, float(s.temperature_degC),
            s.fields_updated, 0))
        return out

    def fly(self, est, seconds, gps_every=25, state_every=0, gps_off=(math.inf, math.inf), ref=REF,
            on_estimate=False, gps_from_s=0.0):
        """Returns [(truth, estimate)] per sensor sample. The vehicle is flown on truth, so the test
        sees the estimator alone; with on_estimate, on the estimate once it is healthy (as the
        service does: the errors it makes come back as motion). ref: (12,), t [s] -> (12,), or None
        (motors stay as they are). No fixes are sent before gps_from_s, none fused in gps_off."""
        rows = []
        for k in range(round(seconds / DT)):
            truth = self.plant.truth()
            for msg in self.messages(k, truth, gps_every if truth.time_s >= gps_from_s else 0, state_every):
                r = self.decoder.decode(msg)
                if r.kind == "imu":
                    est.on_imu(r.data)
                elif r.kind == "gps" and not gps_off[0] <= truth.time_s < gps_off[1]:
                    est.on_gps(replace(r.data, pos_m=r.data.pos_m + self.gps_shift_m))
                elif r.kind == "state":
                    est.on_state(replace(r.data, values=r.data.values + np.r_[self.state_shift_m, np.zeros(9)]))
            e = est.estimate(truth.time_s)
            rows.append((truth, e))
            if ref is not None:
                target = ref(truth.time_s) if callable(ref) else ref
                flown = e.state if on_estimate and e.healthy else truth.state
                self.plant.set_controls(self.ctl.step(truth.time_s, deviation(flown, target), use_nn=False).controls)
            self.plant.advance(2)
        return rows
