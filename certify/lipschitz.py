"""Lipschitz constants (l2 -> l2) of the ReLU policy net pi(s) = W_k relu(... relu(W_0 s + b_0) ...) + b_k.

Upper bounds, loosest first: ``inf_norm_product`` (the original ROSS-GC estimate, product of
||W_i||_inf -- an l_inf bound, reported as the paper's Table 5 baseline), ``spectral_product``,
``eclipse_fast`` (ECLipsE-Fast, Xu & Sivaranjani, NeurIPS 2024) and ``lipsdp_neuron``
(LipSDP-Neuron, Fazlyab et al., NeurIPS 2019), the bound the certificate is checked against.
``sampled_lower_bound`` brackets them from below. Weights are lists of (out, in) arrays; biases
do not change the Lipschitz constant and only the lower bound takes them.

LipSDP-Neuron: with one multiplier lambda_j >= 0 per hidden neuron (T_k = diag(lambda) of layer k)
and ReLU slope-restricted in [0, 1], L <= sqrt(rho) whenever

    F(rho, lambda) = [ rho I   -W_0^T T_1                                    ]
                     [ -T_1 W_0   2 T_1   -W_1^T T_2                         ]
                     [              ...      ...        ...                  ]  >= 0  (PSD)
                     [                      -T_k W_{k-1}   2 T_k - W_k^T W_k ]

(the negative of the paper's LMI), solved by a path-following log-det barrier that forms its
Newton system block by block, O(N^2 n) (about 1 s for 12-64x5-4; a generic interior-point solver's
dense KKT system takes tens of seconds for one 64-neuron layer, ``tools/bench_lipschitz.py
--clarabel``). The bound never rests on convergence: the final (rho, lambda) is re-checked in
numpy (smallest eigenvalue of F with rho inflated by 1e-6 above a rounding margin), and a failed
solve falls back to the ECLipsE-Fast point, a looser but still sound bound.
"""
from __future__ import annotations

import ctypes
import functools
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg as sla

from rossgc_mav.artifacts.policy import forward, local_jacobian

__all__ = ["LipSDPResult", "LipschitzError", "eclipse_fast", "inf_norm_product", "lipsdp_neuron",
           "sampled_lower_bound", "solve_lipsdp_neuron", "spectral_product"]

RHO_INFLATION = 1e-6  # relative rho added before the final check


class LipschitzError(RuntimeError):
    """The SDP did not yield a verified feasible point (the bound would not be sound)."""


@dataclass(frozen=True)
class LipSDPResult:
    lipschitz: float  # verified l2 bound sqrt(rho (1 + RHO_INFLATION))
    rho: float  # verified rho, original scale
    multipliers: tuple[np.ndarray, ...]  # lambda per hidden layer, original scale (pruned neurons: 0)
    gap: float  # bound on lipschitz / L_LipSDP-optimum - 1 from the barrier duality gap
    iterations: int  # Newton steps
    min_eig: float  # smallest eigenvalue of the verified, normalised F (> 0)


_OPENBLAS_THREAD_API = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                        ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                        ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
                        ("openblas_get_num_threads", "openblas_set_num_threads"))


@functools.lru_cache(maxsize=1)
def _openblas_thread_controls() -> tuple:
    """(get, set) thread-count functions of every OpenBLAS loaded in this process (numpy's and
    scipy's wheels each bring one); empty where none is found (then nothing is changed)."""
    maps = Path("/proc/self/maps")
    if not maps.exists():
        return ()
    paths = {line.split()[-1] for line in maps.read_text().splitlines() if "openblas" in line.lower()}
    out = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, set_ in _OPENBLAS_THREAD_API:
            if hasattr(lib, get) and hasattr(lib, set_):
                out.append((getattr(lib, get), getattr(lib, set_)))
                break
    return tuple(out)


@contextmanager
def _single_threaded_blas():
    """Run BLAS on one thread. These problems are small (N <= a few hundred) and OpenBLAS threads
    spin-wait for each other: with other jobs on the 2-core box a 332^3 matmul took 15 ms on two
    threads and 1.4 ms on one, and LipSDP on the 5x64 net ~20 s against ~1.5 s. Process-wide while
    active (what threadpoolctl would do; it is not a dependency here)."""
    controls = _openblas_thread_controls()
    old = [get() for get, _ in controls]
    for _, set_ in controls:
        set_(1)
    try:
        yield
    finally:
        for (_, set_), n in zip(controls, old):
            set_(n)


def _check_weights(weights) -> list[np.ndarray]:
    Ws = [np.asarray(W, dtype=float) for W in weights]
    if not Ws:
        raise ValueError("weights: need at least one layer")
    for i, W in enumerate(Ws):
        if W.ndim != 2:
            raise ValueError(f"weights[{i}] must be 2-D (out, in), found shape {W.shape}")
        if i and W.shape[1] != Ws[i - 1].shape[0]:
            raise ValueError(f"weights[{i}] has {W.shape[1]} inputs, weights[{i - 1}] has {Ws[i - 1].shape[0]} outputs")
        if not np.all(np.isfinite(W)):
            raise ValueError(f"weights[{i}] holds NaN or inf")
    return Ws


def inf_norm_product(weights) -> float:
    """prod_i ||W_i||_inf (max absolute row sum): the l_inf -> l_inf bound of the original ROSS-GC."""
    return float(np.prod([np.abs(W).sum(axis=1).max() for W in _check_weights(weights)]))


def spectral_product(weights) -> float:
    """prod_i ||W_i||_2: the naive l2 bound (ReLU is 1-Lipschitz)."""
    return float(np.prod([np.linalg.norm(W, 2) for W in _check_weights(weights)]))


def _eclipse_fast(Ws: list[np.ndarray]) -> tuple[float, list[float]]:
    """ECLipsE-Fast for ReLU (alpha = 0, beta = 1, m = 1/2): (rho, l_i). Its point of the LipSDP LMI
    scaled by 1/rho is T_i = (l_i / 2) I, eliminated layer by layer with Schur complements."""
    X = np.eye(Ws[0].shape[1])
    ls = []
    for W in Ws[:-1]:
        K = W @ np.linalg.solve(X, W.T)
        K = 0.5 * (K + K.T)
        kmax = np.linalg.eigvalsh(K)[-1]
        if kmax <= 0:  # layer maps everything to 0: the net is constant
            return 0.0, ls + [0.0] * (len(Ws) - 1 - len(ls))
        li = 2.0 / kmax  # 1 / (2 m^2 kmax)
        ls.append(li)
        X = li * np.eye(W.shape[0]) - 0.25 * li * li * K
    R = np.linalg.cholesky(0.5 * (X + X.T))
    rho = np.linalg.norm(sla.solve_triangular(R, Ws[-1].T, lower=True), 2) ** 2  # lmax(W^T W X^-1)
    return float(rho), ls


@_single_threaded_blas()
def eclipse_fast(weights) -> float:
    """ECLipsE-Fast closed-form l2 bound (a feasible point of LipSDP-Neuron, so >= lipsdp_neuron)."""
    Ws = _check_weights(weights)
    if len(Ws) == 1:
        return float(np.linalg.norm(Ws[0], 2))
    return float(np.sqrt(_eclipse_fast(Ws)[0]))


# --- LipSDP-Neuron ------------------------------------------------------------------------------------

def _prune(Ws: list[np.ndarray]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Drop hidden neurons with all-zero input row (constant output) or all-zero output column
    (no effect): pi's Lipschitz constant is unchanged, and a zero-input neuron would make the
    barrier unbounded (its multiplier could grow without limit). Returns (weights, kept indices)."""
    Ws = [W.copy() for W in Ws]
    keep = [np.arange(W.shape[0]) for W in Ws[:-1]]
    changed = True
    while changed:
        changed = False
        for k in range(len(Ws) - 1):
            alive = np.any(Ws[k] != 0, axis=1) & np.any(Ws[k + 1] != 0, axis=0)
            if not alive.all():
                Ws[k], Ws[k + 1], keep[k] = Ws[k][alive], Ws[k + 1][:, alive], keep[k][alive]
                changed = True
    return Ws, keep


class _LMI:
    """F(rho, lambda) of the normalised net: F = C + rho E0 E0^T + sum_j lambda_j (e_pj a_j^T + a_j e_pj^T),
    with p_j = n0 + j the row of hidden neuron j and a_j = e_pj - (its input weights, placed in the
    previous block). Everything is done block by block: A is never formed densely."""

    def __init__(self, Ws: list[np.ndarray]):
        self.Ws = Ws
        self.n0 = n0 = Ws[0].shape[1]
        sizes = [W.shape[0] for W in Ws[:-1]]
        self.n = sum(sizes)
        self.N = N = n0 + self.n
        st = np.concatenate([[0], n0 + np.cumsum([0] + sizes)])
        self.blocks = [slice(a, b) for a, b in zip(st[:-1], st[1:])]  # block 0 = input, k = hidden layer k
        self.C = np.zeros((N, N))
        last = self.blocks[-1]
        self.C[last, last] = -Ws[-1].T @ Ws[-1]
        self.diag0 = np.arange(n0)

    def F(self, x: np.ndarray) -> np.ndarray:
        F = self.C.copy()
        F[self.diag0, self.diag0] += x[0]
        B = self.blocks
        for k in range(1, len(B)):
            lam = x[1 + B[k].start - self.n0:1 + B[k].stop - self.n0]
            i = np.arange(B[k].start, B[k].stop)
            F[i, i] += 2.0 * lam
            F[B[k], B[k - 1]] = -lam[:, None] * self.Ws[k - 1]
            F[B[k - 1], B[k]] = F[B[k], B[k - 1]].T
        return F

    def grad_hess(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gradient and Hessian of -log det F at Z = F^-1 (tr(Z F_i), tr(Z F_i Z F_j) in closed form)."""
        n0, B = self.n0, self.blocks
        ZA = np.empty((self.N, self.n))  # Z a_j for every neuron j
        for k in range(1, len(B)):
            cols = slice(B[k].start - n0, B[k].stop - n0)
            ZA[:, cols] = Z[:, B[k]] - Z[:, B[k - 1]] @ self.Ws[k - 1].T
        AZA = np.empty((self.n, self.n))  # a_i^T Z a_j
        for k in range(1, len(B)):
            rows = slice(B[k].start - n0, B[k].stop - n0)
            AZA[rows] = ZA[B[k]] - self.Ws[k - 1] @ ZA[B[k - 1]]
        G = ZA[n0:, :]  # G[j, i] = e_pj^T Z a_i
        g = np.empty(self.n + 1)
        g[0] = -np.trace(Z[:n0, :n0])
        g[1:] = -2.0 * np.diag(G)
        H = np.empty((self.n + 1, self.n + 1))
        H[0, 0] = np.sum(Z[:n0, :n0] ** 2)
        H[0, 1:] = H[1:, 0] = 2.0 * np.einsum("jc,cj->j", Z[n0:, :n0], ZA[:n0, :])
        H[1:, 1:] = 2.0 * (G * G.T + Z[n0:, n0:] * AZA)
        return g, H


def _logdet(F: np.ndarray):
    """(log det F, Cholesky factor), or None when F is not positive definite."""
    c, info = sla.lapack.dpotrf(F, lower=1, clean=0)
    return None if info != 0 else (2.0 * np.log(np.diag(c)).sum(), c)


def _inverse(c: np.ndarray) -> np.ndarray:
    Zi, info = sla.lapack.dpotri(c, lower=1)
    if info != 0:
        raise LipschitzError("LipSDP-Neuron: Cholesky inverse failed")
    return np.tril(Zi) + np.tril(Zi, -1).T


def _start_point(Ws: list[np.ndarray]) -> np.ndarray:
    """Strictly feasible (rho, lambda): the ECLipsE-Fast point with rho doubled."""
    rho, ls = _eclipse_fast(Ws)
    rho = 2.0 * rho
    sizes = [W.shape[0] for W in Ws[:-1]]
    return np.concatenate([[rho]] + [np.full(s, rho * li / 2.0) for s, li in zip(sizes, ls)])


def _centre(lmi: _LMI, x: np.ndarray, t: float, max_steps: int) -> tuple[np.ndarray, bool, int]:
    """Damped Newton on t rho - log det F(x), backtracking inside the PSD cone: (x, centred, steps)."""
    logdet, c = _logdet(lmi.F(x))
    f = t * x[0] - logdet
    for step in range(1, max_steps + 1):
        g, H = lmi.grad_hess(_inverse(c))
        g[0] += t
        try:
            dx = -sla.cho_solve(sla.cho_factor(H, lower=True), g)
        except np.linalg.LinAlgError:
            dx = -np.linalg.lstsq(H, g, rcond=None)[0]
        dec2 = -g @ dx  # squared Newton decrement
        if dec2 < 1e-9:
            return x, True, step
        s = 1.0
        while True:
            xn = x + s * dx
            rn = _logdet(lmi.F(xn))
            if rn is not None and t * xn[0] - rn[0] <= f - 0.25 * s * dec2:
                break
            s *= 0.5
            if s < 1e-12:
                return x, False, step
        x, (logdet, c) = xn, rn
        f = t * x[0] - logdet
        if dec2 < 1e-3:  # close enough to the central path for the N / t gap bound
            return x, True, step
    return x, False, max_steps


def _barrier(lmi: _LMI, x: np.ndarray, rtol: float, max_steps: int = 400) -> tuple[list, int]:
    """Path-following log-det barrier from a strictly feasible x. Returns the centred points as
    [(x, N / t)], N / t bounding rho - rho_opt there, and the Newton step count."""
    t, steps, path = lmi.N / x[0], 0, []
    while steps < max_steps:
        x, centred, n = _centre(lmi, x, t, max_steps - steps)
        steps += n
        if not centred:
            break
        path.append((x, lmi.N / t))
        if lmi.N / t <= rtol * x[0]:
            break
        t *= 8.0
    return path, steps


@_single_threaded_blas()
def solve_lipsdp_neuron(weights, rtol: float = 1e-6) -> LipSDPResult:
    """LipSDP-Neuron with a verified feasible point; ``rtol`` is the relative duality-gap target on rho."""
    Ws = _check_weights(weights)
    norms = [np.linalg.norm(W, 2) for W in Ws]
    hidden = [W.shape[0] for W in Ws[:-1]]
    zeros = tuple(np.zeros(h) for h in hidden)
    if len(Ws) == 1 or min(norms) == 0.0:
        L = norms[0] if len(Ws) == 1 else 0.0
        rho = L * L * (1 + RHO_INFLATION)
        return LipSDPResult(float(np.sqrt(rho)), float(rho), zeros, 0.0, 0, 0.0)
    # Normalise every layer to ||W||_2 = 1 (exact: ReLU is positively homogeneous, and the LMI of the
    # scaled net is a positive diagonal congruence of this one with rho, lambda rescaled).
    Wn, keep = _prune([W / s for W, s in zip(Ws, norms)])
    if any(W.size == 0 for W in Wn):  # a layer lost every neuron: pi is constant
        return LipSDPResult(0.0, 0.0, zeros, 0.0, 0, 0.0)
    lmi = _LMI(Wn)
    x0 = _start_point(Wn)
    path, steps = _barrier(lmi, x0, rtol)
    # Verify the best point; fall back to more interior ones (the start point is feasible by construction).
    for x, gap in list(reversed(path)) + [(x0, np.inf)]:
        xv = x.copy()
        xv[0] *= 1.0 + RHO_INFLATION
        eig = np.linalg.eigvalsh(lmi.F(xv))
        # eigvalsh is backward stable: a margin of 100 N eps ||F|| covers its rounding.
        if eig[0] > 100 * lmi.N * np.finfo(float).eps * np.abs(eig).max() and np.all(xv[1:] >= 0):
            break
    else:
        raise LipschitzError(f"LipSDP-Neuron: no point passed the numpy check (min eig {eig[0]:.3g})")
    P = float(np.prod(norms))
    # Back to the original scale: with x_k = c_k y_k, c_k = prod_{i<k} ||W_i||, the original LMI is
    # P^2 times this one for rho = P^2 rho_hat and T_k = (P / c_k)^2 T_hat_k.
    c = np.cumprod(norms)[:-1]
    lam_full, off = [], 1
    for k, h in enumerate(hidden):
        lam = np.zeros(h)
        lam[keep[k]] = xv[off:off + len(keep[k])] * (P / c[k]) ** 2
        lam_full.append(lam)
        off += len(keep[k])
    rel_gap = np.sqrt(xv[0] / (x[0] - gap)) - 1 if gap < x[0] else np.inf
    return LipSDPResult(P * float(np.sqrt(xv[0])), P * P * float(xv[0]), tuple(lam_full), float(rel_gap), steps,
                        float(eig[0]))


def lipsdp_neuron(weights) -> float:
    """LipSDP-Neuron l2 Lipschitz bound (verified; see the module docstring)."""
    return solve_lipsdp_neuron(weights).lipschitz


# --- lower bound -----------------------------------------------------------------------------------------

@_single_threaded_blas()
def sampled_lower_bound(weights, biases, n_samples: int = 4096, box: float | np.ndarray = 10.0,
                        rng: np.random.Generator | int | None = 0, ascent_steps: int = 50,
                        n_ascent: int = 32) -> float:
    """A true lower bound on pi's l2 Lipschitz constant on the box [-box, box] (half-widths, SI units):
    max ||d pi/ds||_2 over uniform samples, then gradient ascent on the difference quotient
    ||pi(x) - pi(y)|| / ||x - y|| started from the best samples along their top singular vectors
    (the Jacobian is piecewise constant, so ascent on its norm alone would not move)."""
    Ws = _check_weights(weights)
    bs = [np.asarray(b, dtype=float) for b in biases]
    if [b.shape for b in bs] != [(W.shape[0],) for W in Ws]:
        raise ValueError(f"biases have shapes {[b.shape for b in bs]}, the weights need {[(W.shape[0],) for W in Ws]}")
    rng = np.random.default_rng(rng)
    n_in = Ws[0].shape[1]
    half = np.broadcast_to(np.asarray(box, dtype=float), (n_in,))
    S = rng.uniform(-1.0, 1.0, (n_samples, n_in)) * half
    J = local_jacobian(Ws, bs, S)
    U, sv, Vt = np.linalg.svd(J)
    best = float(sv[:, 0].max())
    top = np.argsort(sv[:, 0])[-n_ascent:]
    x = S[top]
    y = np.clip(x + 1e-3 * Vt[top, 0, :] * half, -half, half)
    step = 0.05  # in box-normalised coordinates u = s / half
    for _ in range(ascent_steps):
        d, dp = x - y, forward(Ws, bs, x) - forward(Ws, bs, y)
        n2, q2 = np.sum(d * d, 1, keepdims=True), np.sum(dp * dp, 1, keepdims=True)
        ok = n2[:, 0] > 0
        best = max(best, float(np.sqrt(q2[ok] / n2[ok]).max(initial=0.0)))
        # gradient of q2 / n2 w.r.t. x and y
        gx = 2 * (np.einsum("nij,ni->nj", local_jacobian(Ws, bs, x), dp) * n2 - q2 * d) / n2 ** 2
        gy = 2 * (-np.einsum("nij,ni->nj", local_jacobian(Ws, bs, y), dp) * n2 + q2 * d) / n2 ** 2
        gx, gy = gx * half, gy * half  # gradients w.r.t. u
        scale = step / (np.linalg.norm(np.hstack([gx, gy]), axis=1, keepdims=True) + 1e-300)
        x = np.clip(x + scale * gx * half, -half, half)
        y = np.clip(y + scale * gy * half, -half, half)
        step *= 0.95
    return best
