"""Minimum-snap reference trajectories through timed waypoints (paper §V-B, Mellinger & Kumar).

Each axis is an independent piecewise 7th-order polynomial. Per axis we solve the QP
    minimise  sum_j int_0^{T_j} (d^4 p_j / dt^4)^2 dt
    s.t.      p_j(0) = w_j, p_j(T_j) = w_{j+1}               (pass through the waypoints on time)
              derivatives 1..3 zero at the first and last waypoint (start and end at rest)
              derivatives 1..3 continuous at every interior waypoint
through its KKT system. Optimality makes derivatives 4..6 continuous too (free interior
derivatives of a min-snap solution), so the reference is C^6.

Positions in the paper frame (world NWU, z up) [m], times [s]. numpy only.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import numpy as np

__all__ = ["Trajectory", "min_snap", "TABLE6_WAYPOINTS_M", "TABLE6_TIMES_S"]

ORDER = 7  # polynomial degree per segment
_NC = ORDER + 1  # coefficients per segment
_SNAP = 4  # derivative that is minimised
_REST = 3  # derivatives pinned to zero at both ends / continuous at interior waypoints

# Paper Table 6: S-shaped path, positions [m] (NWU) and arrival times [s].
TABLE6_WAYPOINTS_M = np.array([[0.0, 0.0, 0.0], [3.0, 3.0, 0.0], [6.0, 0.0, 0.0],
                               [9.0, -3.0, 0.0], [12.0, 0.0, 0.0]])
TABLE6_TIMES_S = np.array([0.0, 5.0, 9.0, 13.0, 18.0])


# _FALLING[d, k] = k! / (k - d)! for k >= d, else 0: the d-th derivative's factor on t^(k - d)
_FALLING = np.array([[factorial(k) / factorial(k - d) if k >= d else 0.0 for k in range(_NC)] for d in range(_NC)])


def _basis(tau: float, d: int) -> np.ndarray:
    """(8,) row: d-th derivative of [1, t, ..., t^7] at t = tau."""
    row = np.zeros(_NC)
    row[d:] = _FALLING[d, d:] * float(tau) ** np.arange(_NC - d)
    return row


def _snap_cost(T: float) -> np.ndarray:
    """(8, 8) Q with c^T Q c = int_0^T (p'''')^2 dt for p = sum c_k t^k."""
    Q = np.zeros((_NC, _NC))
    for i in range(_SNAP, _NC):
        for k in range(_SNAP, _NC):
            ci = factorial(i) / factorial(i - _SNAP)
            ck = factorial(k) / factorial(k - _SNAP)
            e = i + k - 2 * _SNAP + 1
            Q[i, k] = ci * ck * T ** e / e
    return Q


@dataclass(frozen=True)
class Trajectory:
    """Piecewise polynomial reference. ``coeffs[j, axis, k]`` multiplies (t - times_s[j])^k."""

    times_s: np.ndarray  # (N,) waypoint times [s], strictly increasing
    coeffs: np.ndarray  # (N-1, 3, 8)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])

    def derivative(self, t_s: float, d: int) -> np.ndarray:
        """(3,) d-th time derivative of the position [m/s^d] at t_s (clamped to the ends)."""
        t = min(max(float(t_s), float(self.times_s[0])), float(self.times_s[-1]))  # per control step: no np.clip
        j = min(max(int(np.searchsorted(self.times_s, t, side="right")) - 1, 0), len(self.coeffs) - 1)
        return self.coeffs[j] @ _basis(t - self.times_s[j], d)

    def positions(self, t_s) -> np.ndarray:
        """(k, 3) positions [m] at the k times t_s (clamped to the ends): :meth:`derivative` (d = 0)
        for many times in one vectorised call."""
        t = np.clip(np.asarray(t_s, dtype=float), self.times_s[0], self.times_s[-1])
        j = np.clip(np.searchsorted(self.times_s, t, side="right") - 1, 0, len(self.coeffs) - 1)
        return np.einsum("kan,kn->ka", self.coeffs[j], (t - self.times_s[j])[:, None] ** np.arange(_NC))

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position [m], velocity [m/s], acceleration [m/s^2]), each (3,), at t_s.
        Before the start / after the end the vehicle is at rest at the first / last waypoint."""
        if t_s <= self.times_s[0] or t_s >= self.times_s[-1]:
            p = self.derivative(t_s, 0)
            return p, np.zeros(3), np.zeros(3)
        return self.derivative(t_s, 0), self.derivative(t_s, 1), self.derivative(t_s, 2)

    def snap_cost(self) -> float:
        """sum over axes and segments of int (snap)^2 dt (the minimised objective)."""
        T = np.diff(self.times_s)
        return float(sum(c @ _snap_cost(T[j]) @ c for j in range(len(T)) for c in self.coeffs[j]))


def _constraints(T: np.ndarray) -> tuple[np.ndarray, list]:
    """(A (m, 8n), rhs): the equality constraints on the stacked coefficients of n segments of
    durations T; rhs[i] is the waypoint index whose value row i must equal, or None for 0."""
    n = len(T)
    nv = n * _NC
    rows, rhs_idx = [], []

    def seg_row(j: int, tau: float, d: int) -> np.ndarray:
        r = np.zeros(nv)
        r[j * _NC:(j + 1) * _NC] = _basis(tau, d)
        return r

    for j in range(n):
        rows += [seg_row(j, 0.0, 0), seg_row(j, T[j], 0)]
        rhs_idx += [j, j + 1]
    for d in range(1, _REST + 1):
        rows += [seg_row(0, 0.0, d), seg_row(n - 1, T[-1], d)]
        rhs_idx += [None, None]
        for j in range(n - 1):
            rows.append(seg_row(j, T[j], d) - seg_row(j + 1, 0.0, d))
            rhs_idx.append(None)
    return np.array(rows), rhs_idx


def min_snap(waypoints_m: np.ndarray, times_s: np.ndarray) -> Trajectory:
    """Minimum-snap trajectory through ``waypoints_m`` (N, 3) [m] reached at ``times_s`` (N,) [s],
    at rest (zero velocity, acceleration, jerk) at the first and last waypoint."""
    W = np.asarray(waypoints_m, dtype=float)
    t = np.asarray(times_s, dtype=float)
    if W.ndim != 2 or W.shape[1] != 3 or W.shape[0] < 2:
        raise ValueError(f"waypoints_m must have shape (N >= 2, 3), found {W.shape}")
    if t.shape != (W.shape[0],):
        raise ValueError(f"times_s must have shape ({W.shape[0]},), found {t.shape}")
    if not (np.all(np.isfinite(W)) and np.all(np.isfinite(t))):
        raise ValueError("waypoints_m and times_s must be finite")
    T = np.diff(t)
    if np.any(T <= 0):
        raise ValueError(f"times_s must be strictly increasing, found {t.tolist()}")
    n = len(T)
    nv = n * _NC
    Q = np.zeros((nv, nv))
    for j in range(n):
        Q[j * _NC:(j + 1) * _NC, j * _NC:(j + 1) * _NC] = _snap_cost(T[j])
    A, rhs_idx = _constraints(T)
    m = len(rhs_idx)
    kkt = np.block([[2.0 * Q, A.T], [A, np.zeros((m, m))]])
    coeffs = np.empty((n, 3, _NC))
    for axis in range(3):
        b = np.array([0.0 if i is None else W[i, axis] for i in rhs_idx])
        sol = np.linalg.solve(kkt, np.concatenate([np.zeros(nv), b]))
        coeffs[:, axis, :] = sol[:nv].reshape(n, _NC)
    return Trajectory(times_s=t.copy(), coeffs=coeffs)
