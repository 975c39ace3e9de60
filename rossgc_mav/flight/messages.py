"""The data that crosses the flight stack's seams (as PX4's uORB topics do): measurements from a
link, the estimate, the reference sample, the monitor's decision, the control output and the record
of one step. Frozen dataclasses of plain numpy arrays; paper frame (world NWU, body FLU, z up), state
order x, y, z, phi, theta, psi, vx, vy, vz, p, q, r [m, rad, m/s, rad/s]. No behaviour here: every
layer that passes these (links, estimation, reference, monitor, controller, loop, log) imports them
from this module."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ImuMeasurement:
    """One HIL_SENSOR in the paper frame."""

    t_s: float  # sample time [s]
    gyro_rad_s: np.ndarray  # (3,) body FLU angular rate
    specific_force_m_s2: np.ndarray  # (3,) body FLU (level at rest: (0, 0, +g))
    mag_gauss: np.ndarray | None  # (3,) body FLU, None when not updated
    baro_alt_m: float | None  # pressure altitude, z up (AMSL) [m], None when not updated


@dataclass(frozen=True)
class GpsMeasurement:
    """One GPS fix in the paper frame, relative to the link's home."""

    t_s: float
    pos_m: np.ndarray  # (3,) world NWU [m]
    vel_m_s: np.ndarray  # (3,) world NWU [m/s]
    pos_std_m: tuple[float, float]  # (horizontal, vertical) [m]


@dataclass(frozen=True)
class StateMeasurement:
    """Measured components ``index`` of the 12-state (paper order) with standard deviations."""

    t_s: float
    index: np.ndarray  # (k,) int, into x y z phi theta psi vx vy vz p q r
    values: np.ndarray  # (k,)
    std: np.ndarray  # (k,)


@dataclass(frozen=True)
class Estimate:
    t_s: float  # time the estimate is for [s]
    state: np.ndarray  # (12,) paper order [m, rad, m/s, rad/s]
    cov_diag: np.ndarray  # (12,) variances of state
    healthy: bool
    age_s: float  # age of the oldest measurement stream the filter needs [s]
    reason: str  # why not healthy ("" when healthy)


@dataclass(frozen=True)
class ReferenceSample:
    t_s: float  # time [s]
    state: np.ndarray  # (12,) reference state, paper order
    lam: float  # path parameter reached (s of trajectory time, or m along a line)
    done: bool  # the path's end has been reached


@dataclass(frozen=True)
class MonitorDecision:
    t_s: float  # decision time [s]
    use_nn: bool
    mode: str  # one of Mode.*
    V: float  # s^T P s
    level: float  # c
    V_over_c: float
    event: str | None  # text of the transition made at this step, else None
    severity: int  # MAV_SEVERITY of the event (meaningless without one)


@dataclass(frozen=True)
class ControlOutput:
    """One control step. Thrusts [N] and commands are per motor in the vehicle file's order."""

    t_s: float  # control time [s]
    s: np.ndarray  # (12,) state deviation used, paper order [m, rad, m/s, rad/s]
    u_pd_N: np.ndarray  # (4,) nominal correction M^-1 K s [N] (the thrust is hover + u_pd + u_nn)
    u_nn_N: np.ndarray  # (4,) pi_NN(s) applied [N] (zeros when the NN is not engaged)
    thrust_N: np.ndarray  # (4,) hover + u_pd + u_nn clipped to the motor limits [N]
    motor_cmd: np.ndarray  # (4,) normalised motor commands in [0, 1]
    controls: np.ndarray  # (16,) actuator channels: motor_cmd at each motor's output index
    saturated: bool  # some motor hit a thrust limit


@dataclass(frozen=True)
class StepRecord:
    """Everything one control step decided."""

    t_s: float
    estimate: Estimate
    reference: ReferenceSample
    V: float  # s^T P s (NaN without a certificate)
    decision: MonitorDecision
    control: ControlOutput
    truth: np.ndarray | None  # (12,) simulator truth when a truth source is given (SITL)
