"""What the two estimators (ins_ekf.InsEkf, state_kf.StateKf) share: health limits, counters, the
chi-square gates and the limits on the gaps a filter propagates through."""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CHI2_999", "MAX_GAP_S", "MAX_SUBSTEP_S", "Counters", "HealthLimits"]

# chi-square 99.9 % quantiles by degrees of freedom: the innovation gates
CHI2_999 = {1: 10.83, 2: 13.82, 3: 16.27, 4: 18.47, 5: 20.52, 6: 22.46}
MAX_SUBSTEP_S = 0.01  # IMU gaps are propagated in sub-steps of at most this [s]
MAX_GAP_S = 1.0  # longer gaps (or a clock going back) start a filter over [s]


@dataclass(frozen=True)
class HealthLimits:
    """When an estimate is healthy: stream ages [s], standard deviations [m, m/s, rad], and how many
    state messages in a row may disagree with GPS (StateKf)."""

    imu_age_s: float = 0.05
    gps_age_s: float = 0.5
    state_age_s: float = 0.2
    pos_std_m: float = 1.0
    vel_std_m_s: float = 0.5
    att_std_rad: float = 0.1
    max_rejections: int = 5  # consecutive state messages gated against GPS


@dataclass
class Counters:
    """Event counts of a filter (rossgc_mav.flight.ports.EstimatorCounters: what the service reads)."""

    imu: int = 0
    gps: int = 0
    state: int = 0
    rejected: int = 0  # gated innovations (GPS, baro, mag, zero velocity; state messages against GPS)
    stale: int = 0  # measurements too old (or too far ahead) to use
    restarts: int = 0  # re-initialisations after an IMU gap longer than 1 s or a clock reset
    gps_resets: int = 0  # position and velocity reset to GPS after consecutive rejected fixes
    gps_rejected: int = 0  # GPS fixes beyond the innovation gate (each also in ``rejected``; the INS EKF's)
    consecutive_rejections: int = 0
