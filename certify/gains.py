"""Nominal gain design: LQR state feedback on the wrench, K (4, 12) s -> [T - m g, tau]."""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_are

from rossgc_mav.core.model import QuadModel

__all__ = ["lqr_gain"]


def lqr_gain(model: QuadModel, q_diag, r_diag) -> np.ndarray:
    """K minimising the integral of s^T Q s + w^T R w for the linearisation (A0, Bw) at hover;
    the wrench deviation is w = K s."""
    A0, Bw = model.linearize()
    Q, R = np.diag(np.asarray(q_diag, float)), np.diag(np.asarray(r_diag, float))
    X = solve_continuous_are(A0, Bw, Q, R)
    K = -np.linalg.solve(R, Bw.T @ X)
    K[np.abs(K) < 1e-9 * np.abs(K).max()] = 0.0  # round-off couplings would look like structure
    return K
