"""Theorem 1 (paper eq. 9) as an SDP in cvxpy, solved by Clarabel, and re-verified in numpy.

Centred, lifted form (eq. 9 after xi = delta v), v = [s; u_NN], J_zeta in [lo, hi] entrywise:
zeta = C v + sum_(i,j) e_i xi_ij with xi_ij = (delta_ij - c_ij) v_j and
lambda_ij (rho_ij^2 v_j^2 - xi_ij^2) >= 0 per entry of width rho > 0 (the others are constants
in C); structured channels add omega_k = (sigma_k - centre_k)(c_k . v) with multiplier mu_k.
How rho and C follow from the bounds, and the NN QCs, are the entries of
:mod:`certify.variants`. S-procedure on z = [s; w; xi; omega]:
2 s^T P s_dot + sum(multiplier * QC) <= t I, trace P = 1; a certificate iff t < 0 and the numpy
re-check of the assembled matrix agrees.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from rossgc_mav.core.model import QuadModel

from .bounds import SectorBounds
from .variants import NN_QCS, NnQc, get_nn_qc, get_sector_qc
from rossgc_mav.core.vehicle import N_INPUT, N_STATE

__all__ = ["LmiProblem", "LmiResult", "assemble", "assembled_matrix", "solve_lmi", "solve_lmi_shaped"]

N, NU = N_STATE, N_INPUT
WIDTH_TOL = 1e-12


@dataclass(frozen=True)
class LmiProblem:
    """Constant data of one LMI instance (everything but the decision variables)."""

    A: np.ndarray  # (12, 12) A_K + centres of d zeta/d s (+ alpha centre terms)
    B: np.ndarray  # (12, 4)  centres of d zeta/d u (contains B0)
    lifted: np.ndarray  # (k, 2) (i, j) of the lifted entries, j >= 12 is u_{j-12}
    rho: np.ndarray  # (k,) radii of the lifted entries
    alpha_rows: np.ndarray  # (a,) rows of the structured channels (alpha and thrust tilt)
    alpha_c: np.ndarray  # (a, 16) c of each channel
    alpha_r: np.ndarray  # (a,) radius of the channel's sigma
    L: float
    qc_variant: str  # a key of certify.variants.QC_VARIANTS
    nn_qc: str  # a key of certify.variants.NN_QCS

    @property
    def nn(self) -> NnQc:
        return NN_QCS[self.nn_qc]

    @property
    def n_w(self) -> int:
        return NU * N if self.nn.per_entry else NU

    @property
    def dim(self) -> int:
        return N + self.n_w + len(self.lifted) + len(self.alpha_rows)

    def v_map(self) -> np.ndarray:
        """(16, dim): v = [s; u] as a linear map of z."""
        V = np.zeros((N + NU, self.dim))
        V[:N, :N] = np.eye(N)
        if self.nn.per_entry:  # u_k = sum_j eta_kj, eta ordered (k, j)
            for k in range(NU):
                V[N + k, N + k * N: N + (k + 1) * N] = 1.0
        else:
            V[N:, N:N + NU] = np.eye(NU)
        return V

    def sdot_map(self) -> np.ndarray:
        """(12, dim) G with s_dot = G z."""
        V = self.v_map()
        G = np.hstack([self.A, self.B]) @ V
        off = N + self.n_w
        for idx, (i, _) in enumerate(self.lifted):
            G[i, off + idx] += 1.0
        off += len(self.lifted)
        for idx, row in enumerate(self.alpha_rows):
            G[row, off + idx] += 1.0
        return G


@dataclass(frozen=True)
class LmiResult:
    feasible: bool  # t < 0 and the numpy re-check passed
    status: str
    t: float  # optimal max-eigenvalue bound (trace P = 1)
    P: np.ndarray | None
    lam: np.ndarray | None  # multipliers of the lifted entries
    mu: np.ndarray | None  # multipliers of the alpha channels
    gamma: np.ndarray | None  # NN multipliers: (1,) for l2, (4, 12) for per-entry
    max_eig: float  # numpy: largest eigenvalue of the assembled matrix
    margin: float  # -max_eig / max(1, ||assembled||_2)
    solve_s: float
    problem: LmiProblem
    extra: dict = field(default_factory=dict)


def assemble(model: QuadModel, K: np.ndarray, bounds: SectorBounds, L: float, alpha_lo, alpha_hi,
             qc_variant: str = "tight", nn_qc: str = "l2") -> LmiProblem:
    """Constant data of the eq. (9) LMI for one gain, box, L and set of sector bounds.

    Parameters
    ----------
    model : QuadModel
        Plant of eq. (10); gives A_K = A0 + B0 M^-1 K.
    K : (4, 12) array
        Nominal gain, wrench deviation [N, N m] per state deviation (state order of
        ``rossgc_mav.core.model``).
    bounds : SectorBounds
        Bounds of J_zeta (or of the secant matrix) on the box and at this L, (12, 16) ``lo`` and
        ``hi``; structured (with ``channels``) exactly when the variant needs them.
    L : float
        Lipschitz bound of u_NN [N of motor thrust per unit of ||s||_2].
    alpha_lo, alpha_hi : (4,) array_like
        Parameter box [-]; unused here, the bounds already cover it.
    qc_variant : str
        A key of :data:`certify.variants.QC_VARIANTS`.
    nn_qc : str
        A key of :data:`certify.variants.NN_QCS`.

    Returns
    -------
    LmiProblem
        A (12, 12), B (12, 4), the lifted entries (k, 2) with radii (k,), the channel rows (a,),
        vectors (a, 16) and radii (a,).

    Raises
    ------
    ValueError
        An unknown variant, or bounds whose ``structured`` differs from what the variant needs.
    """
    qc = get_sector_qc(qc_variant)
    get_nn_qc(nn_qc)  # validates the name; LmiProblem.nn reads the entry
    if qc.structured != bounds.structured:
        raise ValueError(f"the {qc.name!r} QC needs {'structured' if qc.structured else 'unstructured'} "
                         "sector bounds")
    A_K, _ = model.closed_loop_linear(K)
    c = 0.5 * (bounds.lo + bounds.hi)
    rho = qc.radius(bounds.lo, bounds.hi)
    lifted = np.argwhere(rho > WIDTH_TOL)
    C = c if qc.exact_centres else np.where(rho > WIDTH_TOL, c, 0.0)
    A, B = A_K + C[:, :N], C[:, N:].copy()
    rows, cs, rs = [], [], []
    for ch in bounds.channels:  # structured: sigma in [lo, hi] times c . v in one row
        ac, ar = 0.5 * (ch.lo + ch.hi), 0.5 * (ch.hi - ch.lo)
        A[ch.row] += ac * ch.c[:N]
        B[ch.row] += ac * ch.c[N:]
        if ar > WIDTH_TOL:
            rows.append(ch.row), cs.append(ch.c), rs.append(ar)
    return LmiProblem(A=A, B=B, lifted=lifted, rho=rho[tuple(lifted.T)] if len(lifted) else np.zeros(0),
                      alpha_rows=np.array(rows, dtype=int), alpha_c=np.array(cs).reshape(-1, N + NU),
                      alpha_r=np.array(rs), L=float(L), qc_variant=qc_variant, nn_qc=nn_qc)


def _qc_parts(prob: LmiProblem):
    """Constant pieces: for each lifted entry its v-index; index blocks of z."""
    V = prob.v_map()
    off_xi = N + prob.n_w
    off_om = off_xi + len(prob.lifted)
    return V, off_xi, off_om


def assembled_matrix(prob: LmiProblem, P, lam, mu, gamma) -> np.ndarray:
    """Numpy value of the S-procedure matrix (used to re-verify a solver answer)."""
    V, off_xi, off_om = _qc_parts(prob)
    G = prob.sdot_map()
    Ss = np.zeros((N, prob.dim))
    Ss[:, :N] = np.eye(N)
    Mx = Ss.T @ P @ G
    Mx = Mx + Mx.T
    d_v = np.zeros(N + NU)
    if len(lam):
        np.add.at(d_v, prob.lifted[:, 1], lam * prob.rho ** 2)
    Mx += V.T @ np.diag(d_v) @ V
    diag = np.zeros(prob.dim)
    diag[off_xi:off_om] -= lam
    for k in range(len(prob.alpha_rows)):
        cz = prob.alpha_c[k] @ V
        Mx += mu[k] * prob.alpha_r[k] ** 2 * np.outer(cz, cz)
        diag[off_om + k] -= mu[k]
    if not prob.nn.per_entry:
        diag[:N] += gamma[0] * prob.L ** 2
        diag[N:N + NU] -= gamma[0]
    else:
        g = np.asarray(gamma).reshape(NU, N)
        diag[:N] += prob.L ** 2 * g.sum(axis=0)
        diag[N:N + NU * N] -= g.reshape(-1)
    return Mx + np.diag(diag)


def _lmi_expression(prob: LmiProblem):
    """cvxpy variables (P, lam, mu, gamma) and the S-procedure matrix expression."""
    V, off_xi, off_om = _qc_parts(prob)
    G = prob.sdot_map()
    nl, na = len(prob.lifted), len(prob.alpha_rows)
    P = cp.Variable((N, N), symmetric=True)
    lam = cp.Variable(nl, nonneg=True) if nl else None
    mu = cp.Variable(na, nonneg=True) if na else None
    gamma = cp.Variable(NU * N if prob.nn.per_entry else 1, nonneg=True)
    Ss = np.zeros((N, prob.dim))
    Ss[:, :N] = np.eye(N)
    PG = Ss.T @ P @ G
    expr = PG + PG.T
    parts = []  # the diagonal contributions, as one vector expression
    if nl:
        Agg = np.zeros((N + NU, nl))  # d_v[j] = sum over lifted entries in column j of lam * rho^2
        Agg[prob.lifted[:, 1], np.arange(nl)] = prob.rho ** 2
        expr = expr + V.T @ cp.diag(Agg @ lam) @ V
    if not prob.nn.per_entry:
        parts.append(prob.L ** 2 * gamma[0] * np.ones(N))
        parts.append(-gamma[0] * np.ones(NU))
    else:
        Sum = np.kron(np.ones((1, NU)), np.eye(N))  # s_j diag += L^2 sum_k gamma_kj
        parts.append(prob.L ** 2 * (Sum @ gamma))
        parts.append(-gamma)
    if nl:
        parts.append(-lam)
    if na:
        parts.append(-mu)
        for k in range(na):
            cz = prob.alpha_c[k] @ V
            expr = expr + mu[k] * (prob.alpha_r[k] ** 2 * np.outer(cz, cz))
    expr = expr + cp.diag(cp.hstack(parts))
    return P, lam, mu, gamma, expr


def _finish(prob, problem, P, lam, mu, gamma, t_value_fn, t0) -> LmiResult:
    dt = time.perf_counter() - t0
    status = problem.status
    t_val = t_value_fn()
    if P.value is None or t_val is None:
        return LmiResult(False, str(status), np.inf, None, None, None, None, np.inf, -np.inf, dt, prob)
    Pv = 0.5 * (P.value + P.value.T)
    lv = np.maximum(lam.value, 0.0) if lam is not None else np.zeros(0)
    mv = np.maximum(mu.value, 0.0) if mu is not None else np.zeros(0)
    gv = np.maximum(gamma.value, 0.0)
    Mx = assembled_matrix(prob, Pv, lv, mv, gv)
    max_eig = float(np.linalg.eigvalsh(Mx).max())
    margin = -max_eig / max(1.0, float(np.linalg.norm(Mx, 2)))
    p_ok = np.linalg.eigvalsh(Pv).min() > 0
    feasible = status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and t_val < 0 and margin > 1e-9 and p_ok
    return LmiResult(feasible, str(status), float(t_val), Pv, lv, mv,
                     gv.reshape(NU, N) if prob.nn.per_entry else gv, max_eig, margin, dt, prob)


def _solve(problem) -> None:
    try:
        problem.solve(solver=cp.CLARABEL)
    except cp.error.SolverError:
        pass  # status stays unsolved; _finish reports it infeasible


def solve_lmi(prob: LmiProblem) -> LmiResult:
    """Minimise t s.t. matrix <= t I, P >= 1e-6 I, trace P = 1, multipliers >= 0."""
    P, lam, mu, gamma, expr = _lmi_expression(prob)
    t = cp.Variable()
    problem = cp.Problem(cp.Minimize(t), [expr << t * np.eye(prob.dim), P >> 1e-6 * np.eye(N), cp.trace(P) == 1.0])
    t0 = time.perf_counter()
    _solve(problem)
    return _finish(prob, problem, P, lam, mu, gamma, lambda: t.value, t0)


def solve_lmi_shaped(prob: LmiProblem, box_half: np.ndarray, motor_rows: np.ndarray, motor_margin: np.ndarray,
                     beta: float = 0.5, eps: float = 1e-4, weights: np.ndarray | None = None) -> LmiResult:
    """Same LMI, but choose P for a large invariant set: with level 1, {s^T P s <= 1} inside the
    box ([[P, e_j], [e_j^T, h_j^2]] >= 0) and, for motor i with thrust deviation a_i . s + u_i,
    |u_i| <= L |s|: a_i^T P^-1 a_i <= (beta m_i)^2 and P >= (L / ((1 - beta) m_i))^2 I. Minimises
    trace(diag(w h^2) P) (w: per-state weights, default 1). Returns t = max eig of the matrix."""
    P, lam, mu, gamma, expr = _lmi_expression(prob)
    cons = [expr << -eps * np.eye(prob.dim)]
    for j in range(N):
        e = np.zeros((N, 1))
        e[j] = 1.0
        cons.append(cp.bmat([[P, e], [e.T, np.array([[box_half[j] ** 2]])]]) >> 0)
    for a, m_i in zip(motor_rows, motor_margin):
        cons.append(cp.bmat([[P, a[:, None]], [a[None, :], np.array([[(beta * m_i) ** 2]])]]) >> 0)
    cons.append(P >> (prob.L / ((1 - beta) * np.min(motor_margin))) ** 2 * np.eye(N))
    w = np.ones(N) if weights is None else np.asarray(weights, float)
    problem = cp.Problem(cp.Minimize(cp.trace(np.diag(w * box_half ** 2) @ P) / N), cons)
    t0 = time.perf_counter()
    _solve(problem)

    def t_val():
        if P.value is None:
            return None
        Mx = assembled_matrix(prob, 0.5 * (P.value + P.value.T), np.maximum(lam.value, 0) if lam is not None else
                              np.zeros(0), np.maximum(mu.value, 0) if mu is not None else np.zeros(0),
                              np.maximum(gamma.value, 0))
        return float(np.linalg.eigvalsh(Mx).max())

    return _finish(prob, problem, P, lam, mu, gamma, t_val, t0)
