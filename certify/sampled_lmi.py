"""The one-period Lyapunov condition of the lifted loop (:mod:`certify.sampled`) as an SDP in
cvxpy (Clarabel), its numpy re-assembly, and the invariant level set inside the region where
the sector bounds hold.

zeta = [z (nz); u_NN (4); omega (one per uncertain state row); r (12)], z_{k+1} = G zeta, z_k = S zeta.
With V(z) = z^T P z:
    H = G^T P G - (1 - kappa) S^T P S + sum_e lambda_e ([z; u]^T Q_e [z; u] - omega_e^2)
        + lambda_r ([z; u]^T R [z; u] - |r|^2) + gamma (L^2 |s|_W^2 - |u_NN|^2)
(Q_e, R: :func:`build_problem`). H <= 0 gives V(z_{k+1}) <= (1 - kappa) V(z_k) for every zeta the
constraints allow (S-procedure); |s|_W is the state norm L is measured in (the SI 2-norm, or
||s / state_scale||_2: :func:`certify.sampled.norm_weights`). The solver works on H / h in scaled units (:func:`zeta_scales`)
with G - S expanded, so that the O(1) parts of G^T P G and S^T P S never cancel in floating point.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from rossgc_mav.core.vehicle import N_INPUT, N_STATE

from .bounds import SectorBounds
from .sampled import Lifted, norm_weights
from .sampled_bounds import deviation_bound, remainder_bound

__all__ = ["SampledProblem", "SampledResult", "build_problem", "decrease_matrix", "region_functionals",
           "EIG_MARGIN2", "max_state_norm", "region_matrix", "solve_margin", "solve_sampled", "sampled_level", "zeta_scales"]

N, NU = N_STATE, N_INPUT
WIDTH_TOL = 1e-12
KAPPA = 1e-5  # required decrease of V per period, relative (a decay rate of kappa / (2 h))
# the margin rule shared with certify/check_sampled.py: the largest eigenvalue of H~ (H / h in the
# z_scale units) must be below -EIG_MARGIN2 ||H~||_2
EIG_MARGIN2 = 1e-9


@dataclass(frozen=True)
class SampledProblem:
    lifted: Lifted
    L: float
    rows: np.ndarray  # (n_e,) state row each omega_e enters
    forms: np.ndarray  # (n_e, nz + 4, nz + 4): omega_e^2 <= [z; u]^T forms[e] [z; u]
    rem: np.ndarray  # (nz + 4, nz + 4): |r|^2 <= [z; u]^T rem [z; u] (the remainder, Groenwall)
    eps_s: float
    eps_T: float
    kappa: float = KAPPA
    r_weight: np.ndarray | None = None  # (12,): the QC bounds sum_i r_weight_i r_i^2 (None: all ones)
    state_scale: np.ndarray | None = None  # (12,): L from ||s / state_scale||_2 (None: the SI 2-norm)

    @property
    def nz(self) -> int:
        return self.lifted.nz

    @property
    def n_e(self) -> int:
        return len(self.rows)

    @property
    def dim(self) -> int:
        return self.nz + NU + self.n_e + N

    def blocks(self):
        """(G (nz, dim), S (nz, dim)): z_{k+1} = G zeta, z_k = S zeta."""
        nz, ne = self.nz, self.n_e
        G = np.zeros((nz, self.dim))
        G[:, :nz], G[:, nz:nz + NU] = self.lifted.A, self.lifted.B
        G[self.rows, nz + NU + np.arange(ne)] = 1.0
        G[:N, nz + NU + ne:] = np.eye(N)
        S = np.zeros((nz, self.dim))
        S[:, :nz] = np.eye(nz)
        return G, S

    def qc_quadratics(self):
        """The constant quadratic forms (dim, dim) of each QC: one per omega, and the NN's."""
        nz, ne, dim = self.nz, self.n_e, self.dim
        ent = []
        k = nz + NU
        for e in range(ne):
            Q = np.zeros((dim, dim))
            Q[:k, :k] = self.forms[e]
            Q[k + e, k + e] = -1.0
            ent.append(Q)
        Es = np.zeros((N, dim))
        Es[:, :N] = np.diag(norm_weights(self.state_scale))
        Eu = np.zeros((NU, dim))
        Eu[:, nz:nz + NU] = np.eye(NU)
        R = np.zeros((dim, dim))
        R[:k, :k] = self.rem
        R[k + ne:, k + ne:] -= np.diag(np.ones(N) if self.r_weight is None else self.r_weight)
        return ent + [R], self.L ** 2 * Es.T @ Es - Eu.T @ Eu


def _typical(z_scale: np.ndarray, L: float, state_scale: np.ndarray | None = None) -> np.ndarray:
    """Typical sizes of [z; u_NN]: z_scale, and L |z_scale_s|_W for u_NN."""
    return np.r_[z_scale, np.full(NU, max(L, 1e-3) * np.linalg.norm(norm_weights(state_scale) * z_scale[:N]))]


REMAINDER_NORMS = ("si", "z_scale")


def build_problem(lifted: Lifted, bounds: SectorBounds, L: float, z_scale: np.ndarray,
                  kappa: float = KAPPA, remainder_norm: str = "si",
                  state_scale: np.ndarray | None = None) -> SampledProblem:
    """The QC data of the lifted loop from structured bounds (12, 16) with channels: one omega_i
    per uncertain state row (the first-order deviation of that row over the period), and the
    remainder vector r.

    Its parts, each with a quadratic bound |a_j|^2 <= [z; u]^T Q_j [z; u]:
    * the state columns: sum_j delta_j s_j(0), |delta_j| <= h rho_j: Cauchy-Schwarz gives
      (sum rho) sum rho s_j^2;
    * each channel sigma (c . T(t)): T(t) is an exact convex combination of T(0) and the held command
      v whose weights average (c_a, c_b) over the period: (h c_a sr)^2 (c . T(0))^2 and the same for v;
    Then |omega_i|^2 <= (sum_j t_j) sum_j Q_j / t_j for any t_j > 0; t_j = the size of part j at
    z_scale (only the tightness depends on it). The remainder: ||r|| <= eps_s |s| + eps_T (|T| + |v|)
    (:func:`certify.sampled_bounds.remainder_bound`), squared by Cauchy-Schwarz into R; the norms are
    the SI 2-norm (remainder_norm "si") or the 2-norm in z_scale units ("z_scale": ||x / z_scale||,
    which does not mix m, rad and N; sound for any positive scale, like a multiplier). state_scale: the
weighted state norm of the NN constraint (:class:`SampledProblem`)."""
    h = lifted.timing.period_s
    ca, cb = lifted.timing.lag_weights
    rad = 0.5 * (bounds.hi - bounds.lo)
    rad[rad <= WIDTH_TOL] = 0.0
    if np.any(rad[:, N:] > 1e-6 * np.abs(bounds.hi[:, N:])):
        raise ValueError("sampled-data bounds must carry the thrust columns as channels (structured=True)")
    nz = lifted.nz
    dim_src = nz + NU  # sources live on [z; u_NN]
    parts: list[list[np.ndarray]] = [[] for _ in range(N)]
    for i in range(N):
        js = np.flatnonzero(rad[i, :N])
        if len(js):
            Q = np.zeros((dim_src, dim_src))
            Q[js, js] = h ** 2 * rad[i, js].sum() * rad[i, js]
            parts[i].append(Q)
    for ch in bounds.channels:
        sr = 0.5 * (ch.hi - ch.lo)
        if sr <= WIDTH_TOL:
            continue
        if np.any(ch.c[:N]):
            raise ValueError(f"channel {ch.kind}: expected a thrust-only vector (K = 0 in the lifted bounds)")
        cT = np.zeros(dim_src)
        cT[N:N + NU] = ch.c[N:]
        cv = ch.c[N:] @ lifted.V
        for src, w in ((cT, ca), (cv, cb)):
            if np.any(src):
                parts[ch.row].append((h * w * sr) ** 2 * np.outer(src, src))
    if remainder_norm not in REMAINDER_NORMS:
        raise ValueError(f"remainder_norm must be one of {REMAINDER_NORMS}, found {remainder_norm!r}")
    d = np.ones(N + NU) if remainder_norm == "si" else np.asarray(z_scale, float)[:N + NU]
    eps_s, eps_T = remainder_bound(lifted, deviation_bound(bounds), None if remainder_norm == "si" else d)
    # the thrust columns' rounding width is first order but tiny: |int delta_T T dt| <= h |rad_T| (|T0| + |v|)
    eps_T += h * float(np.linalg.norm(rad[:, N:] * d[N:] / d[:N, None], 2))
    Es = np.zeros((N, dim_src))
    Es[:, :N] = np.diag(1.0 / d[:N])
    ET = np.zeros((NU, dim_src))
    ET[:, lifted.sl("T")] = np.diag(1.0 / d[N:])
    EV = lifted.V / d[N:, None]
    kr = eps_s + 2 * eps_T
    rem = kr * (eps_s * Es.T @ Es + eps_T * (ET.T @ ET + EV.T @ EV))
    typ = _typical(z_scale, L, state_scale)
    forms, rows = [], []
    for i in range(N):
        qs = [Q for Q in parts[i] if np.any(Q)]
        if not qs:
            continue
        t = np.array([np.sqrt(max(typ ** 2 @ np.diag(Q), 0.0)) for Q in qs])
        t = np.maximum(t, 1e-6 * t.max())  # any t_j > 0 is sound
        forms.append(t.sum() * sum(Q / tj for Q, tj in zip(qs, t)))
        rows.append(i)
    return SampledProblem(lifted, float(L), np.array(rows, dtype=int), np.array(forms), rem, eps_s, eps_T, kappa,
                          None if remainder_norm == "si" else d[:N] ** -2.0,
                          None if state_scale is None else np.asarray(state_scale, float))


def decrease_matrix(prob: SampledProblem, P, lam, gamma) -> np.ndarray:
    """Numpy value of H (re-verifies a solver answer)."""
    G, S = prob.blocks()
    ent, nn = prob.qc_quadratics()
    Dl = G - S  # O(h): expanded so that nothing O(1) cancels in floating point
    X = Dl.T @ P @ S
    H = Dl.T @ P @ Dl + X + X.T + prob.kappa * S.T @ P @ S + gamma * nn
    for l, Q in zip(lam, ent):
        H = H + l * Q
    return 0.5 * (H + H.T)


@dataclass(frozen=True)
class SampledResult:
    feasible: bool
    status: str
    P: np.ndarray | None
    lam: np.ndarray | None  # (n_e + 1,) multipliers of the omegas, then of the remainder
    gamma: float  # NN multiplier
    max_eig: float  # of H in the solver's units (zeta scaled by zeta_scales)
    margin: float  # -max_eig / ||H||_2 in those units (the checker applies its own rule)
    solve_s: float
    problem: SampledProblem


def _affine_H(prob: SampledProblem):
    """H / h as one affine map of the variables: vec(H) / h = Mp vec(P) + Mq [lam; gamma] (built
    with Kronecker products so that cvxpy canonicalises it in one step)."""
    G, S = prob.blocks()
    ent, nn = prob.qc_quadratics()
    # G^T P G - (1 - kappa) S^T P S with Dl = G - S = O(h) expanded, so that nothing O(1) cancels
    # inside the solver, and divided by h (then H / h is O(1), like the continuous-time condition)
    Dl = G - S
    Mp = (np.kron(Dl.T, Dl.T) + np.kron(S.T, Dl.T) + np.kron(Dl.T, S.T) + prob.kappa * np.kron(S.T, S.T))
    Mq = np.stack([Q.reshape(-1, order="F") for Q in (*ent, nn)], axis=1)
    h = prob.lifted.timing.period_s
    return Mp / h, Mq / h


def zeta_scales(prob: SampledProblem, z_scale: np.ndarray) -> np.ndarray:
    """(dim,) units of zeta in the SDP: z_scale for z, L |z_scale_s| for u_NN, and for each omega and
    the remainder the size their bound allows at that z (conditioning only; the re-assembly and the
    certificate use SI)."""
    typ = _typical(z_scale, prob.L, prob.state_scale)
    t2 = typ ** 2  # independent coordinates of typical size: E[form] = sum_j typ_j^2 form_jj
    om = np.sqrt(np.maximum(np.einsum("j,ejj->e", t2, prob.forms), 0.0))
    r = np.sqrt(max(t2 @ np.diag(prob.rem), 0.0) / N)
    r = np.full(N, r) if prob.r_weight is None else r / np.sqrt(prob.r_weight)  # the QC bounds sum_i w_i r_i^2
    scales = np.r_[om, r]
    scales = np.maximum(scales, 1e-6 * max(scales.max(), 1e-300))
    return np.r_[typ, scales]


def _scaled_H(prob: SampledProblem, z_scale: np.ndarray):
    """cvxpy (P~, multipliers, H~) in the solver's units: P~ = S P S with S = diag(z_scale), and
    zeta in the units of :func:`zeta_scales` (vec(H~) = (S_g (x) S_g) vec(H), column-major)."""
    nz, dim = prob.nz, prob.dim
    Mp, Mq = _affine_H(prob)
    sz = np.asarray(z_scale, float)
    sg = zeta_scales(prob, sz)
    row = np.kron(sg, sg)
    Mp_t = (row[:, None] * Mp) / np.kron(sz, sz)[None, :]
    Mq_t = row[:, None] * Mq
    Pt = cp.Variable((nz, nz), symmetric=True)
    q = cp.Variable(Mq.shape[1], nonneg=True)  # [lam (omegas); lam_r (remainder); gamma]
    H = cp.reshape(Mp_t @ cp.vec(Pt, order="F") + Mq_t @ q, (dim, dim), order="F")
    return Pt, q, 0.5 * (H + H.T), sg


def _result(prob, problem, Pt, q, sz, sg, dt) -> SampledResult:
    if Pt.value is None:
        return SampledResult(False, str(problem.status), None, None, 0.0, np.inf, -np.inf, dt, prob)
    Pv = Pt.value / np.outer(sz, sz)
    Pv = 0.5 * (Pv + Pv.T)
    qv = np.maximum(q.value, 0.0)
    lv, gv = qv[:-1], float(qv[-1])
    Hs = decrease_matrix(prob, Pv, lv, gv) * np.outer(sg, sg) / prob.lifted.timing.period_s
    max_eig = float(np.linalg.eigvalsh(Hs).max())
    margin = -max_eig / float(np.linalg.norm(Hs, 2))
    ok = (problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) and margin > 2 * EIG_MARGIN2
          and np.linalg.eigvalsh(Pv).min() > 0)
    return SampledResult(bool(ok), str(problem.status), Pv, lv, gv, max_eig, margin, dt, prob)


# Clarabel settings tried in turn until one solves: on this SDP Clarabel sometimes stops with a numerical
# error at its first iteration under one setting and solves under another (1e-7 tolerances, then its
# defaults, then more static regularisation). Every answer is re-verified in numpy (and by the checker's
# Cholesky), so which setting solved changes no claim.
_SOLVER_TRIES = ({"tol_feas": 1e-7, "tol_gap_abs": 1e-7, "tol_gap_rel": 1e-7}, {},
                 {"static_regularization_constant": 1e-7, "max_iter": 400})


def _run(problem) -> float:
    t0 = time.perf_counter()
    for settings in _SOLVER_TRIES:
        try:
            problem.solve(solver=cp.CLARABEL, **settings)
        except cp.error.SolverError:
            continue  # status stays unsolved ("solver failed" in the result) unless a later try solves
        if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE, cp.INFEASIBLE):
            break
    return time.perf_counter() - t0


def solve_margin(prob: SampledProblem, z_scale: np.ndarray) -> SampledResult:
    """Minimise t with H~ <= t I, trace P~ = 1: feasible iff t < 0 (and the numpy re-check agrees).
    The robust feasibility test of the L search."""
    Pt, q, H, sg = _scaled_H(prob, z_scale)
    t = cp.Variable()
    problem = cp.Problem(cp.Minimize(t), [H << t * np.eye(prob.dim), cp.trace(Pt) == 1, Pt >> 0])
    return _result(prob, problem, Pt, q, np.asarray(z_scale, float), sg, _run(problem))


def solve_sampled(prob: SampledProblem, D_region: np.ndarray, z_scale: np.ndarray,
                  weights: np.ndarray | None = None, eps: float = 1e-4) -> SampledResult:
    """Find P with H <= 0 (strictly: H~ <= -eps I) and P >= D_region (so that the unit level set lies
    where z^T D_region z <= 1: the caller sums a a^T / b^2 of the functionals it needs there).
    Minimises sum_j w_j P~_jj over s (a large set where w weighs): the shaping step."""
    Pt, q, H, sg = _scaled_H(prob, z_scale)
    sz = np.asarray(z_scale, float)
    w = np.ones(N) if weights is None else np.asarray(weights, float)
    problem = cp.Problem(cp.Minimize(cp.sum(cp.multiply(w, cp.diag(Pt)[:N]))),
                         [H << -eps * np.eye(prob.dim), Pt >> D_region * np.outer(sz, sz)])
    return _result(prob, problem, Pt, q, sz, sg, _run(problem))


def region_functionals(lifted: Lifted, angle_half, yaw_half, rate_half, thrust_dev_N, model):
    """Linear functionals a (nz,) with bounds b [SI]: what must hold on the level set for the
    sector bounds (angles, rates, total thrust of T and of every delay-line command) and for the
    rotor thrusts (T and the delay line within the motor limits). Returns (a (k, nz), b (k,),
    names)."""
    nz, d = lifted.nz, lifted.timing.delay_periods
    v = model.vehicle
    up = v.max_thrust_N - model.hover_thrust
    down = model.hover_thrust - v.min_thrust_N
    A, b, names = [], [], []

    def add(a, bound, name):
        A.append(a), b.append(bound), names.append(name)

    for j, half, nm in ((3, angle_half, "phi"), (4, angle_half, "theta"), (5, yaw_half, "psi"),
                        (9, rate_half, "p"), (10, rate_half, "q"), (11, rate_half, "r")):
        a = np.zeros(nz)
        a[j] = 1.0
        add(a, half, nm)
    for blk in ["T"] + [f"q{j}" for j in range(1, d + 1)]:
        a = np.zeros(nz)
        a[lifted.sl(blk)] = 1.0
        add(a, thrust_dev_N, f"sum {blk}")
        for i in range(NU):
            a = np.zeros(nz)
            a[lifted.sl(blk).start + i] = 1.0
            add(a, min(up[i], down[i]), f"motor {i} {blk}")
    return np.array(A), np.array(b), names


def region_matrix(lifted: Lifted, A_reg, b_reg, motor_margin, L: float, beta: float = 0.5,
                  state_scale: np.ndarray | None = None) -> np.ndarray:
    """D with P >= D putting {z^T P z <= 1} inside every slab |a . z| <= b, every command's
    F_i z within beta m_i and |s|_W within (1 - beta) min(m) / L (so |u_NN| fits the rest)."""
    nz = lifted.nz
    D = sum(np.outer(a, a) / bb ** 2 for a, bb in zip(A_reg, b_reg))
    D = D + sum(np.outer(Fi, Fi) / (beta * mi) ** 2 for Fi, mi in zip(lifted.F, motor_margin))
    Es = np.zeros((nz, nz))
    Es[:N, :N] = np.diag(norm_weights(state_scale) ** 2)
    return D + (L / ((1 - beta) * np.min(motor_margin))) ** 2 * Es


def max_state_norm(Pinv: np.ndarray, state_scale: np.ndarray | None = None) -> float:
    """max |s|_W over {z^T P z <= 1} (Pinv = P^-1): what |u_NN| <= L |s|_W can reach there, per L."""
    w = norm_weights(state_scale)
    return float(np.sqrt(np.linalg.eigvalsh(w[:, None] * Pinv[:N, :N] * w[None, :]).max()))


def sampled_level(lifted: Lifted, P: np.ndarray, L: float, A_reg, b_reg, names, motor_margin,
                  drift, state_scale: np.ndarray | None = None) -> tuple[float, dict]:
    """Largest c with {z^T P z <= c} inside the region shrunk by what one period can add
    (drift(c) -> (k,) per functional, in its units) and every command within motor_margin
    (closed form: max over the ellipsoid of F_i z plus L times max |s|_W). Bisection on c."""
    Pinv = np.linalg.inv(P)
    reach_a = np.sqrt(np.einsum("ij,jk,ik->i", A_reg, Pinv, A_reg))  # max a.z per sqrt(c)
    rs = max_state_norm(Pinv, state_scale)
    reach_F = np.sqrt(np.einsum("ij,jk,ik->i", lifted.F, Pinv, lifted.F)) + L * rs
    c_mot = float(np.min((motor_margin / reach_F) ** 2)) * (1 - 1e-9)  # strictly inside: no round-off

    def fits(c):
        return np.all(np.sqrt(c) * reach_a + drift(c) <= b_reg)

    hi = min(c_mot, float(np.min((b_reg / reach_a) ** 2)))
    lo = 0.0
    if fits(hi):
        lo = hi
    else:
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    c = lo * (1 - 1e-9)  # strictly inside: a set sized onto a bound fails the checker's re-computation by round-off
    slack = b_reg - (np.sqrt(c) * reach_a + drift(c))
    which = names[int(np.argmin(slack / b_reg))]
    binding = ("motor limits (command)" if c >= c_mot * (1 - 1e-9) else which)
    return c, {"c_motor_command": c_mot, "binding": binding,
               "extent_s": (np.sqrt(c * np.diag(Pinv)[:N])).tolist()}
