"""Slow sensor errors on top of white noise: IMU gyro and accelerometer biases (a constant drawn
at start plus a random walk) and barometer drift (a constant offset plus a random walk), and the
magnetic field rotated off the World Magnetic Model.

Frames and units as HIL_SENSOR carries them (sim/sensors.py): accel m/s^2 and gyro rad/s on body
FRD axes, pressure hPa; random-walk densities per square-root second (sigma after t seconds =
density * sqrt(t)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from .random_blocks import NormalBlocks

__all__ = ["SensorDrift", "SensorErrors", "rotate_declination"]


@dataclass(frozen=True)
class SensorErrors:
    """Standard deviations of the constant parts (drawn once per axis) and random-walk densities.
    Defaults: a calibrated consumer MEMS IMU and barometer: gyro bias 0.005 rad/s (0.3 deg/s),
    accel bias 0.05 m/s^2 (5 mg), baro offset 0.1 hPa (about 0.8 m) wandering about 0.2 m a minute."""

    gyro_bias_rad_s: float = 0.005
    gyro_walk_rad_s_per_sqrt_s: float = 1e-4
    accel_bias_m_s2: float = 0.05
    accel_walk_m_s2_per_sqrt_s: float = 1e-3
    baro_offset_hPa: float = 0.1
    baro_walk_hPa_per_sqrt_s: float = 0.003

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"sensor errors: {f.name} must be a finite number >= 0, found {v!r}")


class SensorDrift:
    """One realisation of SensorErrors: ``at(time_s)`` is the (10,) offset of a HIL_SENSOR sample
    at simulated time_s, laid out as sim.sensors' noise row: accel (3), gyro (3), mag (3, zero),
    pressure (1). Time only moves forward: an earlier time_s (a reset) holds the errors."""

    def __init__(self, errors: SensorErrors, rng: np.random.Generator):
        e = errors
        zero3 = [0.0] * 3
        const = np.array([e.accel_bias_m_s2] * 3 + [e.gyro_bias_rad_s] * 3 + zero3 + [e.baro_offset_hPa])
        self._walk = np.array([e.accel_walk_m_s2_per_sqrt_s] * 3 + [e.gyro_walk_rad_s_per_sqrt_s] * 3 + zero3
                              + [e.baro_walk_hPa_per_sqrt_s])
        self._offset = rng.standard_normal(10) * const
        self._normals = NormalBlocks(rng, 10, self._walk)
        self._time_s: float | None = None

    def at(self, time_s: float) -> np.ndarray:
        """(10,) the errors at time_s [s] (replaced, never changed in place, by a later call)."""
        last = self._time_s
        if last is None or time_s > last:
            if last is not None:
                self._offset = self._offset + math.sqrt(time_s - last) * self._normals.next()
            self._time_s = time_s
        return self._offset


def rotate_declination(field_ned, offset_rad: float) -> np.ndarray:
    """(3,) the field [any unit, NED] turned about down by offset_rad: its declination (heading
    of the horizontal part, east of north) grows by offset_rad; inclination and strength kept."""
    n, e, d = np.asarray(field_ned, dtype=float)
    c, s = math.cos(offset_rad), math.sin(offset_rad)
    return np.array([c * n - s * e, s * n + c * e, d])
