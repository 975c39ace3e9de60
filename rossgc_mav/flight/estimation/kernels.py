"""The compiled (numba) kernels of the INS EKF (rossgc_mav.flight.estimation.ins_ekf): quaternion
helpers, the IMU-rate propagation with its nominal-state history, the output mapping, the gating and
the scalar update, and the delayed-fix innovation. Error-state order (16): dp (3) m, dv (3) m/s,
dtheta (3) rad world-frame attitude error, dbg (3) rad/s gyro bias, dba (3) m/s^2 accel bias, db (1) m
baro offset. Quaternions are [w, x, y, z] tuples, body -> world; frames NWU / FLU.

The kernels are plain loops on purpose: numba compiles them in about a second, against several
seconds for the same maths written with @ and fancy slicing (paid on a fresh machine).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from rossgc_mav.core.frames import dcm_into
from rossgc_mav.core.vehicle import N_STATE

__all__ = ["HISTORY_COLUMNS", "gps_innovation", "history_push", "ins_output", "ins_propagate", "left_mul", "nis",
           "qexp", "qmul", "qnormalise", "scalar_update"]

HISTORY_COLUMNS = 7  # a history row: t [s], p (3) [m], v (3) [m/s]


@njit(cache=True)
def qmul(a, b):
    """Quaternion product a b (rotation b, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


@njit(cache=True)
def qexp(vx, vy, vz):
    """Quaternion of the rotation vector (vx, vy, vz) [rad]."""
    a = math.sqrt(vx * vx + vy * vy + vz * vz)
    s = 0.5 if a < 1e-12 else math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), s * vx, s * vy, s * vz)


@njit(cache=True)
def qnormalise(q):
    """q / |q|."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@njit(cache=True)
def left_mul(A, B):
    """A @ B, skipping the zeros of A (F, H and I - K h are mostly zeros). With P symmetric,
    A P A^T = left_mul(A, left_mul(A, P).T)."""
    C = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for k in range(A.shape[1]):
            a = A[i, k]
            if a != 0.0:
                for j in range(B.shape[1]):
                    C[i, j] += a * B[k, j]
    return C


@njit(cache=True)
def ins_propagate(p, v, q, bg, ba, P, gyro, f_b, dt, g, Qdiag, hist, meta, t_end, corr):
    """One IMU step of InsEkf: strapdown p, v, q (tuple [w x y z]) with body rate gyro - bg and
    specific force f_b - ba (FLU) over dt [s], and the error covariance P <- F P F^T + diag(Qdiag)
    for the 16 error states of the module docstring; the new p, v at t_end [s] go into the history
    (:func:`history_push`). Returns (p, v, q, world acceleration, P)."""
    R = np.empty((3, 3))
    dcm_into(q, R)
    Rf, acc, p2, v2 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for i in range(3):
        Rf[i] = R[i, 0] * (f_b[0] - ba[0]) + R[i, 1] * (f_b[1] - ba[1]) + R[i, 2] * (f_b[2] - ba[2])
        acc[i] = Rf[i] - (g if i == 2 else 0.0)
        p2[i] = p[i] + v[i] * dt + 0.5 * dt * dt * acc[i]
        v2[i] = v[i] + acc[i] * dt
    qw, qx, qy, qz = qmul(q, qexp((gyro[0] - bg[0]) * dt, (gyro[1] - bg[1]) * dt, (gyro[2] - bg[2]) * dt))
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
    P2 = left_mul(F, left_mul(F, P).T)
    for i in range(16):
        P2[i, i] += Qdiag[i]
    history_push(hist, meta, t_end, p2, v2, corr)
    return p2, v2, (qw / n, qx / n, qy / n, qz / n), acc, P2


@njit(cache=True)
def history_push(hist, meta, t, p, v, corr):
    """Append the nominal p (3,) [m], v (3,) [m/s] at t [s] to the ring buffer hist (n, 7) of
    rows [t, p - corr[0:3], v - corr[3:6]]; meta (2,) int = [newest row, rows held]. corr (6,) is
    the sum of every correction injected into p, v so far: a row plus the corr of a later time is
    the nominal state at its time with the corrections made since (:func:`gps_innovation`)."""
    head = (meta[0] + 1) % hist.shape[0]
    hist[head, 0] = t
    for i in range(3):
        hist[head, 1 + i] = p[i] - corr[i]
        hist[head, 4 + i] = v[i] - corr[3 + i]
    meta[0] = head
    meta[1] = min(meta[1] + 1, hist.shape[0])


@njit(cache=True)
def gps_innovation(hist, meta, corr, t_meas, pos, vel, lag, q, acc, g, z, H):
    """Innovation z (6, 1) <- [pos - p(t_meas), vel - v(t_meas)] of a GPS fix measured at t_meas [s]
    against the nominal state of the history (interpolated between its rows, with the corrections
    made since), and H (6, 16) <- the first six rows of Phi(lag)^-1 ~ I - F_c lag, the fix's view of
    the error state at the filter time, lag [s] later: e_p(t_meas) = e_p - lag e_v and
    e_v(t_meas) = e_v + lag ([R f]x dtheta + R dba), with R of q (tuple) and R f = acc + g e_z
    (world acceleration acc (3,) of the last step). False (z, H untouched) when t_meas is older
    than the oldest row."""
    cap, head, n = hist.shape[0], meta[0], meta[1]
    newer = -1
    for k in range(n):
        i = (head - k) % cap
        if hist[i, 0] <= t_meas:
            w = 0.0
            if newer >= 0 and hist[newer, 0] > hist[i, 0]:
                w = (t_meas - hist[i, 0]) / (hist[newer, 0] - hist[i, 0])
            j = i if newer < 0 else newer
            for c in range(3):
                z[c, 0] = pos[c] - ((1.0 - w) * hist[i, 1 + c] + w * hist[j, 1 + c] + corr[c])
                z[3 + c, 0] = vel[c] - ((1.0 - w) * hist[i, 4 + c] + w * hist[j, 4 + c] + corr[3 + c])
            R = np.empty((3, 3))
            dcm_into(q, R)
            f0, f1, f2 = acc[0], acc[1], acc[2] + g
            H[:, :] = 0.0
            for c in range(6):
                H[c, c] = 1.0
            for c in range(3):
                H[c, 3 + c] = -lag
                for d in range(3):
                    H[3 + c, 12 + d] = lag * R[c, d]
            H[3, 7], H[3, 8] = -lag * f2, lag * f1  # lag [R f]x
            H[4, 6], H[4, 8] = lag * f2, -lag * f0
            H[5, 6], H[5, 7] = -lag * f1, lag * f0
            return True
        newer = i
    return False


@njit(cache=True)
def ins_output(p, v, q, gyro, bg, acc, lead, P, gyro_var):
    """(state (12,), variances (12,)) of the INS EKF in the paper order at lead [s] after the filter
    time: the nominal state extrapolated with the last acceleration and body rate (the filter is
    not propagated), attitude variances mapped from the world rotation error to ZYX Euler."""
    state, cov = np.empty(N_STATE), np.empty(N_STATE)
    lead = max(lead, 0.0)
    for i in range(3):
        state[i] = p[i] + v[i] * lead + 0.5 * acc[i] * lead * lead
        state[6 + i] = v[i] + acc[i] * lead
        state[9 + i] = gyro[i] - bg[i]
    q = qmul(q, qexp(state[9] * lead, state[10] * lead, state[11] * lead))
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
def nis(P, H, R, z):
    """Normalised innovation squared z^T (H P H^T + R)^-1 z (z (k, 1)); inf if S is not positive definite."""
    n = H.shape[0]
    S = R + left_mul(H, left_mul(H, P).T)
    L = np.zeros((n, n))  # Cholesky, then one forward substitution: nis = |L^-1 z|^2
    y = np.empty(n)
    total = 0.0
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
        total += y[j] * y[j]
    return total


@njit(cache=True)
def scalar_update(P, h, r, y):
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
    P2 = left_mul(A, left_mul(A, P).T)
    for i in range(n):
        for j in range(n):
            P2[i, j] += r * K[i] * K[j]
    return y * y / s, K * y, P2
