"""Sensor synthesis from plant truth for the PX4 simulator protocol (HIL_SENSOR, HIL_GPS,
HIL_STATE_QUATERNION), in MAVLink's frames: world NED, body FRD. Every paper-frame -> NED/FRD
change goes through rossgc_mav/frames.py.

Units: accel m/s^2 (specific force, FRD body; level at rest = (0, 0, -g)), gyro rad/s (FRD),
mag gauss (FRD), pressure hPa, temperature degC, lat/lon degE7, alt mm (AMSL), velocity cm/s (NED).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rossgc_mav.core import frames
from rossgc_mav.core import geomag
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN, GeoOrigin

from .plant import TruthState
from .random_blocks import NormalBlocks
from .sensor_errors import SensorDrift

__all__ = ["FIELDS_UPDATED_ALL", "GpsSample", "GroundTruthSample", "ImuSample", "SensorModel", "SensorNoise",
           "pressure_hPa_at"]

# HIL_SENSOR.fields_updated: accel (bits 0-2), gyro (3-5), mag (6-8), abs_pressure (9),
# pressure_alt (11), temperature (12); no differential pressure (bit 10) on a quadcopter.
FIELDS_UPDATED_ALL = 0x1FF | (1 << 9) | (1 << 11) | (1 << 12)
_MG = 9.80665e-3  # m/s^2 per milli-g


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of white Gaussian noise (defaults: a good MEMS IMU and RTK-less GPS)."""

    accel_m_s2: float = 0.05
    gyro_rad_s: float = 0.005
    mag_gauss: float = 0.002
    baro_hPa: float = 0.01  # about 8 cm of altitude
    gps_pos_m: float = 0.05
    gps_vel_m_s: float = 0.02

    @classmethod
    def none(cls) -> "SensorNoise":
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ImuSample:
    """HIL_SENSOR contents (MAVLink field units)."""

    accel_frd_m_s2: np.ndarray  # (3,) specific force
    gyro_frd_rad_s: np.ndarray  # (3,)
    mag_frd_gauss: np.ndarray  # (3,)
    abs_pressure_hPa: float
    pressure_alt_m: float  # AMSL, from the (noisy) pressure
    temperature_degC: float
    fields_updated: int


@dataclass(frozen=True)
class GpsSample:
    """HIL_GPS contents (MAVLink field units)."""

    fix_type: int
    lat_degE7: int
    lon_degE7: int
    alt_mm: int  # AMSL
    eph_cm: int
    epv_cm: int
    vel_cm_s: int  # ground speed
    vel_ned_cm_s: tuple[int, int, int]
    cog_cdeg: int  # course over ground 0..35999
    satellites_visible: int


@dataclass(frozen=True)
class GroundTruthSample:
    """HIL_STATE_QUATERNION contents (noise-free, MAVLink field units)."""

    quaternion: np.ndarray  # (4,) [w, x, y, z], body FRD -> world NED
    rates_frd_rad_s: np.ndarray  # (3,)
    lat_degE7: int
    lon_degE7: int
    alt_mm: int
    vel_ned_cm_s: tuple[int, int, int]
    ground_speed_cm_s: int
    accel_frd_mG: tuple[int, int, int]  # specific force


def pressure_hPa_at(alt_m: float) -> float:
    """ISA static pressure [hPa] at altitude [m AMSL] (troposphere)."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_m) ** 5.25588


def _alt_at_pressure(p_hPa: float) -> float:
    return (1.0 - (p_hPa / 1013.25) ** (1.0 / 5.25588)) / 2.25577e-5


def _int16(x: float) -> int:
    return int(np.clip(round(x), -32768, 32767))


class SensorModel:
    """Noisy sensor readings of a TruthState. One seeded generator drives all white noise; the
    optional drift (slow biases, sim/sensor_errors.py) brings its own. The specific force is
    truth.accel_m_s2 minus gravity, so it is whatever acceleration the plant reports (its
    velocity change, contact included, on compliant ground: sim/plant.py)."""

    def __init__(self, gravity_m_s2: float, *, noise: SensorNoise = SensorNoise(), home: GeoOrigin = PX4_SITL_ORIGIN,
                 earth_field_ned_gauss=None, rng: np.random.Generator | None = None,
                 drift: SensorDrift | None = None):
        self.g = gravity_m_s2
        self.noise = noise
        self.home = home
        # default: the World Magnetic Model at home today, as the service assumes (rossgc_mav/geomag.py)
        self.earth_field_ned = (geomag.earth_field_ned_gauss(home) if earth_field_ned_gauss is None
                                else np.asarray(earth_field_ned_gauss, dtype=float))
        self._rng = rng if rng is not None else np.random.default_rng()
        n = noise
        # one row per HIL_SENSOR: accel (3), gyro (3), mag (3), baro (1)
        self._imu_noise = NormalBlocks(self._rng, 10, np.array([n.accel_m_s2] * 3 + [n.gyro_rad_s] * 3
                                                               + [n.mag_gauss] * 3 + [n.baro_hPa]))
        self.drift = drift

    def _kinematics(self, truth: TruthState):
        """(q body FRD -> NED, R_ned_from_frd, vel_ned_m_s, rates_frd_rad_s, specific force FRD m/s^2)."""
        _, euler, vel, rates = frames.state_to_ned(truth.state)
        q = frames.quat_from_euler(*euler.tolist())
        R = frames.dcm_from_quat(q)
        accel_ned = frames.FLIP * truth.accel_m_s2
        f_frd = R.T @ (accel_ned - np.array([0.0, 0.0, self.g]))
        return q, R, vel, rates, f_frd

    def _gauss(self, sigma: float, n: int | None = None):
        if sigma == 0.0:
            return np.zeros(n) if n else 0.0
        return self._rng.normal(0.0, sigma, n)

    def imu(self, truth: TruthState) -> ImuSample:
        _, R, _, rates, f_frd = self._kinematics(truth)
        nz = self._imu_noise.next()
        if self.drift is not None:
            nz = nz + self.drift.at(truth.time_s)
        alt = self.home.alt_m + float(truth.state[2])  # paper z is up
        p = pressure_hPa_at(alt) + float(nz[9])
        return ImuSample(accel_frd_m_s2=f_frd + nz[0:3], gyro_frd_rad_s=rates + nz[3:6],
                         mag_frd_gauss=R.T @ self.earth_field_ned + nz[6:9],
                         abs_pressure_hPa=p, pressure_alt_m=_alt_at_pressure(p),
                         temperature_degC=15.0 - 0.0065 * alt, fields_updated=FIELDS_UPDATED_ALL)

    def gps(self, truth: TruthState) -> GpsSample:
        _, _, vel, _, _ = self._kinematics(truth)
        lat, lon, alt = self.home.to_global(truth.state[0:3] + self._gauss(self.noise.gps_pos_m, 3))
        v_cm = (vel + self._gauss(self.noise.gps_vel_m_s, 3)) * 100.0
        cog = math.degrees(math.atan2(v_cm[1], v_cm[0])) % 360.0
        return GpsSample(fix_type=3, lat_degE7=round(lat * 1e7), lon_degE7=round(lon * 1e7),
                         alt_mm=round(alt * 1000.0), eph_cm=30, epv_cm=40,
                         vel_cm_s=min(round(math.hypot(v_cm[0], v_cm[1])), 65534),
                         vel_ned_cm_s=tuple(_int16(x) for x in v_cm),
                         cog_cdeg=round(cog * 100.0) % 36000, satellites_visible=10)

    def ground_truth(self, truth: TruthState) -> GroundTruthSample:
        q, _, vel, rates, f_frd = self._kinematics(truth)
        lat, lon, alt = self.home.to_global(truth.state[0:3])
        v_cm = vel * 100.0
        return GroundTruthSample(quaternion=q, rates_frd_rad_s=rates,
                                 lat_degE7=round(lat * 1e7), lon_degE7=round(lon * 1e7),
                                 alt_mm=round(alt * 1000.0), vel_ned_cm_s=tuple(_int16(x) for x in v_cm),
                                 ground_speed_cm_s=min(round(math.hypot(v_cm[0], v_cm[1])), 65535),
                                 accel_frd_mG=tuple(_int16(x / _MG) for x in f_frd))
