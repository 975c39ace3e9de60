"""The INS EKF of the service (source "sensors"): an error-state EKF on IMU + GPS + baro +
magnetometer, measurements in the paper frame (world NWU z up, body FLU).

16 error states [dp (3) m, dv (3) m/s, dtheta (3) rad world-frame attitude error, dbg (3) rad/s
gyro bias, dba (3) m/s^2 accel bias, db (1) m baro offset] around a nominal position, velocity,
quaternion and biases. IMU propagation at the sensor rate (gyro, specific force); GPS position +
velocity update; baro height (its offset is a state, so GPS calibrates it) and magnetometer heading,
each every ``aux_every`` IMU samples (25 Hz at 250 Hz), staggered so that a sample carries at most
one update (GPS, baro, mag or zero velocity): a bounded step time. filterpy's KalmanFilter holds the
error covariance; the 6-D GPS update is filterpy's Joseph-form ``update`` (its functional form: the
object's method also deep-copies z and keeps prior/posterior copies, most of the cost of the 10 Hz
fix), the scalar updates a compiled Joseph form; the error is injected after each update. The
IMU-rate step (nominal state, P <- F P F^T + Q, one row of the nominal-state history) is one
compiled kernel (rossgc_mav.flight.estimation.kernels.ins_propagate).

GPS delay (``gps_delay_s``, PX4's EKF2_GPS_DELAY): a fix stamped t was measured at t - gps_delay_s
(jMAVSim: 200 ms, stamped when sent). A ring buffer holds the nominal position and velocity of
every IMU step (512 rows: 2 s at 250 Hz) with the corrections made since; the innovation is the fix
minus the buffered state at its measurement time (interpolated), and the correction goes to the
current state. Approximation: the error state at the measurement time is taken as Phi^-1 of the
current one to first order in the lag (H = first rows of I - F_c lag: e_p - lag e_v, and e_v plus
the tilt and accel-bias terms), with the current covariance and no process noise over the lag.
Sound enough because over 0.2 s the neglected terms are second order (g lag^2 sigma_att / 2 = 2 mm
at 0.01 rad) and the IMU noise over the lag (0.003 m/s) is far below the fix's own (0.1 m/s), while
the motion itself (1-2 m/s in a step, 0.3 m) is carried exactly by the buffered nominal state. A fix
not yet reached by the filter waits for the IMU; one older than the buffer is stale. A fix that
arrives before the filter's first IMU sample waits for it (the newest one): a simulator sends the fix
of time t before the sensors of t, and a vehicle taken over in the air then has its fix at once.

First fix and recovery: the first fix (after start or a restart) does not update through the
covariance the IMU-only start built up, it resets position and velocity to the fix (moved by the
buffered motion) with the fix's variances and no correlations, as EKF2 does; until then the estimate
is unhealthy ("no GPS fix fused yet"), however long the IMU ran. Fixes beyond the innovation gate
(normalised innovation squared against chi-square 99.9 %) are rejected (``counters.gps_rejected``,
also counted in ``counters.rejected``); the ``gps_reset_after``-th in a row resets position and
velocity the same way (``counters.gps_resets``), the baro offset taking the height step. On the
ground (``set_landed(True)``, from a land detector) every sample without another update fuses a
zero-velocity pseudo-measurement, one axis at a time.

Rates, latency, gaps: ``estimate(t_s)`` extrapolates to the control time; IMU gaps are propagated in
sub-steps of <= 10 ms; after a gap over 1 s, or a clock reset, the filter starts over.

``healthy`` (common.HealthLimits): a fix fused since the (re)start, IMU age <= 50 ms, age of the last
fused fix <= 0.5 s (a rejected stream ages), position std <= 1 m, velocity std <= 0.5 m/s, attitude
std <= 0.1 rad, finite state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from filterpy.kalman import update as kf_update  # the functional form: no copies of z, prior, posterior

from rossgc_mav.core.frames import dcm_from_quat, quat_from_euler, wrap_pi
from rossgc_mav.core.vehicle import N_STATE
from rossgc_mav.flight.estimation.common import CHI2_999, MAX_GAP_S, MAX_SUBSTEP_S, Counters, HealthLimits
from rossgc_mav.flight.estimation.kernels import (HISTORY_COLUMNS, gps_innovation, history_push, ins_output,
                                                  ins_propagate, nis, qexp, qmul, qnormalise, scalar_update)
from rossgc_mav.flight.messages import Estimate, GpsMeasurement, ImuMeasurement, StateMeasurement

__all__ = ["EkfNoise", "InsEkf"]

_NX = 16  # error states
_P0 = np.diag([100.0] * 3 + [4.0] * 3 + [0.05] * 3 + [1e-4] * 3 + [0.05] * 3 + [1.0])  # initial error covariance
_HISTORY_ROWS = 512  # nominal-state history [IMU steps]


@dataclass(frozen=True)
class EkfNoise:
    """Per-sample standard deviations and random walks of the INS EKF."""

    accel_m_s2: float = 0.1
    gyro_rad_s: float = 0.01
    gyro_bias_rw_rad_s_sqrt_s: float = 1e-4
    accel_bias_rw_m_s2_sqrt_s: float = 1e-3
    gps_vel_m_s: float = 0.1
    baro_m: float = 0.5
    baro_offset_rw_m_sqrt_s: float = 0.01
    mag_heading_rad: float = 0.05
    landed_vel_m_s: float = 0.05  # the zero-velocity pseudo-measurement while landed


class InsEkf:
    """Error-state INS EKF on IMU + GPS (+ baro, mag). See the module docstring.

    Parameters
    ----------
    gravity_m_s2 : gravity [m/s^2] (the specific-force model).
    mag_declination_rad : magnetic declination [rad], east positive; None: not known yet, IMU
        samples wait for :meth:`set_mag_declination`.
    noise, limits : filter noise and health limits.
    aux_every : IMU samples per baro and per magnetometer update.
    gps_delay_s : how long before its time stamp a GPS fix was measured [s] (0: stamped when measured).
    gps_reset_after : rejected fixes in a row that reset position and velocity to GPS.
    """

    def __init__(self, gravity_m_s2: float, *, mag_declination_rad: float | None = 0.0, noise: EkfNoise = EkfNoise(),
                 limits: HealthLimits = HealthLimits(), aux_every: int = 10, gps_delay_s: float = 0.0,
                 gps_reset_after: int = 5):
        if not 0.0 <= gps_delay_s < MAX_GAP_S:
            raise ValueError(f"gps_delay_s must be in [0, {MAX_GAP_S}) s, found {gps_delay_s}")
        if gps_reset_after < 1:
            raise ValueError(f"gps_reset_after must be at least 1, found {gps_reset_after}")
        self.g = float(gravity_m_s2)
        self.noise, self.limits, self.aux_every = noise, limits, int(aux_every)
        self.gps_delay_s, self.gps_reset_after = float(gps_delay_s), int(gps_reset_after)
        # heading of the earth field in NWU; None: not known yet (no home position), IMU samples
        # wait for set_mag_declination (the initial heading is taken from the magnetometer)
        self.mag_ref_heading = None if mag_declination_rad is None else -float(mag_declination_rad)
        kf = KalmanFilter(dim_x=_NX, dim_z=6)  # kf.x stays zero: the error is injected after each update
        kf.P = _P0.copy()
        self.kf = kf
        self.p, self.v = np.zeros(3), np.zeros(3)
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.bg, self.ba = np.zeros(3), np.zeros(3)
        self.b_baro = 0.0  # baro altitude - (baro_ref + z) [m]
        self._last_acc = np.zeros(3)
        self._Q: tuple[float, np.ndarray] | None = None  # (dt, Q) cache
        self.t_s: float | None = None  # filter time
        self._gyro = np.zeros(3)  # last raw gyro (FLU)
        self._t_gps: float | None = None  # time stamp of the last fused fix
        self._pending_gps: GpsMeasurement | None = None
        self._early_gps: GpsMeasurement | None = None  # the newest fix that came before the first IMU sample
        self._baro_ref: float | None = None
        self._baro_last: float | None = None
        self._aux_phase = 0
        self._gps_fused = False
        self._landed = False
        self._zero_vel_axis = 0
        self.counters = Counters()
        # nominal-state history (kernels.history_push) and the corrections injected into p, v so far
        self._hist = np.zeros((_HISTORY_ROWS, HISTORY_COLUMNS))
        self._hist_meta = np.zeros(2, dtype=np.int64)
        self._corr = np.zeros(6)
        self._z_gps, self._H_gps = np.zeros((6, 1)), np.zeros((6, _NX))  # written by kernels.gps_innovation
        self._h_baro = np.zeros(_NX)
        self._h_baro[2] = self._h_baro[15] = 1.0
        self._h_mag = np.zeros(_NX)
        self._h_mag[8] = 1.0
        self._h_zero_vel = np.eye(_NX)[3:6]  # (3, 16): rows of vx, vy, vz
        self._warm_up()

    def _warm_up(self) -> None:
        """Load the compiled kernels now (from numba's cache, or compile them once), not in the
        first control period; nothing of the filter changes."""
        z3 = np.zeros(3)
        hist, meta = np.zeros((2, HISTORY_COLUMNS)), np.zeros(2, dtype=np.int64)
        ins_propagate(self.p, self.v, self.q, self.bg, self.ba, self.kf.P, z3, z3, 0.004, self.g,
                      self._process_noise(0.004), hist, meta, 0.0, self._corr)
        gps_innovation(hist, meta, self._corr, 0.0, z3, z3, 0.0, self.q, z3, self.g, np.zeros((6, 1)),
                       np.zeros((6, _NX)))
        ins_output(self.p, self.v, self.q, z3, self.bg, z3, 0.0, self.kf.P, 0.0)
        nis(self.kf.P, self._H_gps, np.eye(6), np.zeros((6, 1)))
        scalar_update(self.kf.P, self._h_baro, 1.0, 0.0)

    # --- inputs ------------------------------------------------------------------------------
    def set_mag_declination(self, rad: float) -> None:
        """The magnetic declination [rad, east positive], when it was not known at construction."""
        if self.mag_ref_heading is not None:
            raise ValueError("the magnetic declination is already set")
        self.mag_ref_heading = -float(rad)

    def set_landed(self, landed: bool) -> None:
        """Whether the vehicle is on the ground (a land detector's verdict). While landed, every IMU
        sample without a GPS, baro or mag update fuses a zero-velocity pseudo-measurement (std
        ``noise.landed_vel_m_s``) on one axis, x, y, z in turn, gated like any other update: the
        velocity, the tilt and the height stay put on the ground."""
        self._landed = bool(landed)

    def on_imu(self, m: ImuMeasurement) -> None:
        starting = self.t_s is None
        self._on_imu(m)
        if starting and self.t_s is not None and self._early_gps is not None:
            g, self._early_gps = self._early_gps, None
            self._accept_gps(g)

    def _on_imu(self, m: ImuMeasurement) -> None:
        self.counters.imu += 1
        if self.mag_ref_heading is None:
            self.counters.stale += 1
            return
        if self.t_s is None:
            self._initialise(m)
        elif self.t_s - MAX_GAP_S <= m.t_s <= self.t_s:
            self.counters.stale += 1
            return
        else:
            dt_total = m.t_s - self.t_s
            if 0 < dt_total <= MAX_GAP_S:
                n = max(1, math.ceil(dt_total / MAX_SUBSTEP_S - 1e-9))
                dt = dt_total / n
                for k in range(1, n + 1):
                    self._propagate(m.gyro_rad_s, m.specific_force_m_s2, dt, self.t_s + k * dt)
                self.t_s = m.t_s
            else:  # too long to dead-reckon through, or the clock was reset: start over
                # (unhealthy until the next GPS fix)
                self.counters.restarts += 1
                self.counters.consecutive_rejections = 0
                self.kf.P = _P0.copy()
                self._gps_fused = False
                self._t_gps = None
                self._pending_gps = None
                self._initialise(m)
        self._gyro = np.asarray(m.gyro_rad_s, dtype=float)
        if m.baro_alt_m is not None:
            self._baro_last = float(m.baro_alt_m)
        if self._pending_gps is not None and self._pending_gps.t_s - self.gps_delay_s <= self.t_s + 1e-9:
            g, self._pending_gps = self._pending_gps, None
            self._fuse_gps(g)
            return  # at most one update per sample (bounded step time): baro/mag wait a sample
        self._aux_phase = (self._aux_phase + 1) % self.aux_every
        phase = self._aux_phase  # baro and mag on different samples
        if phase == 0:
            if m.baro_alt_m is not None and self._baro_ref is not None:
                self._fuse_scalar(m.baro_alt_m - self._baro_ref - self.p[2] - self.b_baro, self._h_baro,
                                  self.noise.baro_m ** 2)
        elif phase == self.aux_every // 2:
            if m.mag_gauss is not None:
                r = self._mag_residual(m.mag_gauss)
                if r is not None:
                    self._fuse_scalar(r, self._h_mag, self.noise.mag_heading_rad ** 2)
        elif self._landed:
            a = self._zero_vel_axis
            self._zero_vel_axis = (a + 1) % 3
            self._fuse_scalar(-self.v[a], self._h_zero_vel[a], self.noise.landed_vel_m_s ** 2)

    def on_gps(self, m: GpsMeasurement) -> None:
        self.counters.gps += 1
        if self.t_s is None:  # before the first IMU sample: the newest waits for it (module docstring)
            self._early_gps = m
            return
        self._accept_gps(m)

    def _accept_gps(self, m: GpsMeasurement) -> None:
        t_meas = m.t_s - self.gps_delay_s
        if abs(t_meas - self.t_s) > MAX_GAP_S:
            self.counters.stale += 1
            return
        if t_meas > self.t_s + 1e-9:
            self._pending_gps = m  # fuse once the IMU has carried the filter to its measurement time
        else:
            self._fuse_gps(m)

    def on_state(self, m: StateMeasurement) -> None:
        """State messages are not used by the INS filter (they may still be logged)."""

    # --- output ------------------------------------------------------------------------------
    def estimate(self, t_s: float) -> Estimate:
        if self.t_s is None:
            return Estimate(float(t_s), np.full(N_STATE, np.nan), np.full(N_STATE, np.inf), False, math.inf,
                            "no IMU sample yet" if self.mag_ref_heading is not None
                            else "magnetic declination not known yet (no home position)")
        state, cov = ins_output(self.p, self.v, self.q, self._gyro, self.bg, self._last_acc, t_s - self.t_s,
                                self.kf.P, self.noise.gyro_rad_s ** 2)
        d = self.kf.P.diagonal()
        age_imu = t_s - self.t_s
        age_gps = math.inf if self._t_gps is None else t_s - self._t_gps
        reason = self._unhealthy_reason(age_imu, age_gps, d)
        return Estimate(float(t_s), state, cov, reason == "", max(age_imu, age_gps), reason)

    # --- internals ---------------------------------------------------------------------------
    def _unhealthy_reason(self, age_imu: float, age_gps: float, diag: np.ndarray) -> str:
        """"" when healthy; diag = diagonal of the error covariance."""
        lim = self.limits
        d = diag.tolist()  # plain floats: these checks run every step
        if not self._gps_fused:
            return "no GPS fix fused yet"
        if age_imu > lim.imu_age_s:
            return f"IMU {age_imu:.3f} s old"
        if age_gps > lim.gps_age_s:
            return f"GPS {age_gps:.3f} s old"
        if max(d[0:3]) > lim.pos_std_m ** 2:
            return f"position std {math.sqrt(max(d[0:3])):.2f} m"
        if max(d[3:6]) > lim.vel_std_m_s ** 2:
            return f"velocity std {math.sqrt(max(d[3:6])):.2f} m/s"
        if max(d[6:9]) > lim.att_std_rad ** 2:
            return f"attitude std {math.sqrt(max(d[6:9])):.3f} rad"
        if not (math.isfinite(self.p.sum()) and math.isfinite(sum(self.q))):
            return "non-finite state"
        return ""

    def _initialise(self, m: ImuMeasurement) -> None:
        """Attitude from the specific force (level) and the magnetometer (heading); the history
        starts over at this sample."""
        f = np.asarray(m.specific_force_m_s2, dtype=float)
        phi = math.atan2(f[1], f[2])
        theta = math.atan2(-f[0], math.hypot(f[1], f[2]))
        psi = 0.0
        if m.mag_gauss is not None:
            mh = dcm_from_quat(quat_from_euler(phi, theta, 0.0)) @ np.asarray(m.mag_gauss, dtype=float)
            psi = float(wrap_pi(self.mag_ref_heading - math.atan2(mh[1], mh[0])))
        self.q = tuple(quat_from_euler(phi, theta, psi).tolist())
        self.t_s = m.t_s
        self._hist_meta[:] = 0
        history_push(self._hist, self._hist_meta, m.t_s, self.p, self.v, self._corr)

    def _propagate(self, gyro: np.ndarray, f_b: np.ndarray, dt: float, t_end: float) -> None:
        self.p, self.v, self.q, self._last_acc, self.kf.P = ins_propagate(
            self.p, self.v, self.q, self.bg, self.ba, self.kf.P, gyro, f_b, dt, self.g, self._process_noise(dt),
            self._hist, self._hist_meta, t_end, self._corr)

    def _process_noise(self, dt: float) -> np.ndarray:
        """(16,) diagonal of Q for an IMU step of dt [s]."""
        if self._Q is None or self._Q[0] != dt:
            nz = self.noise
            Q = np.zeros(_NX)
            Q[3:6] = (nz.accel_m_s2 * dt) ** 2
            Q[6:9] = (nz.gyro_rad_s * dt) ** 2
            Q[9:12] = nz.gyro_bias_rw_rad_s_sqrt_s ** 2 * dt
            Q[12:15] = nz.accel_bias_rw_m_s2_sqrt_s ** 2 * dt
            Q[15] = nz.baro_offset_rw_m_sqrt_s ** 2 * dt
            self._Q = (dt, Q)
        return self._Q[1]

    def _fuse_gps(self, m: GpsMeasurement) -> None:
        """The fix against the buffered state at its measurement time (module docstring): the first
        one and the gps_reset_after-th rejected one in a row reset position and velocity."""
        t_meas = m.t_s - self.gps_delay_s
        if not gps_innovation(self._hist, self._hist_meta, self._corr, t_meas, m.pos_m, m.vel_m_s,
                              max(self.t_s - t_meas, 0.0), self.q, self._last_acc, self.g, self._z_gps, self._H_gps):
            self.counters.stale += 1  # older than the history
            return
        h, vstd = max(m.pos_std_m[0], 0.01), max(m.pos_std_m[1], 0.01)
        vel_var = self.noise.gps_vel_m_s ** 2
        R = np.diag((h * h, h * h, vstd * vstd, vel_var, vel_var, vel_var))
        c = self.counters
        if not self._gps_fused:
            self._reset_to_gps(R)
            self._gps_fused = True
            if self._baro_last is not None:
                self._baro_ref = self._baro_last - self.p[2] - self.b_baro
        elif nis(self.kf.P, self._H_gps, R, self._z_gps) <= CHI2_999[6]:
            c.consecutive_rejections = 0
            x, self.kf.P = kf_update(self.kf.x, self.kf.P, self._z_gps, R, self._H_gps)
            self._inject(x[:, 0])
        else:
            c.rejected += 1
            c.gps_rejected += 1
            c.consecutive_rejections += 1
            if c.consecutive_rejections < self.gps_reset_after:
                return
            self._reset_to_gps(R)
            c.gps_resets += 1
            c.consecutive_rejections = 0
        self._t_gps = m.t_s

    def _reset_to_gps(self, R: np.ndarray) -> None:
        """Position and velocity <- the fix of the innovation ``_z_gps`` (moved to the filter time
        by the buffered motion), their covariance <- R (6, 6), uncorrelated with the other states;
        the baro offset takes the height step (the baro residual is unchanged: GPS calibrates it)."""
        dz = self._z_gps[:, 0]
        self.p = self.p + dz[0:3]
        self.v = self.v + dz[3:6]
        self._corr += dz
        self.b_baro -= float(dz[2])
        P = self.kf.P
        P[0:6, :] = 0.0
        P[:, 0:6] = 0.0
        P[0:6, 0:6] = R

    def _mag_residual(self, mag_b: np.ndarray) -> float | None:
        mw = dcm_from_quat(self.q) @ np.asarray(mag_b, dtype=float)
        if math.hypot(mw[0], mw[1]) < 1e-6:
            return None
        return float(wrap_pi(self.mag_ref_heading - math.atan2(mw[1], mw[0])))

    def _fuse_scalar(self, y: float, h: np.ndarray, r: float) -> None:
        """Gated update by one scalar measurement: residual y, row h (16,), variance r."""
        nis_y, dx, P_post = scalar_update(self.kf.P, h, r, y)
        if not nis_y <= CHI2_999[1]:  # also NaN
            self.counters.rejected += 1
            return
        self.kf.P = P_post
        self._inject(dx)

    def _inject(self, dx: np.ndarray) -> None:
        """Add the error-state estimate dx (16,) to the nominal state."""
        self.p = self.p + dx[0:3]
        self.v = self.v + dx[3:6]
        self._corr += dx[0:6]
        self.q = qnormalise(qmul(qexp(*dx[6:9].tolist()), self.q))
        self.bg = self.bg + dx[9:12]
        self.ba = self.ba + dx[12:15]
        self.b_baro += float(dx[15])
