"""Gain design for the sample rate: discrete LQR (with integral action: LQI) on the zero-order-hold
model of the rigid body at the control period, checked against the vehicle's delay and motor lag
(:func:`certify.sampled_pipeline.spectral_radius`) before anything is certified."""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from rossgc_mav.core.model import QuadModel

from .sampled import INTEGRATED, zoh

__all__ = ["WEIGHT_NAMES", "dlqi_gain", "parse_numbers", "parse_weights"]

WEIGHT_NAMES = ("q_pos", "q_ang", "q_vel", "q_rate", "r_T", "r_tau", "q_int")


def parse_numbers(text: str, names: tuple[str, ...], option: str, counts: tuple[int, ...]) -> tuple[float, ...]:
    """Comma-separated finite numbers > 0, as many as one of ``counts``; ValueError naming ``option``
    and the field (from ``names``) otherwise."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if len(parts) not in counts:
        raise ValueError(f"{option} needs {' or '.join(map(str, counts))} comma-separated numbers "
                         f"({','.join(names)}), found {len(parts)}")
    out = []
    for name, p in zip(names, parts):
        try:
            x = float(p)
        except ValueError:
            raise ValueError(f"{option}: {name} = {p!r} is not a number") from None
        if not np.isfinite(x) or x <= 0:
            raise ValueError(f"{option}: {name} must be a finite number > 0, found {p}")
        out.append(x)
    return tuple(out)


def parse_weights(text: str) -> tuple[float, ...]:
    """'q_pos,q_ang,q_vel,q_rate,r_T,r_tau[,q_int]' -> 6 or 7 positive numbers (ValueError naming the field)."""
    return parse_numbers(text, WEIGHT_NAMES, "--lqr-weights", (6, 7))


def dlqi_gain(model: QuadModel, weights, period_s: float) -> tuple[np.ndarray, np.ndarray | None]:
    """(K (4, 12), K_i (4, 4) or None): wrench deviation [N, N m] = K s + K_i iota minimising
    sum_k z_k^T Q z_k + w_k^T R w_k for the ZOH model of (A0, Bw) at ``period_s`` with
    iota_{k+1} = iota_k + h s_k[x, y, z, psi]; weights (q_pos, q_ang, q_vel, q_rate, r_T, r_tau[, q_int])
    (no q_int: no integrators, plain discrete LQR)."""
    w = tuple(float(x) for x in weights)
    if len(w) not in (6, 7):
        raise ValueError(f"LQR weights must be 6 or 7 numbers ({', '.join(WEIGHT_NAMES)}), found {len(w)}")
    qp, qa, qv, qr, rt, rq = w[:6]
    A0, Bw = model.linearize()
    Ad, Bd = zoh(A0, Bw, period_s)
    q = [qp] * 3 + [qa] * 3 + [qv] * 3 + [qr] * 3
    ni = len(INTEGRATED) if len(w) == 7 else 0
    n = 12 + ni
    A = np.eye(n)
    A[:12, :12] = Ad
    B = np.zeros((n, 4))
    B[:12] = Bd
    if ni:
        A[12 + np.arange(ni), list(INTEGRATED)] = period_s
        q += [w[6]] * ni
    Q, R = np.diag(q), np.diag([rt, rq, rq, rq])
    X = solve_discrete_are(A, B, Q, R)
    G = -np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
    G[np.abs(G) < 1e-9 * np.abs(G).max()] = 0.0  # round-off couplings would look like structure
    return G[:, :12], (G[:, 12:] if ni else None)
