"""bounds -> LMI -> search -> level set -> certificate -> independent check, as one function."""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass

import numpy as np

from rossgc_mav.artifacts.certificate import Certificate
from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import Vehicle

from .check import CheckReport, check_certificate
from .lmi import solve_lmi_shaped
from .search import SearchConfig, SearchResult, feasibility, level_set, search

__all__ = ["CertifyOutcome", "certify", "certificate_from_search"]


def _assumptions(cfg: SearchConfig) -> str:
    return (
        "Model: paper eq. (10) with the standard ZYX kinematics (theta_dot = cos(phi) q - sin(phi) r; the paper "
        "prints -sin(theta) r), u = hover + M^-1 K s + u_NN, no motor saturation (the level set is chosen so that "
        "no motor saturates in it). Parameter variation acts on the commanded wrench deviation from hover "
        "(w_eff = w_hover + (1 + alpha) (w - w_hover)), so the hover equilibrium is invariant as Theorem 1 "
        "assumes; alpha(t) may vary arbitrarily in time within [alpha_lower, alpha_upper]. As eq. (10) is written "
        "(alpha scaling m g too) the equilibrium moves (z offset alpha_1 m g / |K_z|) and nothing here covers it. "
        f"NN class: pi_NN(0) = 0 and l2-Lipschitz with constant L on the box (QC '{cfg.nn_qc}'). "
        f"Sector bounds: {cfg.bounds_method} ({'sound interval arithmetic' if cfg.bounds_method == 'sound' else 'UNSOUND sampling'}) "
        f"of the {'secant matrix int_0^1 J_zeta(t v) dt' if cfg.secant else 'Jacobian J_zeta'} over the box, "
        "U_{L,S} and the alpha box. States are deviations from a constant reference (hover), paper frame NWU/FLU."
    )


def certificate_from_search(vehicle: Vehicle, K: np.ndarray, res: SearchResult, cfg: SearchConfig,
                            level: float, level_info: dict) -> Certificate:
    r = res.result
    h = np.repeat(res.half_widths, 3)
    mult = {"lifted": r.problem.lifted.tolist(), "lambda": r.lam.tolist(), "mu": r.mu.tolist(),
            "gamma": np.asarray(r.gamma).reshape(-1).tolist()}
    extra = {
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "nn_qc": cfg.nn_qc,
        "secant": cfg.secant,
        "sector_lower": res.bounds.lo.tolist(),
        "sector_upper": res.bounds.hi.tolist(),
        "multipliers": mult,
        "channels": [{"kind": ch.kind, "row": ch.row, "c": ch.c.tolist(), "lo": ch.lo, "hi": ch.hi}
                     for ch in res.bounds.channels],
        "lmi_t": r.t,
        "lmi_max_eig": r.max_eig,
        "level_info": level_info,
        "S_half_width_groups": res.half_widths.tolist(),
        "S0_half_width_groups": list(vehicle.S0_half_width),
        "nominal_gain_source": vehicle.nominal_gain_source,
        "search_history": [{"L": L, "S": S.tolist(), "feasible": bool(f), "t": float(t), "solve_s": float(dt)}
                           for L, S, f, t, dt in res.history],
    }
    return Certificate(
        vehicle=vehicle.to_dict(), nominal_gain=np.asarray(K, float), alpha_lower=np.array(vehicle.alpha_lower),
        alpha_upper=np.array(vehicle.alpha_upper), box_lower=-h, box_upper=h, lipschitz_bound=res.L, P=r.P,
        level=level, qc_variant=cfg.qc_variant, bounds_method=cfg.bounds_method, solver="cvxpy+CLARABEL",
        lmi_margin=r.margin, assumptions=_assumptions(cfg), verified=False, extra=extra)


# what the shaped solve maximises: extent of the level set, position and velocity first
SHAPE_WEIGHTS = np.r_[[10.0] * 3, [1.0] * 3, [10.0] * 3, [1.0] * 3]


def shape_level_set(model: QuadModel, K: np.ndarray, res: SearchResult, level: float):
    """Re-solve the final LMI choosing P for a large invariant set (box and motor limits); return
    (result, level, info) when that gives a wider set in position and velocity, else None."""
    h = np.repeat(res.half_widths, 3)
    v = model.vehicle
    margin = np.minimum(v.max_thrust_N - model.hover_thrust, model.hover_thrust - v.min_thrust_N)

    def extent(P, c):
        return np.sqrt(c * np.diag(np.linalg.inv(P)))[[0, 1, 2, 6, 7, 8]].min()

    best = None
    for beta in (0.5, 0.3, 0.7):
        r = solve_lmi_shaped(res.result.problem, h, model.M_inv @ K, margin, beta=beta, eps=1e-2,
                             weights=SHAPE_WEIGHTS)
        if not r.feasible:
            continue
        c, info = level_set(model, K, r.P, h, res.L)
        if best is None or extent(r.P, c) > extent(best[0].P, best[1]):
            best = (r, c, {**info, "shaped": True, "beta": beta})
    if best is None or extent(best[0].P, best[1]) <= extent(res.result.P, level):
        return None
    return best


@dataclass
class CertifyOutcome:
    search: SearchResult
    certificate: Certificate | None
    check: CheckReport | None


def certify(vehicle: Vehicle, K: np.ndarray, cfg: SearchConfig, L0: float | None = None, S0=None,
            n_check_samples: int = 100_000, progress=None) -> CertifyOutcome:
    model = QuadModel.from_vehicle(vehicle)
    res = search(model, K, vehicle.L0 if L0 is None else L0, vehicle.S0_half_width if S0 is None else S0,
                 vehicle.alpha_lower, vehicle.alpha_upper, cfg, progress)
    if not res.feasible:
        return CertifyOutcome(res, None, None)
    level, info = level_set(model, K, res.result.P, np.repeat(res.half_widths, 3), res.L)
    plain = (res.result, level, info)
    shaped = shape_level_set(model, K, res, level)
    tries = [shaped, plain] if shaped is not None else [plain]
    failed = ""
    for k, (result, level, info) in enumerate(tries):
        res.result = result
        if k:  # the shaped set failed the check: keep the search's own result, and say so
            info = {**info, "shaped_rejected": f"the re-shaped level set failed the check ({failed})"}
        cert = certificate_from_search(vehicle, K, res, cfg, level, info)
        rep = check_certificate(cert, n_samples=n_check_samples, progress=progress)
        if rep.passed:
            break
        failed = ", ".join(n for n, it in rep.items.items() if not it["passed"])
    for back_off in (0.97, 0.93, 0.88):  # at the search's edge the LMI margin can be too thin for the check
        if rep.passed or failed != "eq9_negative_definite":
            break
        L = res.L * back_off
        r, b = feasibility(model, K, L, res.half_widths, vehicle.alpha_lower, vehicle.alpha_upper, cfg)
        if not r.feasible:
            continue
        level, info = level_set(model, K, r.P, np.repeat(res.half_widths, 3), L)
        res.L, res.result, res.bounds = L, r, b
        info = {**info, "backed_off": f"L lowered to {back_off:g} of the search's: its eq. (9) margin failed the check"}
        cert = certificate_from_search(vehicle, K, res, cfg, level, info)
        rep = check_certificate(cert, n_samples=n_check_samples, progress=progress)
        failed = ", ".join(n for n, it in rep.items.items() if not it["passed"])
    # only the independent check may set verified (and never for sampled bounds)
    cert = Certificate(**{**cert.__dict__, "verified": rep.passed,
                          "extra": {**cert.extra, "check": rep.items, "check_notes": rep.notes}})
    return CertifyOutcome(res, cert, rep)
