"""The quadcopter model of paper eq. (1)-(5), (10): the one implementation that the SITL plant,
the certificate generator and the training environment all use.

State s (12,), paper frame (world NWU z up, body FLU), ZYX Euler angles:
    x y z [m], phi theta psi [rad], vx vy vz [m/s] (world), p q r [rad/s] (body).
Input u (4,): rotor thrusts [N] in the vehicle file's motor order.
Wrench w (4,): [T (N), tau_phi, tau_theta, tau_psi (N m)] in the body frame.
alpha (4,): relative thrust / roll / pitch / yaw torque variation (paper Table 3).

Kinematics use the standard ZYX relation theta_dot = cos(phi) q - sin(phi) r; the paper's
eq. (4)/(10) print -sin(theta) r there, a typo (it would not be a rotation-rate map).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rossgc_mav.core.vehicle import N_INPUT, N_STATE, PDGains, Vehicle

__all__ = ["QuadModel", "allocation_matrix", "eq10", "nominal_gain", "pd_gain_matrix"]


@njit(cache=True, fastmath=False)
def eq10(s, w, par, out):
    """Eq. (10) for one state: out[:] = s_dot for state s (12,) and body wrench w (4,)
    [T N, tau_phi, tau_theta, tau_psi N m]; par = QuadModel.params (m, g, Ixx, Iyy, Izz, Dx, Dy, Dz).
    Compiled (numba): the SITL integrates it at 1000 Hz, the certifier and the training env call
    it on batches; this is the only implementation of the dynamics."""
    m, g, Ixx, Iyy, Izz, Dx, Dy, Dz = par[0], par[1], par[2], par[3], par[4], par[5], par[6], par[7]
    phi, th, psi = s[3], s[4], s[5]
    vx, vy, vz, p, q, r = s[6], s[7], s[8], s[9], s[10], s[11]
    sf, cf, st, ct, ss, cs = math.sin(phi), math.cos(phi), math.sin(th), math.cos(th), math.sin(psi), math.cos(psi)
    tt = st / ct
    a = w[0] / m
    out[0], out[1], out[2] = vx, vy, vz
    out[3] = p + sf * tt * q + cf * tt * r
    out[4] = cf * q - sf * r
    out[5] = (sf * q + cf * r) / ct
    out[6] = a * (cs * st * cf + ss * sf) - Dx / m * vx
    out[7] = a * (ss * st * cf - cs * sf) - Dy / m * vy
    out[8] = -g + a * (ct * cf) - Dz / m * vz
    out[9] = ((Iyy - Izz) * q * r + w[1]) / Ixx
    out[10] = ((Izz - Ixx) * p * r + w[2]) / Iyy
    out[11] = ((Ixx - Iyy) * p * q + w[3]) / Izz


@njit(cache=True)
def _eq10_rows(S, W, par, out):
    for i in range(S.shape[0]):
        eq10(S[i], W[i], par, out[i])


def allocation_matrix(vehicle: Vehicle) -> np.ndarray:
    """(4, 4) M with w = M u: thrusts [N] -> [T, tau_phi, tau_theta, tau_psi] (eq. 5 form)."""
    cols = []
    for m in vehicle.motors:
        a = np.deg2rad(m.angle_deg)
        x, y = vehicle.arm_length_m * np.cos(a), vehicle.arm_length_m * np.sin(a)
        yaw = vehicle.kd_over_kt_m if m.spin == "cw" else -vehicle.kd_over_kt_m
        cols.append([1.0, y, -x, yaw])  # tau = r x F for F = +z: (y F, -x F)
    M = np.array(cols, dtype=float).T
    if abs(np.linalg.det(M)) < 1e-9:
        raise ValueError(f"{vehicle.source}: motor layout gives a singular allocation matrix")
    return M


def pd_gain_matrix(g: PDGains) -> np.ndarray:
    """(4, 12) K of the cascaded PD law of §IV-A, linear in s = state - reference:
    [T - m g, tau_phi, tau_theta, tau_psi] = K s. Euler rates are replaced by body rates
    (equal at the linearisation point), which makes the nominal law a static state feedback."""
    K = np.zeros((N_INPUT, N_STATE))
    K[0, 2] = -g.Kz
    K[1, 1], K[1, 3], K[1, 7], K[1, 9] = g.Kphi * g.Ky, -g.Kphi, g.Kphi_dot * g.Ky, -g.Kphi_dot
    K[2, 0], K[2, 4], K[2, 6], K[2, 10] = -g.Ktheta * g.Kx, -g.Ktheta, -g.Ktheta_dot * g.Kx, -g.Ktheta_dot
    K[3, 5], K[3, 11] = -g.Kpsi, -g.Kpsi_dot
    return K


def nominal_gain(vehicle: Vehicle) -> np.ndarray:
    """(4, 12) nominal K of the vehicle: its explicit [nominal_gain] table, else the PD law."""
    if vehicle.nominal_gain is not None:
        return np.array(vehicle.nominal_gain, dtype=float)
    return pd_gain_matrix(vehicle.pd_gains)


@dataclass(frozen=True)
class QuadModel:
    """Vectorised eq. (10) for one vehicle. All methods accept leading batch dimensions."""

    vehicle: Vehicle
    M: np.ndarray  # (4, 4) allocation, w = M u
    M_inv: np.ndarray  # (4, 4)
    hover_wrench: np.ndarray  # (4,) [m g, 0, 0, 0]
    hover_thrust: np.ndarray  # (4,) per motor [N]
    params: np.ndarray  # (8,) [m kg, g m/s^2, Ixx, Iyy, Izz kg m^2, Dx, Dy, Dz N s/m]: what eq10 reads

    @classmethod
    def from_vehicle(cls, vehicle: Vehicle) -> "QuadModel":
        M = allocation_matrix(vehicle)
        M_inv = np.linalg.inv(M)
        hw = np.array([vehicle.mass_kg * vehicle.gravity_m_s2, 0.0, 0.0, 0.0])
        params = np.array([vehicle.mass_kg, vehicle.gravity_m_s2, *vehicle.inertia_kg_m2, *vehicle.drag_N_s_m],
                          dtype=float)
        return cls(vehicle, M, M_inv, hw, M_inv @ hw, params)

    # --- dynamics -------------------------------------------------------------------------
    def effective_wrench(self, w: np.ndarray, alpha: np.ndarray, alpha_model: str | None = None) -> np.ndarray:
        """Wrench the airframe feels for commanded wrench w under variation alpha."""
        mode = alpha_model or self.vehicle.alpha_model
        if mode == "thrust_deviation":
            return self.hover_wrench + (1.0 + alpha) * (w - self.hover_wrench)
        if mode == "total":
            return (1.0 + alpha) * w
        raise ValueError(f"unknown alpha model {mode!r}")

    def f(self, s: np.ndarray, u: np.ndarray, alpha: np.ndarray | None = None,
          alpha_model: str | None = None) -> np.ndarray:
        """s_dot = f(s, u, alpha), eq. (10) with rotor thrusts u [N]."""
        s = np.asarray(s, dtype=float)
        w = np.asarray(u, dtype=float) @ self.M.T
        if alpha is not None:
            w = self.effective_wrench(w, np.asarray(alpha, dtype=float), alpha_model)
        return self.f_wrench(s, w)

    def f_wrench(self, s: np.ndarray, w: np.ndarray) -> np.ndarray:
        """s_dot for the wrench w actually acting on the body (leading batch dimensions broadcast)."""
        s = np.asarray(s, dtype=float)
        w = np.asarray(w, dtype=float)
        par = self.params
        if s.ndim == 1 and w.ndim == 1:
            out = np.empty(N_STATE)
            eq10(np.ascontiguousarray(s), np.ascontiguousarray(w), par, out)
            return out
        batch = np.broadcast_shapes(s.shape[:-1], w.shape[:-1])
        S = np.ascontiguousarray(np.broadcast_to(s, batch + (N_STATE,))).reshape(-1, N_STATE)
        W = np.ascontiguousarray(np.broadcast_to(w, batch + (N_INPUT,))).reshape(-1, N_INPUT)
        out = np.empty_like(S)
        _eq10_rows(S, W, par, out)
        return out.reshape(batch + (N_STATE,))

    # --- nominal controller ---------------------------------------------------------------
    def nominal_thrusts(self, s: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Rotor thrusts [N] of the nominal law: hover + M^-1 (K s)."""
        return self.hover_thrust + np.asarray(s) @ K.T @ self.M_inv.T

    def closed_loop(self, s: np.ndarray, K: np.ndarray, u_nn: np.ndarray | None = None,
                    alpha: np.ndarray | None = None) -> np.ndarray:
        """s_dot with u = hover + M^-1 K s + u_nn (no saturation: the certified model)."""
        u = self.nominal_thrusts(s, K)
        if u_nn is not None:
            u = u + u_nn
        return self.f(s, u, alpha)

    # --- linearisation at hover ------------------------------------------------------------
    def linearize(self) -> tuple[np.ndarray, np.ndarray]:
        """(A0 (12, 12), Bw (12, 4)): Jacobians of f at hover w.r.t. s and the wrench."""
        v = self.vehicle
        m, g = v.mass_kg, v.gravity_m_s2
        A0 = np.zeros((N_STATE, N_STATE))
        A0[0:3, 6:9] = np.eye(3)
        A0[3:6, 9:12] = np.eye(3)
        A0[6, 4], A0[7, 3] = g, -g
        A0[6:9, 6:9] = -np.diag(v.drag_N_s_m) / m
        Bw = np.zeros((N_STATE, N_INPUT))
        Bw[8, 0] = 1.0 / m
        Bw[9:12, 1:4] = np.diag(1.0 / v.inertia)
        return A0, Bw

    def closed_loop_linear(self, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(A_K = A0 + Bw K, B0 = Bw M): the loop's linearisation, u_nn [N] as input."""
        A0, Bw = self.linearize()
        return A0 + Bw @ K, Bw @ self.M
