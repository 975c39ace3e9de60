"""Sound bounds of the lifted loop's nonlinearity over one period (schema 2 certificates).

Over the region (|phi|, |theta|, |psi|, |p|, |q|, |r| and the total thrust deviation bounded), the
secant of f(s, hover + T) - A0 s is bounded entrywise, with alpha and the thrust tilt as scalar
channels sigma (c . T) (:func:`certify.bounds.sound_bounds`, structured, K = 0: the rotor thrusts are
states). :func:`remainder_bound` bounds what a first-order split of the period's flow leaves out.
"""
from __future__ import annotations

import numpy as np

from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import N_INPUT, N_STATE

from .bounds import SectorBounds, sound_bounds
from .sampled import Lifted

__all__ = ["centres", "deviation_bound", "jacobian_bounds", "remainder_bound"]

N, NU = N_STATE, N_INPUT


def jacobian_bounds(model: QuadModel, angle_half: float, yaw_half: float, rate_half: float, thrust_dev_N: float,
                    alpha_lo, alpha_hi, splits: int = 4) -> SectorBounds:
    """Sound structured bounds (12, 16) of the secant of f(s, hover + T) - A0 s over |phi|, |theta| <= angle_half,
    |psi| <= yaw_half, |p|, |q|, |r| <= rate_half [rad, rad/s], total thrust deviation |sum T| <=
    thrust_dev_N [N] and the alpha box; columns 12..15 are the rotor thrusts [N]. Position and
    velocity do not enter (their box is unbounded; drag is linear). Structured: alpha and the thrust
    tilt are scalar channels sigma (c . T) (:class:`certify.bounds.Channel`), c on the thrusts."""
    big = 1e6  # position/velocity columns are exact: any width gives the same bounds
    half = np.array([big] * 3 + [angle_half, angle_half, yaw_half] + [big] * 3 + [rate_half] * 3)
    return sound_bounds(model, np.zeros((NU, N)), -half, half, 0.0, alpha_lo, alpha_hi, secant=True, splits=splits,
                        thrust_dev_N=thrust_dev_N, structured=True)


def centres(bounds: SectorBounds) -> np.ndarray:
    """(12, 16) centre of the Jacobian: entry centres plus each channel's centre sigma times c."""
    C = 0.5 * (bounds.lo + bounds.hi)
    for ch in bounds.channels:
        C[ch.row] += 0.5 * (ch.lo + ch.hi) * ch.c
    return C


def deviation_bound(bounds: SectorBounds) -> np.ndarray:
    """(12, 16) entrywise bound of |J - centres|: entry radii plus |sigma radius c| per channel."""
    R = 0.5 * (bounds.hi - bounds.lo)
    for ch in bounds.channels:
        R[ch.row] += 0.5 * (ch.hi - ch.lo) * np.abs(ch.c)
    return R


def remainder_bound(lifted: Lifted, radius: np.ndarray, scale: np.ndarray | None = None) -> tuple[float, float]:
    """(eps_s, eps_T): ||r||_D <= eps_s ||s(0)||_D + eps_T (||T(0)||_D + ||v||_D) over one period.

    The norms are weighted: ||x||_D = ||diag(scale)^-1 x||_2 with ``scale`` (16,) > 0 on [s; T]
    (None: all ones, the SI 2-norm). Groenwall holds in any such norm; in it the matrices are
    A~ = D^-1 A D, so a unit-balanced D (the z_scale of the SDP) avoids mixing m, rad and N.

    Groenwall on s_dot = A_ss s + A_sT T + Delta (s; T), ||Delta||_D <= gamma = ||D^-1 radius D||_2 and
    ||T(t)|| <= ||T(0)|| + ||v||: with a = ||A_ss|| + gamma, b = ||A_sT|| + gamma, E = e^{a h} - 1,
    ||s(t)|| <= e^{a t} ||s0|| + (E / a) b m_T and ||s(t) - s0|| <= E (||s0|| + b m_T / a);
    r = int (e^{A_ss (h - t)} - I) Delta xi dt + int Delta_s (s(t) - s0) dt."""
    h = lifted.timing.period_s
    d = np.ones(N + NU) if scale is None else np.asarray(scale, float)
    if d.shape != (N + NU,) or not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise ValueError(f"remainder_bound: scale must be {N + NU} finite numbers > 0")
    Dm = d[:N, None] ** -1 * np.ones((1, N + NU)) * d[None, :]  # entry (i, j) of D^-1 X D
    radius = np.abs(radius) * Dm[:, :]
    Ac = lifted.A_c[:N] * Dm
    Ass, AsT = Ac[:, :N], Ac[:, N:]
    g = float(np.linalg.norm(radius, 2))
    gs = float(np.linalg.norm(radius[:, :N], 2))
    nA = float(np.linalg.norm(Ass, 2))
    a, b = nA + g, float(np.linalg.norm(AsT, 2)) + g
    E = float(np.expm1(a * h))
    e1 = float(np.expm1(nA * h))
    eps_s = h * g * e1 * np.exp(a * h) + h * gs * E
    eps_T = h * g * e1 * (E * b / a + 1.0) + h * gs * E * b / a
    return float(eps_s), float(eps_T)
