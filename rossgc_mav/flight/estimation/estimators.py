"""State estimation for the service: the 12-state paper vector and its covariance from
measurements the link has already put in the paper frame (world NWU z up, body FLU).

Two filters share one interface (rossgc_mav.flight.ports.Estimator: ``on_imu``, ``on_gps``,
``on_state``, ``set_landed``, ``estimate(t_s)``, ``counters``):

- :class:`~rossgc_mav.flight.estimation.ins_ekf.InsEkf` (source "sensors"): error-state INS EKF on
  IMU + GPS + baro + magnetometer, GPS delay compensated, reset to GPS after rejections,
  zero-velocity updates on the ground;
- :class:`~rossgc_mav.flight.estimation.state_kf.StateKf` (source "state"): linear KF on state
  messages, each checked against GPS when the simulator sends it.

This module is the registry: :data:`ESTIMATORS` (measurement source -> factory, the --source
choices of rossgc serve / fly) and :func:`make_estimator`.
"""
from __future__ import annotations

from typing import Callable

from rossgc_mav.flight.estimation.common import HealthLimits
from rossgc_mav.flight.estimation.ins_ekf import InsEkf
from rossgc_mav.flight.estimation.state_kf import StateKf

__all__ = ["ESTIMATORS", "make_estimator"]


def make_estimator(source: str, *, gravity_m_s2: float, mag_declination_rad: float | None = 0.0,
                   limits: HealthLimits = HealthLimits(), gps_delay_s: float = 0.0) -> InsEkf | StateKf:
    """The estimator for a measurement source, one of :data:`ESTIMATORS`: "sensors" (INS EKF on
    IMU + GPS + baro + mag) or "state" (state KF on state messages).

    Parameters
    ----------
    source : key of ESTIMATORS (the service's --source).
    gravity_m_s2 : gravity [m/s^2] (the INS EKF's specific-force model).
    mag_declination_rad : magnetic declination [rad], east positive; None: set later
        (InsEkf.set_mag_declination). The state KF uses neither.
    limits : health limits.
    gps_delay_s : how long before its time stamp a GPS fix was measured [s] (PX4's
        EKF2_GPS_DELAY; jMAVSim: 0.2).
    """
    try:
        factory = ESTIMATORS[source]
    except KeyError:
        raise ValueError(f"estimator source must be one of {', '.join(map(repr, ESTIMATORS))}, "
                         f"found {source!r}") from None
    return factory(gravity_m_s2=gravity_m_s2, mag_declination_rad=mag_declination_rad, limits=limits,
                   gps_delay_s=gps_delay_s)


def _ins_ekf(*, gravity_m_s2: float, mag_declination_rad: float | None, limits: HealthLimits,
             gps_delay_s: float) -> InsEkf:
    return InsEkf(gravity_m_s2, mag_declination_rad=mag_declination_rad, limits=limits, gps_delay_s=gps_delay_s)


def _state_kf(*, gravity_m_s2: float, mag_declination_rad: float | None, limits: HealthLimits,
              gps_delay_s: float) -> StateKf:
    # state messages carry attitude and velocity: no gravity, no field
    return StateKf(limits=limits, gps_delay_s=gps_delay_s)


# measurement source -> estimator factory (make_estimator; the --source choices of rossgc serve / fly)
ESTIMATORS: dict[str, Callable[..., InsEkf | StateKf]] = {"sensors": _ins_ekf, "state": _state_kf}
