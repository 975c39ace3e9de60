"""Sector bounds of the NPV term zeta(s, u_NN, alpha) = f(s, hover + M^-1 K s + u_NN, alpha) - A_K s
(paper §III-C): elementwise bounds of J_zeta = [d zeta/d s, d zeta/d u_NN] (12 x 16) over the
state box S, u_NN in U_{L,S} = {||u_NN||_2 <= L ||s||_2} and the alpha box.

One analytic J_zeta (:func:`jacobian_entries`) bounded by interval arithmetic (:func:`sound_bounds`)
or, unsoundly, by sampling (:func:`sampled_bounds`). ``structured=True`` leaves out of the entries
the terms sigma(s, alpha) (c . v) with one scalar sigma per row (:class:`Channel`: the alpha_k rows
8-11 and the thrust-tilt rows 6-8), which the LMI carries as scalar uncertainties instead of
widening the angle columns by the whole thrust range. Assumes the alpha model "thrust_deviation"
(zeta(0, 0, alpha) = 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rossgc_mav.core.model import QuadModel

from .interval import Interval, IntervalOps, NumpyOps
from rossgc_mav.core.vehicle import N_INPUT, N_STATE

__all__ = ["Channel", "SectorBounds", "channel_sigmas", "channel_vectors", "box_from_groups", "evaluate_jacobian", "jacobian_entries",
           "sampled_bounds", "sound_bounds"]

N, NU = N_STATE, N_INPUT
ROUNDING = 1e-9  # relative outward widening of interval results (covers float rounding)


@dataclass(frozen=True)
class SectorBounds:
    lo: np.ndarray  # (12, 16) lower bounds of J_zeta
    hi: np.ndarray  # (12, 16)
    method: str  # "sound" | "sampled"
    sound: bool
    structured: bool
    box_lower: np.ndarray
    box_upper: np.ndarray
    L: float
    secant: bool  # bounds of int_0^1 J(t v) dt rather than of J itself
    channels: tuple = ()  # structured scalar channels (structured=True)


@dataclass(frozen=True)
class Channel:
    """zeta_row contains sigma * (c . [s; u]) with sigma in [lo, hi] over the box."""

    kind: str  # "alpha1".."alpha4", "tilt_x", "tilt_y", "tilt_z"
    row: int
    c: np.ndarray  # (16,)
    lo: float
    hi: float


def channel_vectors(model: QuadModel, K: np.ndarray) -> dict[str, tuple[int, np.ndarray]]:
    """kind -> (row, c) of the structured channels (see module docstring)."""
    m = model.vehicle.mass_kg
    I = model.vehicle.inertia
    scale = [m, I[0], I[1], I[2]]
    out = {f"alpha{k + 1}": (8 + k, np.concatenate([K[k], model.M[k]]) / scale[k]) for k in range(4)}
    ell = np.concatenate([K[0], model.M[0]]) / m
    out.update({"tilt_x": (6, ell), "tilt_y": (7, ell), "tilt_z": (8, ell)})
    return out


def channel_sigmas(X: dict, ops) -> dict:
    """sigma of each channel at X (numpy or intervals)."""
    sf, cf, st, ct = ops.sin(X["phi"]), ops.cos(X["phi"]), ops.sin(X["theta"]), ops.cos(X["theta"])
    ss, cs = ops.sin(X["psi"]), ops.cos(X["psi"])
    g1 = 1.0 + X["a1"]
    return {"alpha1": X["a1"], "alpha2": X["a2"], "alpha3": X["a3"], "alpha4": X["a4"],
            "tilt_x": g1 * (cs * st * cf + ss * sf), "tilt_y": g1 * (ss * st * cf - cs * sf),
            "tilt_z": g1 * (ct * cf - 1.0)}


def jacobian_entries(model: QuadModel, K: np.ndarray, X: dict, ops, structured: bool) -> dict:
    """Nonzero entries {(i, j): value} of J_zeta at X = {phi, theta, psi, p, q, r, dT, a1..a4}.

    Values are numpy arrays or :class:`Interval` (ops chooses). dT is the thrust deviation [N]
    (1 + a1) (K_0 s + M_0 u), so the thrust is m g + dT; j >= 12 indexes u_NN (motor thrusts, N).
    """
    v = model.vehicle
    m, g = v.mass_kg, v.gravity_m_s2
    Ixx, Iyy, Izz = v.inertia_kg_m2
    phi, th, psi, p, q, r, dT = (X[k] for k in ("phi", "theta", "psi", "p", "q", "r", "dT"))
    a1, a2, a3, a4 = X["a1"], X["a2"], X["a3"], X["a4"]
    sf, cf, st, ct, ss, cs = ops.sin(phi), ops.cos(phi), ops.sin(th), ops.cos(th), ops.sin(psi), ops.cos(psi)
    tt, sec = ops.tan(th), ops.sec(th)
    M = model.M
    J = {}
    # kinematics (rows 3-5), minus the identity of the linearisation
    J[3, 3] = cf * tt * q - sf * tt * r
    J[3, 4] = (sf * q + cf * r) * sec * sec
    J[3, 10] = sf * tt
    J[3, 11] = cf * tt
    J[4, 3] = -sf * q - cf * r
    J[4, 10] = cf - 1.0
    J[4, 11] = -sf
    J[5, 3] = (cf * q - sf * r) * sec
    J[5, 4] = (sf * q + cf * r) * st * sec * sec
    J[5, 10] = sf * sec
    J[5, 11] = cf * sec - 1.0
    # translation (rows 6-8): (T/m) g_i(angles) - D v / m, minus A_K's rows
    gx = cs * st * cf + ss * sf
    gy = ss * st * cf - cs * sf
    gz = ct * cf
    dg = {6: (-cs * st * sf + ss * cf, cs * ct * cf, -ss * st * cf + cs * sf),
          7: (-ss * st * sf - cs * cf, ss * ct * cf, cs * st * cf + ss * sf),
          8: (-ct * sf, -st * cf, None)}
    lin = {6: (0.0, g, 0.0), 7: (-g, 0.0, 0.0), 8: (0.0, 0.0, 0.0)}  # A0 angle columns
    if structured:
        for k in range(NU):
            J[8, N + k] = M[0, k] / m
    # d zeta/d s loses A_K's K_0/m in row 8; d zeta/d u = d f/d u keeps B0 (paper §III-C)
    gain = {6: (1.0 + a1) * gx, 7: (1.0 + a1) * gy, 8: (1.0 + a1) * gz - 1.0}
    gain_u = {6: gain[6], 7: gain[7], 8: (1.0 + a1) * gz}
    for i in (6, 7, 8):
        if structured:  # zeta_i = g (g_i - linear part) + tilt channel; row 8 keeps B0 = M_0 / m
            for k, col in enumerate((3, 4, 5)):
                if dg[i][k] is not None:
                    J[i, col] = g * dg[i][k] - lin[i][k]
            continue
        for k, col in enumerate((3, 4, 5)):
            if dg[i][k] is not None:
                J[i, col] = g * dg[i][k] + dT * (1.0 / m) * dg[i][k] - lin[i][k]
        for j in range(N):
            if K[0, j] != 0.0:
                J[i, j] = J.get((i, j), 0.0) + gain[i] * (K[0, j] / m)
        for k in range(NU):
            J[i, N + k] = gain_u[i] * (M[0, k] / m)
    # rotation (rows 9-11): gyroscopic terms, plus alpha_k K_k / I unless structured
    gyro = {9: {10: (Iyy - Izz) / Ixx * r, 11: (Iyy - Izz) / Ixx * q},
            10: {9: (Izz - Ixx) / Iyy * r, 11: (Izz - Ixx) / Iyy * p},
            11: {9: (Ixx - Iyy) / Izz * q, 10: (Ixx - Iyy) / Izz * p}}
    for i, a, Ii in ((9, a2, Ixx), (10, a3, Iyy), (11, a4, Izz)):
        for j, val in gyro[i].items():
            if not (np.isscalar(val) and val == 0.0):
                J[i, j] = val
        if not structured:
            for j in range(N):
                if K[i - 8, j] != 0.0:
                    J[i, j] = J.get((i, j), 0.0) + a * (K[i - 8, j] / Ii)
        for k in range(NU):
            J[i, N + k] = (M[i - 8, k] / Ii) if structured else (1.0 + a) * (M[i - 8, k] / Ii)
    return J


def _thrust_deviation_range(model, K, box_lo, box_hi, L, a1, s_int: dict) -> Interval:
    """Interval of dT = (1 + a1)(K_0 s + M_0 u) [N] with ||u|| <= L max||s||."""
    k0 = K[0]
    d = Interval(0.0)
    for j in range(N):
        if k0[j] != 0.0:
            sj = s_int.get(j, Interval(box_lo[j], box_hi[j]))
            d = d + sj * k0[j]
    R = np.linalg.norm(np.maximum(np.abs(box_lo), np.abs(box_hi)))
    du = np.linalg.norm(model.M[0]) * L * R
    d = d + Interval(-du, du)
    return (1.0 + a1) * d


SPLIT_STATES = (3, 4, 5, 9, 10, 11)  # phi theta psi p q r: the variables J_zeta depends on


def sound_bounds(model: QuadModel, K: np.ndarray, box_lo, box_hi, L: float, alpha_lo, alpha_hi, *,
                 structured: bool = False, splits: int = 4, secant: bool = False,
                 t_pieces: int = 16, thrust_dev_N: float | None = None) -> SectorBounds:
    """Interval-arithmetic sector bounds, each of the 6 variables split into ``splits`` pieces.

    secant=False bounds the Jacobian itself (the paper). secant=True bounds the secant matrix
    delta(v) = int_0^1 J_zeta(t v) dt, which is all the QC needs (zeta(v) = delta(v) v): for t in
    ((k-1)/n, k/n], t v lies in the box scaled by k/n (which holds the origin), so
    delta in sum_k (1/n) [J bounds on the box scaled by k/n] -- an upper Riemann sum, sound.

    thrust_dev_N: when given, the thrust deviation dT ranges over (1 + a1) [-thrust_dev_N,
    thrust_dev_N] [N] (scaled with the box), instead of following from K, the box and L (the
    lifted sampled-data loop, where the rotor thrusts are states)."""
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    if np.any(box_lo >= 0) or np.any(box_hi <= 0):
        raise ValueError("the state box must hold the origin strictly inside")
    if not secant:
        lo, hi = _jacobian_interval(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, structured, splits,
                                    thrust_dev_N)
    else:
        lo, hi = np.zeros((N, N + NU)), np.zeros((N, N + NU))
        for k in range(1, t_pieces + 1):
            l, h = _jacobian_interval(model, K, box_lo * k / t_pieces, box_hi * k / t_pieces, L, alpha_lo,
                                      alpha_hi, structured, splits,
                                      None if thrust_dev_N is None else thrust_dev_N * k / t_pieces)
            lo += l / t_pieces
            hi += h / t_pieces
    chans = ()
    if structured:
        X = _box_X(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, splits, thrust_dev_N)
        sig = channel_sigmas(X, IntervalOps)
        chans = tuple(_channel(kind, row, c, float(np.min(Interval._wrap(sig[kind]).lo)),
                               float(np.max(Interval._wrap(sig[kind]).hi)))
                      for kind, (row, c) in channel_vectors(model, K).items())
    return SectorBounds(lo, hi, "sound", True, structured, box_lo, box_hi, L, secant, chans)


def _channel(kind, row, c, lo, hi) -> Channel:
    pad = ROUNDING * max(1.0, abs(lo), abs(hi))
    return Channel(kind, row, c, lo - pad, hi + pad)


def _box_X(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, splits, thrust_dev_N=None) -> dict:
    edges = {j: np.linspace(box_lo[j], box_hi[j], splits + 1) for j in SPLIT_STATES}
    grids = np.meshgrid(*[np.arange(splits)] * len(SPLIT_STATES), indexing="ij")
    idx = {j: g.ravel() for j, g in zip(SPLIT_STATES, grids)}
    s_int = {j: Interval(edges[j][idx[j]], edges[j][idx[j] + 1]) for j in SPLIT_STATES}
    a = [Interval(alpha_lo[k], alpha_hi[k]) for k in range(4)]
    return {"phi": s_int[3], "theta": s_int[4], "psi": s_int[5], "p": s_int[9], "q": s_int[10], "r": s_int[11],
            "a1": a[0], "a2": a[1], "a3": a[2], "a4": a[3],
            "dT": (_thrust_deviation_range(model, K, box_lo, box_hi, L, a[0], s_int) if thrust_dev_N is None
                   else (1.0 + a[0]) * Interval(-thrust_dev_N, thrust_dev_N))}


def _jacobian_interval(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, structured, splits, thrust_dev_N=None):
    if np.any(np.abs(np.r_[box_lo[3:5], box_hi[3:5]]) >= np.pi / 2 - 1e-6):
        raise ValueError("roll/pitch box must stay inside (-pi/2, pi/2)")
    X = _box_X(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, splits, thrust_dev_N)
    lo, hi = np.zeros((N, N + NU)), np.zeros((N, N + NU))
    for (i, j), val in jacobian_entries(model, K, X, IntervalOps, structured).items():
        val = Interval._wrap(val)
        l, h = float(np.min(val.lo)), float(np.max(val.hi))
        pad = ROUNDING * max(1.0, abs(l), abs(h))
        lo[i, j], hi[i, j] = l - pad, h + pad
    return lo, hi


def sample_points(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, n, rng):
    """Random (s, u, alpha) in S x U_{L,S} x alpha box, with box corners and alpha vertices."""
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    s = rng.uniform(box_lo, box_hi, (n, N))
    corners = rng.integers(0, 2, (n // 4, N))  # a quarter of the states at box vertices
    s[: n // 4] = np.where(corners, box_hi, box_lo)
    d = rng.normal(size=(n, NU))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u = d * (rng.uniform(0, 1, (n, 1)) ** 0.25) * L * np.linalg.norm(s, axis=1, keepdims=True)
    alpha = rng.uniform(alpha_lo, alpha_hi, (n, 4))
    verts = rng.integers(0, 2, (n // 2, 4))
    alpha[: n // 2] = np.where(verts, alpha_hi, alpha_lo)
    return s, u, alpha


def _point_X(model, K, s, u, alpha):
    dT = (1.0 + alpha[:, 0]) * (s @ K[0] + u @ model.M[0])
    return {"phi": s[:, 3], "theta": s[:, 4], "psi": s[:, 5], "p": s[:, 9], "q": s[:, 10], "r": s[:, 11],
            "dT": dT, "a1": alpha[:, 0], "a2": alpha[:, 1], "a3": alpha[:, 2], "a4": alpha[:, 3]}


def evaluate_jacobian(model, K, s, u, alpha, structured=False) -> np.ndarray:
    """(n, 12, 16) J_zeta at points (numpy path of :func:`jacobian_entries`)."""
    X = _point_X(model, K, s, u, alpha)
    J = np.zeros((s.shape[0], N, N + NU))
    for (i, j), val in jacobian_entries(model, K, X, NumpyOps, structured).items():
        J[:, i, j] = val
    return J


_x, _w = np.polynomial.legendre.leggauss(8)
GAUSS_T, GAUSS_W = 0.5 * (_x + 1.0), 0.5 * _w  # nodes and weights on [0, 1]


def evaluate_secant(model, K, s, u, alpha, structured=False) -> np.ndarray:
    """(n, 12, 16) delta = int_0^1 J_zeta(t s, t u, alpha) dt by 8-point Gauss-Legendre."""
    return sum(w * evaluate_jacobian(model, K, t * s, t * u, alpha, structured) for t, w in zip(GAUSS_T, GAUSS_W))


def sampled_bounds(model: QuadModel, K: np.ndarray, box_lo, box_hi, L: float, alpha_lo, alpha_hi, *,
                   structured: bool = False, n: int = 100_000, refine_iters: int = 30,
                   seed: int = 0, secant: bool = False) -> SectorBounds:
    """UNSOUND: min/max of J_zeta (or of the secant matrix) over samples, refined by a random
    local search per entry."""
    rng = np.random.default_rng(seed)
    box_lo, box_hi = np.asarray(box_lo, float), np.asarray(box_hi, float)
    evaluate = evaluate_secant if secant else evaluate_jacobian
    if secant:
        n = max(n // 8, 1000)  # each secant costs 8 Jacobians
    s, u, al = sample_points(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, n, rng)
    J = evaluate(model, K, s, u, al, structured)
    lo, hi = J.min(axis=0), J.max(axis=0)
    # local search: start from the extreme samples of every entry, perturb with shrinking steps
    for sign, best in ((1.0, hi), (-1.0, lo)):
        arg = (J * sign).reshape(n, -1).argmax(axis=0)
        S, U, A = s[arg].copy(), u[arg].copy(), al[arg].copy()
        val = sign * J.reshape(n, -1)[arg, np.arange(arg.size)]
        step = 0.1
        for _ in range(refine_iters):
            S2 = np.clip(S + rng.normal(size=S.shape) * step * (box_hi - box_lo), box_lo, box_hi)
            A2 = np.clip(A + rng.normal(size=A.shape) * step * (np.asarray(alpha_hi) - alpha_lo), alpha_lo, alpha_hi)
            U2 = U + rng.normal(size=U.shape) * step * L * np.linalg.norm(S2, axis=1, keepdims=True)
            cap = L * np.linalg.norm(S2, axis=1, keepdims=True)
            U2 *= np.minimum(1.0, cap / np.maximum(np.linalg.norm(U2, axis=1, keepdims=True), 1e-300))
            J2 = evaluate(model, K, S2, U2, A2, structured).reshape(arg.size, -1)
            v2 = sign * J2[np.arange(arg.size), np.arange(arg.size)]
            better = v2 > val
            S[better], U[better], A[better], val[better] = S2[better], U2[better], A2[better], v2[better]
            step *= 0.9
        best_flat = best.reshape(-1)
        if sign > 0:
            np.maximum(best_flat, val, out=best_flat)
        else:
            np.minimum(best_flat, -val, out=best_flat)
    chans = ()
    if structured:
        sig = channel_sigmas(_point_X(model, K, s, u, al), NumpyOps)
        chans = tuple(Channel(kind, row, c, float(np.min(sig[kind])), float(np.max(sig[kind])))
                      for kind, (row, c) in channel_vectors(model, K).items())
    return SectorBounds(lo, hi, "sampled", False, structured, box_lo, box_hi, L, secant, chans)


def box_from_groups(half_widths_by_group) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric box from 4 group half-widths (position, angle, velocity, rate)."""
    h = np.repeat(np.asarray(half_widths_by_group, float), 3)
    return -h, h

