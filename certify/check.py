"""Independent check of a certificate (:func:`check_certificate`). Shares no code with the LMI
path (bounds.py, lmi.py, search.py, variants.py); it uses only the model
(rossgc_mav.core.model), the lifted linear loop of certify/sampled.py (for the sampled-data note)
and the certificate's numbers.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rossgc_mav.artifacts.certificate import Certificate
from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import N_INPUT, N_STATE, Vehicle

from .sampled import spectral_radius, timing_of, worst_linear_nn

__all__ = ["CheckReport", "check_certificate", "eq9_matrix", "linear_counterexample"]

N, NU = N_STATE, N_INPUT
# eq. (9) must hold with max eig < -EIG_MARGIN ||H||: symmetric eigenvalue error is about
# dim * 2.2e-16 * ||H|| (< 3e-14 ||H|| here), so this leaves a factor of > 30 for rounding.
EIG_MARGIN = 1e-12


@dataclass
class CheckReport:
    passed: bool = True
    items: dict = field(default_factory=dict)  # name -> {"passed": bool, ...numbers}
    counterexample: np.ndarray | None = None
    # what the certificate does not claim but the loop meets when it flies (reported, not judged)
    notes: dict = field(default_factory=dict)
    sampled_counterexample: np.ndarray | None = None

    def add(self, name: str, passed: bool, **info):
        self.items[name] = {"passed": bool(passed), **info}
        self.passed = self.passed and bool(passed)

    def note(self, name: str, **info):
        self.notes[name] = info

    def summary(self) -> str:
        lines = []
        for k, v in self.items.items():
            extra = ", ".join(f"{a}={_fmt(b)}" for a, b in v.items() if a != "passed")
            lines.append(f"  [{'PASS' if v['passed'] else 'FAIL'}] {k}: {extra}")
        for k, v in self.notes.items():
            extra = ", ".join(f"{a}={_fmt(b)}" for a, b in v.items())
            lines.append(f"  [INFO] {k}: {extra}")
        return "\n".join(lines)


def _fmt(x):
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def _model(cert: Certificate) -> QuadModel:
    return QuadModel.from_vehicle(Vehicle.from_dict({k: v for k, v in cert.vehicle.items()}))


def _channel_defs(model: QuadModel, K: np.ndarray) -> dict:
    """kind -> (row, c): the structured scalar channels, re-derived from eq. (10) here."""
    m, I = model.vehicle.mass_kg, model.vehicle.inertia
    d = {f"alpha{k + 1}": (8 + k, np.concatenate([K[k], model.M[k]]) / [m, *I][k]) for k in range(4)}
    ell = np.concatenate([K[0], model.M[0]]) / m
    d.update({"tilt_x": (6, ell), "tilt_y": (7, ell), "tilt_z": (8, ell)})
    return d


def _channel_sigma(model: QuadModel, kind: str, s: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """sigma of a channel at states s (n, 12), from the model: thrust direction = f at unit thrust."""
    if kind.startswith("alpha"):
        return alpha[:, int(kind[-1]) - 1]
    s0 = s.copy()
    s0[:, 6:9] = 0.0
    w = np.zeros((len(s), 4))
    w[:, 0] = model.vehicle.mass_kg  # T / m = 1
    acc = model.f_wrench(s0, w)[:, 6:9] + [0.0, 0.0, model.vehicle.gravity_m_s2]  # = R e_z
    col = {"tilt_x": acc[:, 0], "tilt_y": acc[:, 1], "tilt_z": acc[:, 2] - 1.0}[kind]
    return (1.0 + alpha[:, 0]) * col


def _channels(cert: Certificate, model: QuadModel):
    """Stored channels, each checked against the re-derived (row, c)."""
    defs = _channel_defs(model, cert.nominal_gain)
    out = []
    for ch in cert.extra.get("channels", []):
        row, c = defs[ch["kind"]]
        if row != ch["row"] or not np.allclose(c, ch["c"], rtol=1e-9, atol=1e-12):
            raise ValueError(f"channel {ch['kind']}: stored row/c differ from eq. (10)")
        out.append((ch["kind"], row, c, float(ch["lo"]), float(ch["hi"])))
    return out


# --- (a) eq. (9) -----------------------------------------------------------------------------
def eq9_matrix(cert: Certificate, model: QuadModel) -> np.ndarray:
    """The paper's eq. (9) quadratic form on z = [s; w; xi; omega], uncentred xi_ij = delta_ij v_j."""
    ex = cert.extra
    K = cert.nominal_gain
    lo, hi = np.array(ex["sector_lower"]), np.array(ex["sector_upper"])
    nn_qc, variant = ex["nn_qc"], cert.qc_variant
    mult = ex["multipliers"]
    lifted = [tuple(x) for x in mult["lifted"]]
    lam = np.array(mult["lambda"], float)
    c = (lo + hi) / 2
    cbar = np.maximum(np.abs(lo), np.abs(hi)) if variant == "paper" else (hi - lo) / 2
    A_K, _ = model.closed_loop_linear(K)
    nw = NU * N if nn_qc == "per-entry" else NU
    chans = _channels(cert, model)
    mu = np.array(mult.get("mu", []), float)
    A_K = A_K.copy()
    B_c = np.zeros((N, NU))
    for kind, row, ck, slo, shi in chans:  # channel with zero width: a known constant term
        if shi - slo <= 1e-12:
            A_K[row] += 0.5 * (slo + shi) * ck[:N]
            B_c[row] += 0.5 * (slo + shi) * ck[N:]
    chans = [ch for ch in chans if ch[4] - ch[3] > 1e-12]
    dim = N + nw + len(lifted) + len(chans)
    # v = Vz (v = [s; u])
    V = np.zeros((N + NU, dim))
    V[:N, :N] = np.eye(N)
    if nn_qc == "per-entry":
        for k in range(NU):
            V[N + k, N + k * N:N + (k + 1) * N] = 1
    else:
        V[N:, N:N + NU] = np.eye(NU)
    # s_dot = A_K s + (exact entries) v + sum xi (+ omega)
    lifted_set = set(lifted)
    G = np.zeros((N, dim))
    G[:, :N] = A_K
    G += B_c @ V[N:]
    for i in range(N):
        for j in range(N + NU):
            if (i, j) not in lifted_set and hi[i, j] == lo[i, j] and lo[i, j] != 0.0:
                G[i] += lo[i, j] * V[j]
            elif (i, j) not in lifted_set and hi[i, j] != lo[i, j]:
                raise ValueError(f"sector entry ({i},{j}) is uncertain but has no multiplier")
    off = N + nw
    for idx, (i, j) in enumerate(lifted):
        G[i, off + idx] = 1.0
    off2 = off + len(lifted)
    for idx, (_, row, _, _, _) in enumerate(chans):
        G[row, off2 + idx] = 1.0
    H = np.zeros((dim, dim))
    Ps = np.zeros((N, dim))
    Ps[:, :N] = cert.P
    H += Ps.T @ G + G.T @ Ps
    # QC_ij: lambda [(cbar^2 - c^2) v_j^2 + 2 c xi v_j - xi^2] >= 0  (the M_s, N_s, M_xi blocks)
    for idx, (i, j) in enumerate(lifted):
        vj = V[j]
        e = np.zeros(dim)
        e[off + idx] = 1
        H += lam[idx] * ((cbar[i, j] ** 2 - c[i, j] ** 2) * np.outer(vj, vj)
                         + c[i, j] * (np.outer(e, vj) + np.outer(vj, e)) - np.outer(e, e))
    for idx, (_, row, ck, slo, shi) in enumerate(chans):
        ac, ar = (slo + shi) / 2, (shi - slo) / 2
        cz = ck @ V
        e = np.zeros(dim)
        e[off2 + idx] = 1
        H += mu[idx] * ((ar ** 2 - ac ** 2) * np.outer(cz, cz) + ac * (np.outer(e, cz) + np.outer(cz, e))
                        - np.outer(e, e))
    L = cert.lipschitz_bound
    gam = np.array(mult["gamma"], float)
    if nn_qc == "l2":
        H[:N, :N] += gam.item() * L ** 2 * np.eye(N)
        H[N:N + NU, N:N + NU] -= gam.item() * np.eye(NU)
    else:
        gam = gam.reshape(NU, N)
        H[:N, :N] += L ** 2 * np.diag(gam.sum(axis=0))
        H[N:N + NU * N, N:N + NU * N] -= np.diag(gam.reshape(-1))
    return 0.5 * (H + H.T)


def _zeta_fd_secant(model, K, s, u, alpha, secant: bool, chans):
    """(n, 12, 16) finite-difference Jacobian of zeta minus its channel terms (at the point, or
    averaged along the ray: the secant matrix)."""
    A_K, _ = model.closed_loop_linear(K)

    def zeta(ss, uu):
        z = model.closed_loop(ss, K, uu, alpha) - ss @ A_K.T
        v = np.concatenate([ss, uu], axis=1)
        for kind, row, ck, _, _ in chans:
            z[:, row] -= _channel_sigma(model, kind, ss, alpha) * (v @ ck)
        return z

    nodes, weights = ((0.5 * (np.polynomial.legendre.leggauss(8)[0] + 1), 0.5 * np.polynomial.legendre.leggauss(8)[1])
                      if secant else (np.array([1.0]), np.array([1.0])))
    out = np.zeros((s.shape[0], N, N + NU))
    for t, w in zip(nodes, weights):
        st, ut = t * s, t * u
        for j in range(N + NU):
            h = 1e-6
            ds = np.zeros(N + NU)
            ds[j] = h
            fp = zeta(st + ds[:N], ut + ds[N:])
            fm = zeta(st - ds[:N], ut - ds[N:])
            out[:, :, j] += w * (fp - fm) / (2 * h)
    return out


def _sample_box_u_alpha(rng, lo, hi, L, alo, ahi, n):
    s = rng.uniform(lo, hi, (n, N))
    corner = rng.random(n) < 0.25
    s[corner] = np.where(rng.random((corner.sum(), N)) < 0.5, lo, hi)
    d = rng.normal(size=(n, NU))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u = d * rng.random((n, 1)) ** 0.25 * L * np.linalg.norm(s, axis=1, keepdims=True)
    a = rng.uniform(alo, ahi, (n, 4))
    vert = rng.random(n) < 0.5
    a[vert] = np.where(rng.random((vert.sum(), 4)) < 0.5, alo, ahi)
    return s, u, a


# --- (b) linear counterexamples -------------------------------------------------------------
def _linear_loop(model, K, alpha):
    """A(alpha), B(alpha) of the loop at the origin by finite differences of the nonlinear f."""
    A = np.zeros((N, N))
    B = np.zeros((N, NU))
    h = 1e-6
    for j in range(N):
        e = np.zeros(N)
        e[j] = h
        A[:, j] = (model.closed_loop(e, K, None, alpha) - model.closed_loop(-e, K, None, alpha)) / (2 * h)
    for k in range(NU):
        e = np.zeros(NU)
        e[k] = h
        B[:, k] = (model.closed_loop(np.zeros(N), K, e, alpha) - model.closed_loop(np.zeros(N), K, -e, alpha)) / (2 * h)
    return A, B


def linear_counterexample(model, K, L, alpha_lo, alpha_hi, restarts=24, iters=150, seed=0):
    """Projected gradient ascent of max Re eig(A + B G) over ||G||_2 = L and alpha vertices.
    Returns (best value, G, alpha)."""
    rng = np.random.default_rng(seed)
    verts = [np.where(np.array(b) == 1, alpha_hi, alpha_lo) for b in np.ndindex(2, 2, 2, 2)]
    loops = [(_linear_loop(model, K, a), a) for a in [np.zeros(4)] + verts]
    best = (-np.inf, None, None)
    for r in range(restarts):
        (A, B), a = loops[r % len(loops)]
        G = rng.normal(size=(NU, N))
        if r % 3 == 0:  # start from the direction that cancels the nominal feedback
            G = -np.linalg.pinv(B) @ (A - np.diag(np.diag(A)))
        G *= L / max(np.linalg.norm(G, 2), 1e-12)
        step = 0.1 * L
        for _ in range(iters):
            ev, W, Vr = _eig_lr(A + B @ G)
            i = np.argmax(ev.real)
            grad = np.real(B.T @ np.conj(W[:, i])[:, None] @ Vr[:, i][None, :] / (np.conj(W[:, i]) @ Vr[:, i]))
            # d Re(lambda)/dG = Re(B^T w^* v^T / (w^H v)) for A x = lambda x, w^H A = lambda w^H
            G = G + step * grad / max(np.linalg.norm(grad), 1e-12)
            G *= L / max(np.linalg.norm(G, 2), 1e-12)
            step *= 0.98
        val = np.linalg.eigvals(A + B @ G).real.max()
        if val > best[0]:
            best = (float(val), G.copy(), a)
    return best


def _eig_lr(M):
    ev, Vr = np.linalg.eig(M)
    W = np.linalg.inv(Vr).conj().T  # columns: left eigenvectors with W^H Vr = I
    return ev, W, Vr


# --- (c) sampling -----------------------------------------------------------------------------
def _sample_ellipsoid(rng, P, c, n):
    x = rng.normal(size=(n, N))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    r = rng.random((n, 1)) ** (1 / N)
    r[: n // 5] = 1.0  # a fifth on the boundary, where V_dot is tightest relative to V
    Lc = np.linalg.cholesky(np.linalg.inv(P))
    return np.sqrt(c) * (x * r) @ Lc.T


def _vdot_worst(model, K, P, s, alpha, L):
    f0 = model.closed_loop(s, K, None, alpha)
    B = np.stack([model.closed_loop(s, K, np.eye(NU)[k][None, :].repeat(len(s), 0), alpha) - f0 for k in range(NU)],
                 axis=-1)  # f is affine in u: exact columns
    Ps = s @ P
    g = np.einsum("ni,nik->nk", Ps, B)
    return 2 * np.einsum("ni,ni->n", Ps, f0) + 2 * L * np.linalg.norm(s, axis=1) * np.linalg.norm(g, axis=1), g


def check_certificate(cert: Certificate, n_samples: int = 100_000, n_bound_samples: int = 4000,
                      seed: int = 0, progress=None) -> CheckReport:
    """Re-verify a certificate from its numbers and the model alone.

    Parameters
    ----------
    cert : Certificate
        P (12, 12), level c, box_lower/box_upper (12,) [m, rad, m/s, rad/s], lipschitz_bound L
        [N per unit of ||s||_2], alpha_lower/alpha_upper (4,) [-], and in ``extra`` the (12, 16)
        sector bounds, channels and multipliers of the LMI solve.
    n_samples : int
        States sampled in the level set for (c); each is tried with random and vertex alpha.
    n_bound_samples : int
        (s, u_NN, alpha) points sampled in the box to re-test the stored sector bounds.
    seed : int
        Seed of every random draw, so a verdict is reproducible.
    progress : callable(str), optional
        Called with the name of each stage.

    Returns
    -------
    CheckReport
        ``passed`` and one item per test (``eq9_negative_definite``, ``sector_bounds_hold``,
        ``no_linear_counterexample``, ``level_set_inside_box``, ``vdot_negative_in_level_set``,
        ``motors_within_limits``, plus failures such as ``bounds_method_sound``), each with its
        numbers; ``counterexample`` holds a refuting G (4, 12) if one was found.

    Notes
    -----
    (a) eq. (9) re-assembled in the paper's own (uncentred) form from P, the stored multipliers
    and sector bounds, max eigenvalue < -1e-12 ||H||; the stored bounds re-tested against
    finite-difference Jacobians (secants) of the model f. (b) Projected gradient ascent over
    linear maps u_NN = G s, ||G||_2 <= L, at alpha = 0 and the alpha vertices, of
    max Re eig(A(alpha) + B(alpha) G): any value >= 0 refutes the certificate. (c) V_dot < 0 on
    ``n_samples`` states of the level set (random and vertex alpha) with the nonlinear f, for
    the worst u_NN with ||u_NN|| <= L ||s|| (closed form: f is affine in u) and for random
    L-Lipschitz maps (linear and ReLU); the level set inside the box and every motor inside its
    limits there, in closed form (worst over the ellipsoid and every admissible u_NN). (d) Not
    judged, reported in ``notes``: the spectral radius of the loop as it runs (zero-order hold at
    the vehicle's control period, its actuation delay and motor lag; :mod:`certify.sampled`) with
    no NN and with the worst linear u_NN found at ||G||_2 = L; a schema-1 certificate does not
    cover this loop, so a radius >= 1 refutes flying it there, not the certificate.
    """
    rep = CheckReport()
    model = _model(cert)
    K, P, c, L = cert.nominal_gain, cert.P, cert.level, cert.lipschitz_bound
    alo, ahi = cert.alpha_lower, cert.alpha_upper
    rng = np.random.default_rng(seed)
    say = progress or (lambda m: None)
    ex = cert.extra
    if cert.vehicle.get("alpha_model") != "thrust_deviation":
        rep.add("model", False, why="only the thrust_deviation alpha model keeps the equilibrium (Theorem 1)")
    # (a) eq. 9
    say("(a) eq. (9) re-assembled")
    ev_P = np.linalg.eigvalsh(P).min()
    try:
        chans = _channels(cert, model)
        H = eq9_matrix(cert, model)
    except (ValueError, KeyError) as e:  # inconsistent with the model: nothing below can hold
        rep.add("eq9_negative_definite", False, error=str(e))
        H, chans = None, None
    if H is not None:
        lmax = float(np.linalg.eigvalsh(H).max())
        margin = -lmax / max(1.0, np.linalg.norm(H, 2))
        rep.add("eq9_negative_definite", ev_P > 0 and lmax < 0 and margin > EIG_MARGIN, max_eig=lmax,
                relative_margin=float(margin), min_eig_P=float(ev_P))
    # stored sector bounds vs finite-difference Jacobians of f
    say("(a) sector bounds vs finite differences")
    lo, hi = np.array(ex["sector_lower"]), np.array(ex["sector_upper"])
    s, u, a = _sample_box_u_alpha(rng, cert.box_lower, cert.box_upper, L, alo, ahi, n_bound_samples)
    chans = chans if chans is not None else []
    D = _zeta_fd_secant(model, K, s, u, a, bool(ex.get("secant", False)), chans)
    for kind, row, ck, slo, shi in chans:
        sig = _channel_sigma(model, kind, s, a)
        if sig.min() < slo - 1e-9 or sig.max() > shi + 1e-9:
            rep.add(f"channel_{kind}_range", False, sampled_min=float(sig.min()), sampled_max=float(sig.max()),
                    stored_lo=slo, stored_hi=shi)
    tol = 1e-5 * np.maximum(1.0, np.abs(D))
    out = (D < lo - tol) | (D > hi + tol)
    worst = float(np.max(np.maximum(lo - D, D - hi))) if out.any() else 0.0
    rep.add("sector_bounds_hold", not out.any(), samples=int(n_bound_samples), violations=int(out.sum()),
            worst_excess=worst, bounds_method=cert.bounds_method)
    if cert.bounds_method != "sound":
        rep.add("bounds_method_sound", False, why="sampled sector bounds are unsound by construction")
    # (b) linear counterexamples
    say("(b) linear counterexample search")
    val, G, aG = linear_counterexample(model, K, L, alo, ahi, seed=seed)
    rep.add("no_linear_counterexample", val < 0, max_real_eig=val, norm_G=float(np.linalg.norm(G, 2)))
    if val >= 0:
        rep.counterexample = G
    # (c) level set: inside box, motors inside limits, V_dot < 0 by sampling
    say("(c) level set sampling")
    Pinv = np.linalg.inv(P)
    half = np.minimum(-cert.box_lower, cert.box_upper)
    extent = np.sqrt(c * np.diag(Pinv))
    rep.add("level_set_inside_box", bool(np.all(extent <= half * (1 + 1e-12))),
            max_extent_over_half_width=float(np.max(extent / half)))
    S = _sample_ellipsoid(rng, P, c, n_samples)
    A_rand = rng.uniform(alo, ahi, (n_samples, 4))
    A_vert = np.where(rng.random((n_samples, 4)) < 0.5, alo, ahi)
    worst_rel = -np.inf
    for A_ in (A_rand, A_vert):
        vd, g = _vdot_worst(model, K, P, S, A_, L)
        V = np.einsum("ni,ij,nj->n", S, P, S)
        worst_rel = max(worst_rel, float(np.max(vd / V)))
    rand_rel = -np.inf
    for trial in range(8):  # random L-Lipschitz maps: linear, and one-hidden-layer ReLU
        if trial % 2 == 0:
            Gr = rng.normal(size=(NU, N))
            Gr *= L / np.linalg.norm(Gr, 2)
            U = S @ Gr.T
        else:
            W1, W2 = rng.normal(size=(32, N)), rng.normal(size=(NU, 32))
            b1 = rng.normal(size=32)
            scale = L / (np.linalg.norm(W1, 2) * np.linalg.norm(W2, 2))
            U = (np.maximum(S @ W1.T + b1, 0) - np.maximum(b1, 0)) @ W2.T * scale
        vd = 2 * np.einsum("ni,ij,nj->n", S, P, model.closed_loop(S, K, U, A_rand))
        rand_rel = max(rand_rel, float(np.max(vd / np.einsum("ni,ij,nj->n", S, P, S))))
    rep.add("vdot_negative_in_level_set", worst_rel < 0 and rand_rel < 0, samples=int(2 * n_samples),
            max_vdot_over_v_worst_u=worst_rel, max_vdot_over_v_random_maps=rand_rel)
    # motor limits in closed form: over {s^T P s <= c}, max a_i . s = sqrt(c a_i^T P^-1 a_i) and
    # max |s| = sqrt(c / lambda_min(P)), so |u_NN| <= L |s| adds at most L sqrt(c / lambda_min(P))
    v = model.vehicle
    Acl = model.M_inv @ K
    reach = np.sqrt(c * np.einsum("ij,jk,ik->i", Acl, Pinv, Acl)) + L * np.sqrt(c / ev_P)
    worst_hi = model.hover_thrust + reach
    worst_lo = model.hover_thrust - reach
    rep.add("motors_within_limits", bool(worst_hi.max() <= v.max_thrust_N and worst_lo.min() >= v.min_thrust_N),
            method="closed form over the ellipsoid and every |u_NN| <= L |s|",
            max_thrust_N=float(worst_hi.max()), min_thrust_N=float(worst_lo.min()),
            motor=int(np.argmax(np.maximum(worst_hi - v.max_thrust_N, v.min_thrust_N - worst_lo))))
    # beyond the claim: the loop as it runs (sampled, delayed, lagged), linear at hover
    say("(d) sampled-data linear check (the vehicle's timing; not covered by a schema-1 certificate)")
    try:
        timing = timing_of(model.vehicle)
    except ValueError as e:
        rep.note("sampled_data_linear", covered=False, error=str(e))
    else:
        rho0 = spectral_radius(model, K, None, timing)
        rho_nn, G_nn = worst_linear_nn(model, K, None, timing, L, seed=seed)
        rep.note("sampled_data_linear", covered=False, period_s=timing.period_s,
                 delay_periods=timing.delay_periods, motor_tau_s=timing.motor_tau_s,
                 spectral_radius_nominal=rho0, spectral_radius_worst_linear_nn=rho_nn,
                 stable=bool(rho_nn < 1.0))
        if rho_nn >= 1.0:
            rep.sampled_counterexample = G_nn
    return rep
