"""State estimation for the service: the 12-state paper vector and its covariance from
measurements the link has already put in the paper frame (world NWU z up, body FLU).

Two filters share one interface (``on_imu``, ``on_gps``, ``on_state``, ``estimate(t_s)``):

:class:`InsEkf` (source "sensors") - error-state EKF with 16 error states
    [dp (3) m, dv (3) m/s, dtheta (3) rad world-frame attitude error, dbg (3) rad/s gyro bias,
    dba (3) m/s^2 accel bias, db (1) m baro offset] around a nominal position, velocity,
    quaternion and biases. IMU propagation at the sensor rate (gyro, specific force); GPS
    position + velocity update; baro height (its offset is a state, so GPS calibrates it) and
    magnetometer heading, each every ``aux_every`` IMU samples (25 Hz at 250 Hz), staggered so
    that a sample carries at most one update (GPS, baro or mag): a bounded step time.
    filterpy's KalmanFilter holds the error covariance; the 6-D GPS update is filterpy's
    Joseph-form ``update`` (its functional form: the object's method also deep-copies z and keeps
    prior/posterior copies, most of the cost of the 10 Hz fix), the scalar baro and mag updates a
    compiled Joseph form; the error is injected and reset after each update. The IMU-rate step
    (nominal state and P <- F P F^T + Q) is one compiled kernel, :func:`_ins_propagate`: it runs
    every sample. GPS fixes beyond the innovation gate are rejected; after 2 x max_rejections in
    a row one is accepted (re-converge on GPS rather than drift on the IMU).
:class:`StateKf` (source "state") - linear KF on full or partial state messages
    (HIL_STATE_QUATERNION / ODOMETRY: all 12; ATTITUDE or LOCAL_POSITION_NED: 6) with a
    constant-velocity / constant-rate model.

Rates, latency, gaps: ``estimate(t_s)`` predicts to the control time; a measurement stamped
before the filter time is moved forward by its lag (constant-velocity), one stamped after it is
held until the filter reaches its time; IMU gaps are propagated in sub-steps of <= 10 ms (after
a gap over 1 s, or a clock reset, the filters start over; the INS filter is unhealthy until the
next GPS fix); GPS
innovations are gated (normalised innovation squared against chi-square 99.9 %).

``healthy`` (:class:`HealthLimits`): initialised, IMU age <= 50 ms, GPS / state-message age
<= 0.5 s / 0.2 s, position std <= 1 m, velocity std <= 0.5 m/s, attitude std <= 0.1 rad, and
fewer than 5 consecutive rejected GPS innovations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from filterpy.kalman import KalmanFilter
from filterpy.kalman import update as kf_update  # the functional form: no copies of z, prior, posterior
from numba import njit

from rossgc_mav.core.frames import dcm_from_quat, dcm_into, quat_from_euler, wrap_pi
from rossgc_mav.core.vehicle import N_STATE
from rossgc_mav.flight.messages import Estimate, GpsMeasurement, ImuMeasurement, StateMeasurement

__all__ = ["ESTIMATORS", "EkfNoise", "HealthLimits", "InsEkf", "StateKf", "make_estimator"]

_CHI2_999 = {1: 10.83, 6: 22.46}  # chi-square 99.9 % quantiles by degrees of freedom
_NX = 16  # error states
_P0 = np.diag([100.0] * 3 + [4.0] * 3 + [0.05] * 3 + [1e-4] * 3 + [0.05] * 3 + [1.0])  # initial error covariance
_MAX_SUBSTEP_S = 0.01
_MAX_GAP_S = 1.0  # longer IMU gaps are not propagated through (the filter goes unhealthy on age)


@dataclass(frozen=True)
class HealthLimits:
    imu_age_s: float = 0.05
    gps_age_s: float = 0.5
    state_age_s: float = 0.2
    pos_std_m: float = 1.0
    vel_std_m_s: float = 0.5
    att_std_rad: float = 0.1
    max_rejections: int = 5  # consecutive gated GPS / state innovations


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


def make_estimator(source: str, *, gravity_m_s2: float, mag_declination_rad: float | None = 0.0,
                   limits: HealthLimits = HealthLimits()) -> InsEkf | StateKf:
    """The estimator for a measurement source, one of :data:`ESTIMATORS`: "sensors" (INS EKF on
    IMU + GPS + baro + mag) or "state" (state KF on state messages).

    Parameters
    ----------
    source : key of ESTIMATORS (the service's --source).
    gravity_m_s2 : gravity [m/s^2] (the INS EKF's specific-force model).
    mag_declination_rad : magnetic declination [rad], east positive; None: set later
        (InsEkf.set_mag_declination). The state KF uses neither.
    limits : health limits.
    """
    try:
        factory = ESTIMATORS[source]
    except KeyError:
        raise ValueError(f"estimator source must be one of {', '.join(map(repr, ESTIMATORS))}, "
                         f"found {source!r}") from None
    return factory(gravity_m_s2=gravity_m_s2, mag_declination_rad=mag_declination_rad, limits=limits)


# --- quaternion helpers ([w, x, y, z] tuples, body -> world; compiled, also called from Python) ----
@njit(cache=True)
def _qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


@njit(cache=True)
def _qexp(vx, vy, vz):
    """Quaternion of the rotation vector (vx, vy, vz) [rad]."""
    a = math.sqrt(vx * vx + vy * vy + vz * vz)
    s = 0.5 if a < 1e-12 else math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), s * vx, s * vy, s * vz)


@njit(cache=True)
def _qnormalise(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


# The kernels below are plain loops on purpose: numba compiles them in about a second, against
# several seconds for the same maths written with @ and fancy slicing (paid on a fresh machine).
@njit(cache=True)
def _left_mul(A, B):
    """A @ B, skipping the zeros of A (F, H and I - K h are mostly zeros). With P symmetric,
    A P A^T = _left_mul(A, _left_mul(A, P).T)."""
    C = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            if a != 0.0:
                for j in range(B.shape[1]):
                    C[i, j] += a * B[k, j]
    return C


@njit(cache=True)
def _ins_propagate(p, v, q, bg, ba, P, gyro, f_b, dt, g, Qdiag):
    """One IMU step of InsEkf: strapdown p, v, q (tuple [w x y z]) with body rate gyro - bg and
    specific force f_b - ba (FLU) over dt [s], and the error covariance P <- F P F^T + diag(Qdiag)
    for the 16 error states of the module docstring. Returns (p, v, q, world acceleration, P)."""
    R = np.empty((3, 3))
    dcm_into(q, R)
    Rf, acc, p2, v2 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        Rf[i] = R[i, 0] * (f_b[0] - ba[0]) + R[i, 1] * (f_b[1] - ba[1]) + R[i, 2] * (f_b[2] - ba[2])
        acc[i] = Rf[i] - (g if i == 2 else 0.0)
        p2[i] = p[i] + v[i] * dt + 0.5 * dt * dt * acc[i]
        v2[i] = v[i] + acc[i] * dt
    qw, qx, qy, qz = _qmul(q, _qexp((gyro[0] - bg[0]) * dt, (gyro[1] - bg[1]) * dt, (gyro[2] - bg[2]) * dt))
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    F = np.zeros((16, 16))
    for i in range(16):
        F[i, i] = 1.0
    for i in range(3):
        F[i, 3 + i] = dt
        for j in range(3):
            F[3 + i, 12 + j] = -dt * R[i, j]
            F[6 + i, 9 + j] = -dt * R[i, j]
    # F[3:6, 6:9] = skew(-dt Rf)
    F[3, 7], F[3, 8] = dt * Rf[2], -dt * Rf[1]
    F[4, 6], F[4, 8] = -dt * Rf[2], dt * Rf[0]
    F[5, 6], F[5, 7] = dt * Rf[1], -dt * Rf[0]
    P2 = _left_mul(F, _left_mul(F, P).T)
    for i in range(16):
        P2[i, i] += Qdiag[i]
    return p2, v2, (qw / n, qx / n, qy / n, qz / n), acc, P2


@njit(cache=True)
def _ins_output(p, v, q, gyro, bg, acc, lead, P, gyro_var):
    """(state (12,), variances (12,)) of InsEkf in the paper order at lead [s] after the filter
    time: the nominal state extrapolated with the last acceleration and body rate (the filter is
    not propagated), attitude variances mapped from the world rotation error to ZYX Euler."""
    state, cov = np.empty(N_STATE), np.empty(N_STATE)
    lead = max(lead, 0.0)
    for i in range(3):
        state[i] = p[i] + v[i] * lead + 0.5 * acc[i] * lead * lead
        state[6 + i] = v[i] + acc[i] * lead
        state[9 + i] = gyro[i] - bg[i]
    q = _qmul(q, _qexp(state[9] * lead, state[10] * lead, state[11] * lead))
    w, x, y, z = q
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    state[3], state[4], state[5] = phi, theta, math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    R = np.empty((3, 3))
    dcm_into(q, R)
    sf, cf, ct, tt = math.sin(phi), math.cos(phi), math.cos(theta), math.tan(theta)
    Wm = np.empty((3, 3))  # euler_dot = Wm body rate
    Wm[0, 0], Wm[0, 1], Wm[0, 2] = 1.0, sf * tt, cf * tt
    Wm[1, 0], Wm[1, 1], Wm[1, 2] = 0.0, cf, -sf
    Wm[2, 0], Wm[2, 1], Wm[2, 2] = 0.0, sf / ct, cf / ct
    J = np.zeros((3, 3))  # world rotation error -> Euler error: Wm R^T
    for i in range(3):
        for j in range(3):
            for k in range(3):
                J[i, j] += Wm[i, k] * R[j, k]
    for i in range(3):
        c = 0.0
        for j in range(3):
            for k in range(3):
                c += J[i, j] * P[6 + j, 6 + k] * J[i, k]
        cov[i], cov[3 + i], cov[6 + i], cov[9 + i] = P[i, i], c, P[3 + i, 3 + i], gyro_var + P[9 + i, 9 + i]
    return state, cov


@njit(cache=True)
def _nis(P, H, R, z):
    """Normalised innovation squared z^T (H P H^T + R)^-1 z (z (k, 1)); inf if S is not positive definite."""
    n = H.shape[0]
    S = R + _left_mul(H, _left_mul(H, P).T)
    L = np.zeros((n, n))  # Cholesky, then one forward substitution: nis = |L^-1 z|^2
    y = np.empty(n)
    nis = 0.0
    for j in range(n):
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return np.inf
        L[j, j] = math.sqrt(d)
        for i in range(j + 1, n):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
        s = z[j, 0]
        for k in range(j):
            s -= L[j, k] * y[k]
        y[j] = s / L[j, j]
        nis += y[j] * y[j]
    return nis


@njit(cache=True)
def _scalar_update(P, h, r, y):
    """Kalman update of the error state (prior 0) by one scalar measurement with residual y,
    row h (n,) and variance r: (nis, dx (n,), P in Joseph form (I - K h) P (I - K h)^T + r K K^T)."""
    n = P.shape[0]
    Ph = np.zeros(n)
    for i in range(n):
        for j in range(n):
            Ph[i] += P[i, j] * h[j]
    s = r
    for i in range(n):
        s += h[i] * Ph[i]
    if not s > 0.0:
        return np.inf, np.zeros(n), P.copy()
    K = Ph / s
    A = np.zeros((n, n))  # I - K h
    for i in range(n):
        for j in range(n):
            A[i, j] = (1.0 if i == j else 0.0) - K[i] * h[j]
    P2 = _left_mul(A, _left_mul(A, P).T)
    for i in range(n):
        for j in range(n):
            P2[i, j] += r * K[i] * K[j]
    return y * y / s, K * y, P2


@dataclass
class _Counters:
    imu: int = 0
    gps: int = 0
    state: int = 0
    rejected: int = 0  # gated innovations
    stale: int = 0  # measurements too old (or too far ahead) to use
    restarts: int = 0  # re-initialisations after an IMU gap longer than 1 s or a clock reset
    consecutive_rejections: int = 0


class InsEkf:
    """Error-state INS EKF on IMU + GPS (+ baro, mag). See the module docstring."""

    def __init__(self, gravity_m_s2: float, *, mag_declination_rad: float | None = 0.0, noise: EkfNoise = EkfNoise(),
                 limits: HealthLimits = HealthLimits(), aux_every: int = 10):
        self.g = float(gravity_m_s2)
        self.noise, self.limits, self.aux_every = noise, limits, int(aux_every)
        # heading of the earth field in NWU; None: not known yet (no home position), IMU samples
        # wait for set_mag_declination (the initial heading is taken from the magnetometer)
        self.mag_ref_heading = None if mag_declination_rad is None else -float(mag_declination_rad)
        kf = KalmanFilter(dim_x=_NX, dim_z=6)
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
        self._t_gps: float | None = None
        self._pending_gps: GpsMeasurement | None = None
        self._baro_ref: float | None = None
        self._baro_last: float | None = None
        self._aux_phase = 0
        self._gps_fused = False
        self.counters = _Counters()
        self._H_gps = np.zeros((6, _NX))
        self._H_gps[0:6, 0:6] = np.eye(6)
        self._H_baro = np.zeros((1, _NX))
        self._H_baro[0, 2] = self._H_baro[0, 15] = 1.0
        self._H_mag = np.zeros((1, _NX))
        self._H_mag[0, 8] = 1.0
        self._warm_up()

    def _warm_up(self) -> None:
        """Load the compiled kernels now (from numba's cache, or compile them once), not in the
        first control period; nothing of the filter changes."""
        z3 = np.zeros(3)
        _ins_propagate(self.p, self.v, self.q, self.bg, self.ba, self.kf.P, z3, z3, 0.004, self.g,
                       self._process_noise(0.004))
        _ins_output(self.p, self.v, self.q, z3, self.bg, z3, 0.0, self.kf.P, 0.0)
        _nis(self.kf.P, self._H_gps, np.eye(6), np.zeros((6, 1)))
        _scalar_update(self.kf.P, self._H_baro[0], 1.0, 0.0)

    # --- inputs ------------------------------------------------------------------------------
    def set_mag_declination(self, rad: float) -> None:
        """The magnetic declination [rad, east positive], when it was not known at construction."""
        if self.mag_ref_heading is not None:
            raise ValueError("the magnetic declination is already set")
        self.mag_ref_heading = -float(rad)

    def on_imu(self, m: ImuMeasurement) -> None:
        self.counters.imu += 1
        if self.mag_ref_heading is None:
            self.counters.stale += 1
            return
        if self.t_s is None:
            self._initialise(m)
        elif self.t_s - _MAX_GAP_S <= m.t_s <= self.t_s:
            self.counters.stale += 1
            return
        else:
            dt_total = m.t_s - self.t_s
            if 0 < dt_total <= _MAX_GAP_S:
                n = max(1, math.ceil(dt_total / _MAX_SUBSTEP_S - 1e-9))
                for _ in range(n):
                    self._propagate(m.gyro_rad_s, m.specific_force_m_s2, dt_total / n)
                self.t_s = m.t_s
            else:  # too long to dead-reckon through, or the clock was reset: start over
                # (unhealthy until the next GPS fix)
                self.counters.restarts += 1
                self.kf.P = _P0.copy()
                self._gps_fused = False
                self._t_gps = None
                self._pending_gps = None
                self._initialise(m)
        self._gyro = np.asarray(m.gyro_rad_s, dtype=float)
        if m.baro_alt_m is not None:
            self._baro_last = float(m.baro_alt_m)
        if self._pending_gps is not None and self._pending_gps.t_s <= self.t_s + 1e-9:
            g, self._pending_gps = self._pending_gps, None
            self._fuse_gps(g)
            return  # at most one update per sample (bounded step time): baro/mag wait a sample
        self._aux_phase = (self._aux_phase + 1) % self.aux_every
        phase = self._aux_phase  # baro and mag on different samples
        if phase == 0:
            if m.baro_alt_m is not None and self._baro_ref is not None:
                self._update(np.array([[m.baro_alt_m - self._baro_ref - self.p[2] - self.b_baro]]), self._H_baro,
                             np.array([[self.noise.baro_m ** 2]]), gate=_CHI2_999[1], counted=False)
        elif phase == self.aux_every // 2:
            if m.mag_gauss is not None:
                r = self._mag_residual(m.mag_gauss)
                if r is not None:
                    self._update(np.array([[r]]), self._H_mag, np.array([[self.noise.mag_heading_rad ** 2]]),
                                 gate=_CHI2_999[1], counted=False)

    def on_gps(self, m: GpsMeasurement) -> None:
        self.counters.gps += 1
        if self.t_s is None or abs(m.t_s - self.t_s) > _MAX_GAP_S:
            self.counters.stale += 1
            return
        if m.t_s > self.t_s + 1e-9:
            self._pending_gps = m  # fuse once the IMU has carried the filter to its time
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
        state, cov = _ins_output(self.p, self.v, self.q, self._gyro, self.bg, self._last_acc, t_s - self.t_s,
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
        if self.counters.consecutive_rejections >= lim.max_rejections:
            return f"{self.counters.consecutive_rejections} GPS innovations rejected in a row"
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
        f = np.asarray(m.specific_force_m_s2, dtype=float)
        phi = math.atan2(f[1], f[2])
        theta = math.atan2(-f[0], math.hypot(f[1], f[2]))
        psi = 0.0
        if m.mag_gauss is not None:
            mh = dcm_from_quat(quat_from_euler(phi, theta, 0.0)) @ np.asarray(m.mag_gauss, dtype=float)
            psi = float(wrap_pi(self.mag_ref_heading - math.atan2(mh[1], mh[0])))
        self.q = tuple(quat_from_euler(phi, theta, psi).tolist())
        self.t_s = m.t_s

    def _propagate(self, gyro: np.ndarray, f_b: np.ndarray, dt: float) -> None:
        self.p, self.v, self.q, self._last_acc, self.kf.P = _ins_propagate(
            self.p, self.v, self.q, self.bg, self.ba, self.kf.P, gyro, f_b, dt, self.g, self._process_noise(dt))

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
        lag = self.t_s - m.t_s  # >= 0: move the fix forward to the filter time
        pos = np.asarray(m.pos_m, dtype=float) + np.asarray(m.vel_m_s, dtype=float) * lag
        h, vstd = max(m.pos_std_m[0], 0.01), max(m.pos_std_m[1], 0.01)
        vel_var = self.noise.gps_vel_m_s ** 2
        R = np.diag([h * h, h * h, vstd * vstd] + [vel_var] * 3) + np.eye(6) * (vel_var * lag * lag)
        z = np.concatenate([pos - self.p, np.asarray(m.vel_m_s, dtype=float) - self.v])[:, None]
        if self._update(z, self._H_gps, R, gate=_CHI2_999[6] if self._gps_fused else math.inf, counted=True):
            self._t_gps = m.t_s
            if not self._gps_fused and self._baro_last is not None:
                self._baro_ref = self._baro_last - self.p[2]
            self._gps_fused = True

    def _mag_residual(self, mag_b: np.ndarray) -> float | None:
        mw = dcm_from_quat(self.q) @ np.asarray(mag_b, dtype=float)
        if math.hypot(mw[0], mw[1]) < 1e-6:
            return None
        return float(wrap_pi(self.mag_ref_heading - math.atan2(mw[1], mw[0])))

    def _update(self, z: np.ndarray, H: np.ndarray, R: np.ndarray, gate: float, counted: bool) -> bool:
        """Gated error-state update, then injection into the nominal state. True if fused.
        A scalar measurement (baro, mag heading: one in five samples) takes the compiled
        :func:`_scalar_update`; the 6-D GPS fix takes filterpy's ``update``."""
        kf = self.kf
        scalar = H.shape[0] == 1
        if scalar:
            nis, dx, P_post = _scalar_update(kf.P, H[0], float(R[0, 0]), float(z[0, 0]))
        else:
            nis = _nis(kf.P, H, R, z)
        if not math.isfinite(nis) or nis > gate:
            self.counters.rejected += 1
            if counted:
                self.counters.consecutive_rejections += 1
                if self.counters.consecutive_rejections >= 2 * self.limits.max_rejections:
                    gate = math.inf  # persistent disagreement: accept (reset to the measurement)
                else:
                    return False
            else:
                return False
        if counted:
            self.counters.consecutive_rejections = 0
        if scalar:
            kf.P = P_post
        else:
            x, kf.P = kf_update(kf.x, kf.P, z, R, H)
            dx = x[:, 0]
        self.p = self.p + dx[0:3]
        self.v = self.v + dx[3:6]
        self.q = _qnormalise(_qmul(_qexp(*dx[6:9].tolist()), self.q))
        self.bg = self.bg + dx[9:12]
        self.ba = self.ba + dx[12:15]
        self.b_baro += float(dx[15])
        kf.x = np.zeros((_NX, 1))
        return True


class StateKf:
    """Linear KF on state messages: constant velocity / constant body rate, 12 states."""

    def __init__(self, *, limits: HealthLimits = HealthLimits(), accel_std_m_s2: float = 2.0,
                 ang_accel_std_rad_s2: float = 5.0):
        self.limits = limits
        self.q_acc, self.q_ang = accel_std_m_s2, ang_accel_std_rad_s2
        kf = KalmanFilter(dim_x=N_STATE, dim_z=N_STATE)
        kf.P = np.eye(N_STATE) * 100.0
        self.kf = kf
        self.t_s: float | None = None
        self._t_meas: float | None = None
        self.counters = _Counters()
        self._A = np.zeros((N_STATE, N_STATE))
        self._A[0:3, 6:9] = np.eye(3)
        self._A[3:6, 9:12] = np.eye(3)  # small-angle: euler rates ~ body rates

    def on_imu(self, m: ImuMeasurement) -> None:
        """IMU samples are not used by the state filter."""

    def on_gps(self, m: GpsMeasurement) -> None:
        """GPS fixes are not used by the state filter."""

    def on_state(self, m: StateMeasurement) -> None:
        self.counters.state += 1
        idx = np.asarray(m.index, dtype=int)
        if self.t_s is not None and m.t_s < self.t_s - _MAX_GAP_S:  # the clock was reset: start over
            self.t_s, self._t_meas = None, None
            self.kf.P = np.eye(N_STATE) * 100.0
            self.counters.restarts += 1
        if self.t_s is None:
            x = np.zeros(N_STATE)
            x[idx] = m.values
            self.kf.x = x[:, None]
            self.t_s = m.t_s
        elif m.t_s > self.t_s:
            self._predict(m.t_s)
        x = self.kf.x[:, 0]
        lag = self.t_s - m.t_s
        z = np.asarray(m.values, dtype=float) + lag * (self._A @ x)[idx]  # move a late message forward
        ang = (idx >= 3) & (idx <= 5)
        z[ang] = x[idx[ang]] + wrap_pi(z[ang] - x[idx[ang]])
        H = np.eye(N_STATE)[idx]
        self.kf.update(z[:, None], R=np.diag(np.asarray(m.std, dtype=float) ** 2), H=H)
        self.kf.x[3:6, 0] = wrap_pi(self.kf.x[3:6, 0])
        self._t_meas = m.t_s if self._t_meas is None else max(self._t_meas, m.t_s)

    def _predict(self, t_s: float) -> None:
        dt = t_s - self.t_s
        F = np.eye(N_STATE) + self._A * dt
        Q = np.zeros(N_STATE)
        Q[0:3] = (0.5 * self.q_acc * dt * dt) ** 2
        Q[6:9] = (self.q_acc * dt) ** 2
        Q[3:6] = (0.5 * self.q_ang * dt * dt) ** 2
        Q[9:12] = (self.q_ang * dt) ** 2
        self.kf.predict(F=F, Q=np.diag(Q))
        self.t_s = t_s

    def estimate(self, t_s: float) -> Estimate:
        if self.t_s is None:
            return Estimate(float(t_s), np.full(N_STATE, np.nan), np.full(N_STATE, np.inf), False, math.inf,
                            "no state message yet")
        if t_s > self.t_s:
            self._predict(t_s)
        d = np.diag(self.kf.P).copy()
        age = t_s - self._t_meas
        lim = self.limits
        reason = ""
        if age > lim.state_age_s:
            reason = f"state message {age:.3f} s old"
        elif d[0:3].max() > lim.pos_std_m ** 2:
            reason = f"position std {math.sqrt(d[0:3].max()):.2f} m"
        elif d[6:9].max() > lim.vel_std_m_s ** 2:
            reason = f"velocity std {math.sqrt(d[6:9].max()):.2f} m/s"
        elif d[3:6].max() > lim.att_std_rad ** 2:
            reason = f"attitude std {math.sqrt(d[3:6].max()):.3f} rad"
        return Estimate(float(t_s), self.kf.x[:, 0].copy(), d, reason == "", age, reason)


def _ins_ekf(*, gravity_m_s2: float, mag_declination_rad: float | None, limits: HealthLimits) -> InsEkf:
    return InsEkf(gravity_m_s2, mag_declination_rad=mag_declination_rad, limits=limits)


def _state_kf(*, gravity_m_s2: float, mag_declination_rad: float | None, limits: HealthLimits) -> StateKf:
    return StateKf(limits=limits)  # state messages carry attitude and velocity: no gravity, no field


# measurement source -> estimator factory (make_estimator; the --source choices of rossgc serve / fly)
ESTIMATORS: dict[str, Callable[..., InsEkf | StateKf]] = {"sensors": _ins_ekf, "state": _state_kf}
