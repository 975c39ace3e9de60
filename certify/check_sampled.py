"""Independent check of a schema-2 (sampled-data) certificate (:func:`check_sampled_certificate`).

What it trusts: the model (rossgc_mav.core.model), the lifted linear loop (certify/sampled.py, tested
against the nonlinear model) and the interval enclosure of certify/bounds.py, which it re-runs on the
certificate's region -- the stored sector bounds are never used, only compared. What it re-derives:
the one-period decrease matrix from P and the stored multipliers (proven negative definite by a
30-digit Cholesky with a stated margin), the level set's containment in the region and the motor
limits in closed form, the linear sampled-data counterexample search, and -- sharing nothing with the
LMI -- one control period of the nonlinear model integrated with RK4 from states sampled in the level
set (zero-order hold, the delay line, motor lag, alpha vertices, the worst admissible u_NN in closed
form), with local ascent from the worst samples.
"""
from __future__ import annotations

import json

import mpmath
import numpy as np

from rossgc_mav.artifacts.sampled_certificate import SampledCertificate
from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import N_INPUT, N_STATE, Vehicle

from .check import CheckReport
from .sampled import INTEGRATED, Timing, lift, worst_linear_nn
from .sampled_bounds import centres, jacobian_bounds
from .sampled import norm_weights
from .sampled_lmi import EIG_MARGIN2, build_problem, decrease_matrix, max_state_norm, region_functionals, zeta_scales
from .sampled_pipeline import Region, drift_bound, motor_margin

__all__ = ["check_sampled_certificate"]
# The margin rule (EIG_MARGIN2, certify/sampled_lmi.py, the one the pipeline applies): -H~ - EIG_MARGIN2
# ||H~|| I must have a Cholesky factor in 30-digit arithmetic (H~: H / h in the certificate's z_scale
# units). H~ is formed without O(1) cancellation, so its float rounding (~1e-14 ||H~||) is far inside.

N, NU = N_STATE, N_INPUT


def _timing(cert: SampledCertificate) -> Timing:
    t = cert.timing
    return Timing(float(t["period_s"]), int(t["delay_periods"]), float(t["motor_tau_s"]))


def _cholesky_proof(M: np.ndarray, shift: float) -> bool:
    """True when M - shift I (symmetric) has a Cholesky factor in 30-digit arithmetic."""
    mpmath.mp.dps = 30
    A = mpmath.matrix(M.tolist()) - shift * mpmath.eye(M.shape[0])
    try:
        mpmath.cholesky(A)
    except ValueError:
        return False
    return True


def _period(model: QuadModel, s, T, v, alpha, tau, h, substeps=8):
    """One period of eq. (10) with rotor thrust deviations T lagging the held command v (batched)."""
    def f(S, TT):
        u = model.hover_thrust + TT
        return model.f(S, u, alpha), (v - TT) / tau
    dt = h / substeps
    for _ in range(substeps):
        k1 = f(s, T)
        k2 = f(s + dt / 2 * k1[0], T + dt / 2 * k1[1])
        k3 = f(s + dt / 2 * k2[0], T + dt / 2 * k2[1])
        k4 = f(s + dt * k3[0], T + dt * k3[1])
        s = s + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        T = T + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    return s, T


def _step(model, lif, z, u_nn, alpha):
    """z_{k+1} of the nonlinear loop (batched (n, nz))."""
    t, d = lif.timing, lif.timing.delay_periods
    s, T = z[:, :N], z[:, lif.sl("T")]
    u = z @ lif.F.T + u_nn
    v = z[:, lif.sl(f"q{d}")] if d else u
    s1, T1 = _period(model, s, T, v, alpha, t.motor_tau_s, t.period_s)
    parts = [s1, T1]
    if d:
        parts += [u] + [z[:, lif.sl(f"q{j}")] for j in range(1, d)]
    if lif.n_int:
        parts.append(z[:, lif.sl("iota")] + t.period_s * s[:, list(INTEGRATED)])
    return np.concatenate(parts, axis=1)


def _worst_next(model, lif, P, z, alpha, L, w_s):
    """z_{k+1} under the worst u_NN with |u| <= L |w_s * s| (w_s: the state norm's weights). For d >= 1 u enters only q_1 (the command
    starts acting d periods later), so with w = z_{k+1}(u = 0), V = V(w) + 2 g.u + u^T W u
    (g = (P w)_q1, W = P_q1q1): convex in u, maximal on the sphere |u| = rho at u = (lam I - W)^-1 g
    with lam > lambda_max(W) (bisection on lam). d = 0 is not handled in closed form (refused)."""
    w = _step(model, lif, z, np.zeros((len(z), NU)), alpha)
    if L == 0:
        return w
    q1 = lif.sl("q1")
    rho = L * np.linalg.norm(z[:, :N] * w_s, axis=1)
    W = P[q1, q1]
    g = (w @ P)[:, q1]
    lo = np.full(len(z), np.linalg.eigvalsh(W).max() + 1e-12)
    hi = lo + np.linalg.norm(g, axis=1) / np.maximum(rho, 1e-300) + 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        u = np.linalg.solve(mid[:, None, None] * np.eye(NU) - W, g[:, :, None])[..., 0]
        big = np.linalg.norm(u, axis=1) > rho
        lo, hi = np.where(big, mid, lo), np.where(big, hi, mid)
    u = np.linalg.solve(hi[:, None, None] * np.eye(NU) - W, g[:, :, None])[..., 0]
    n = np.linalg.norm(u, axis=1, keepdims=True)
    u = np.where(n > 0, u * (rho[:, None] / np.maximum(n, 1e-300)), 0.0)
    w[:, q1] += u
    return w


def _sample_level_set(rng, P, c, n):
    nz = P.shape[0]
    x = rng.normal(size=(n, nz))
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    r = rng.random((n, 1)) ** (1 / nz)
    r[: n // 3] = 1.0  # a third on the boundary
    Lc = np.linalg.cholesky(np.linalg.inv(P))
    return np.sqrt(c) * (x * r) @ Lc.T


def check_sampled_certificate(cert: SampledCertificate, n_samples: int = 200_000, seed: int = 0,
                              vehicle: Vehicle | None = None, progress=None) -> CheckReport:
    """Re-verify a schema-2 certificate; ``vehicle`` (the flown file) must match its parameters."""
    rep = CheckReport()
    say = progress or (lambda m: None)
    veh = Vehicle.from_dict(cert.vehicle)
    model = QuadModel.from_vehicle(veh)
    K, Ki, P, c, L = cert.nominal_gain, cert.integral_gain, cert.P, cert.level, cert.lipschitz_bound
    timing = _timing(cert)
    w_s = norm_weights(cert.state_scale)
    if timing.delay_periods == 0:
        raise ValueError("check: a schema-2 certificate with delay_periods = 0 has no closed-form worst u_NN here")
    rng = np.random.default_rng(seed)
    vt = (veh.control_period_s, veh.actuation_delay_periods, veh.motor_time_constant_s)
    rep.add("timing_matches_vehicle", vt == (timing.period_s, timing.delay_periods, timing.motor_tau_s),
            certificate=str((timing.period_s, timing.delay_periods, timing.motor_tau_s)), vehicle=str(vt))
    if veh.alpha_model != "thrust_deviation":
        rep.add("model", False, why="only the thrust_deviation alpha reading keeps the equilibrium")
    if vehicle is not None:
        mine = {k: v for k, v in json.loads(json.dumps(vehicle.to_dict())).items() if k != "source"}
        theirs = {k: v for k, v in cert.vehicle.items() if k != "source"}
        differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        rep.add("vehicle_file_matches", not differ, vehicle=vehicle.source, differing=",".join(differ) or "none")
    reg = Region(**cert.region)
    say("(a) sector bounds re-derived on the region")
    b = jacobian_bounds(model, reg.angle_rad, reg.yaw_rad, reg.rate_rad_s, reg.thrust_dev_N, veh.alpha_lower,
                        veh.alpha_upper)
    ex = cert.extra
    if "sector_lower" in ex:
        lo, hi = np.array(ex["sector_lower"]), np.array(ex["sector_upper"])
        tol = 1e-9 * np.maximum(1.0, np.abs(b.hi))
        rep.add("stored_bounds_cover_rederived", bool(np.all(lo <= b.lo + tol) and np.all(hi >= b.hi - tol)),
                worst_shortfall=float(max(np.max(lo - b.lo), np.max(b.hi - hi))))
    say("(a) one-period decrease matrix, 30-digit Cholesky")
    lif = lift(model, K, Ki, timing, centres(b))
    zs = np.array(ex["z_scale"], float)
    mult = ex["multipliers"]
    try:
        prob = build_problem(lif, b, L, zs, remainder_norm=str(ex.get("remainder", {}).get("norm", "si")),
                             state_scale=cert.state_scale)
        lam = np.array(mult["lambda"], float)
        if lam.shape != (prob.n_e + 1,) or np.any(lam < 0) or float(mult["gamma"]) < 0:
            raise ValueError(f"multipliers: expected {prob.n_e + 1} lambdas >= 0 and gamma >= 0")
        Hs = decrease_matrix(prob, P, lam, float(mult["gamma"]))
        sg = zeta_scales(prob, zs)
        Hs = Hs * np.outer(sg, sg) / timing.period_s
        nrm = float(np.linalg.norm(Hs, 2))
        lmax = float(np.linalg.eigvalsh(Hs).max())
        proof = lmax < 0 and _cholesky_proof(-Hs, EIG_MARGIN2 * nrm)
        rep.add("decrease_negative_definite", bool(proof), max_eig=lmax, relative_margin=-lmax / nrm,
                required=EIG_MARGIN2, proof="mpmath Cholesky (30 digits) of -H~ - margin ||H~|| I")
    except (ValueError, KeyError) as e:
        rep.add("decrease_negative_definite", False, error=str(e))
    say("(b) level set in the region, motor limits (closed form)")
    A_reg, b_reg, names = region_functionals(lif, reg.angle_rad, reg.yaw_rad, reg.rate_rad_s, reg.thrust_dev_N,
                                             model)
    Pinv = np.linalg.inv(P)
    reach = (np.sqrt(c * np.einsum("ij,jk,ik->i", A_reg, Pinv, A_reg))
             + drift_bound(model, lif, P, reg, L, cert.state_scale)(c))
    worst = int(np.argmax(reach / b_reg))
    rep.add("level_set_in_region", bool(np.all(reach <= b_reg)), worst=names[worst],
            worst_over_bound=float(reach[worst] / b_reg[worst]))
    rs = np.sqrt(c) * max_state_norm(Pinv, cert.state_scale)  # largest |s|_W in the set
    cmd = np.sqrt(c * np.einsum("ij,jk,ik->i", lif.F, Pinv, lif.F)) + L * rs
    mm = motor_margin(model)
    rep.add("commands_within_motor_limits", bool(np.all(cmd <= mm)), worst_command_deviation_N=float(cmd.max()),
            margin_N=float(mm.min()), motor=int(np.argmax(cmd / mm)))
    say("(c) linear sampled-data counterexample search")
    rho, G = worst_linear_nn(model, K, Ki, timing, L, seed=seed, state_scale=cert.state_scale)
    rep.add("no_sampled_linear_counterexample", rho < 1.0, spectral_radius=rho,
            norm_G=float(np.linalg.norm(G / w_s, 2)))
    if rho >= 1.0:
        rep.counterexample = G
    say("(d) one period of the nonlinear model from the level set")
    alo, ahi = np.array(veh.alpha_lower), np.array(veh.alpha_upper)
    Z = _sample_level_set(rng, P, c, n_samples)
    V0 = np.einsum("ni,ij,nj->n", Z, P, Z)
    worst_rel = -np.inf
    A_all = []
    for chunk in np.array_split(np.arange(n_samples), max(1, n_samples // 20_000)):
        z = Z[chunk]
        a = np.where(rng.random((len(z), 4)) < 0.5, alo, ahi)
        z1 = _worst_next(model, lif, P, z, a, L, w_s)
        rel = (np.einsum("ni,ij,nj->n", z1, P, z1) - V0[chunk]) / V0[chunk]
        worst_rel = max(worst_rel, float(rel.max()))
        A_all.append((rel, z, a))
    rels = np.concatenate([r for r, _, _ in A_all])
    zz = np.concatenate([z for _, z, _ in A_all])
    aa = np.concatenate([a for _, _, a in A_all])
    idx = np.argsort(rels)[-16:]  # local ascent from the worst samples
    z, a, best = zz[idx].copy(), aa[idx].copy(), rels[idx].copy()
    step = 0.05 * np.sqrt(c / np.diag(P))
    for _ in range(60):
        z2 = z + rng.normal(size=z.shape) * step
        scale = np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", z2, P, z2) / c, 1.0))
        z2 /= scale[:, None]
        v2 = np.einsum("ni,ij,nj->n", z2, P, z2)
        z1 = _worst_next(model, lif, P, z2, a, L, w_s)
        r2 = (np.einsum("ni,ij,nj->n", z1, P, z1) - v2) / v2
        better = r2 > best
        z[better], best[better] = z2[better], r2[better]
        step *= 0.97
    worst_rel = max(worst_rel, float(best.max()))
    rep.add("nonlinear_period_decreases", worst_rel < 0, samples=int(n_samples), ascent_starts=16,
            max_relative_change_of_V=worst_rel)
    return rep
