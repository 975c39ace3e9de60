"""The iterative (L, S) search (Algorithm 1 of the original ROSS-GC, per state group as the paper
§IV-B runs it) and the invariant level set inside S.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rossgc_mav.core.model import QuadModel

from .bounds import SectorBounds, sampled_bounds, sound_bounds
from .lmi import LmiResult, assemble, solve_lmi
from .variants import get_sector_qc

__all__ = ["SearchConfig", "SearchResult", "feasibility", "level_set", "search"]


@dataclass(frozen=True)
class SearchConfig:
    qc_variant: str = "structured"  # a key of certify.variants.QC_VARIANTS
    nn_qc: str = "l2"  # a key of certify.variants.NN_QCS
    bounds_method: str = "sound"  # sound | sampled
    secant: bool = True  # bound the secant matrix (False: the Jacobian, as the paper)
    splits: int = 4  # interval subdivisions per variable (sound bounds)
    step0: float = 0.5
    min_step: float = 0.03
    max_solves: int = 60
    min_L: float = 1e-4
    min_scale: float = 1e-3  # smallest S / S0 per group tried when shrinking
    grow_L: bool = True  # False: keep L = L0 and grow only the box (a larger invariant set)


@dataclass
class SearchResult:
    L: float
    half_widths: np.ndarray  # (4,) per group: position m, angle rad, velocity m/s, rate rad/s
    result: LmiResult | None  # the last feasible solve
    bounds: SectorBounds | None
    history: list = field(default_factory=list)  # (L, half_widths, feasible, t, solve_s)

    @property
    def feasible(self) -> bool:
        return self.result is not None


def compute_bounds(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, cfg: SearchConfig) -> SectorBounds:
    structured = get_sector_qc(cfg.qc_variant).structured
    if cfg.bounds_method == "sound":
        return sound_bounds(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, structured=structured,
                            splits=cfg.splits, secant=cfg.secant)
    if cfg.bounds_method == "sampled":
        return sampled_bounds(model, K, box_lo, box_hi, L, alpha_lo, alpha_hi, structured=structured, n=20_000,
                              refine_iters=10, secant=cfg.secant)
    raise ValueError(f"bounds_method must be 'sound' or 'sampled', found {cfg.bounds_method!r}")


def feasibility(model: QuadModel, K, L, half_widths, alpha_lo, alpha_hi, cfg: SearchConfig):
    h = np.repeat(np.asarray(half_widths, float), 3)
    b = compute_bounds(model, K, -h, h, L, alpha_lo, alpha_hi, cfg)
    res = solve_lmi(assemble(model, K, b, L, alpha_lo, alpha_hi, cfg.qc_variant, cfg.nn_qc))
    return res, b


def search(model: QuadModel, K: np.ndarray, L0: float, S0_groups, alpha_lo, alpha_hi,
           cfg: SearchConfig = SearchConfig(), progress: Callable[[str], None] | None = None) -> SearchResult:
    """Grow (L, S) from (L0, S0) while the LMI of eq. (9) stays feasible.

    Parameters
    ----------
    model : QuadModel
        Plant of eq. (10).
    K : (4, 12) array
        Nominal gain, wrench deviation [N, N m] per state deviation.
    L0 : float
        Starting Lipschitz bound of u_NN [N per unit of ||s||_2].
    S0_groups : (4,) array_like
        Starting box half-widths per state group: position [m], angle [rad], velocity [m/s],
        rate [rad/s].
    alpha_lo, alpha_hi : (4,) array_like
        Parameter box [-].
    cfg : SearchConfig
        QC variant, bounds method, step sizes and the solve budget ``max_solves``.
    progress : callable(str), optional
        Called after each solve with ``"L=... S=... feasible|infeasible"``.

    Returns
    -------
    SearchResult
        The last feasible (L, half_widths (4,)) with its LMI result and bounds (``result`` None
        when nothing was feasible), and the history of every solve.

    Notes
    -----
    Multiplicative steps: try L (1 + step), then each group's half-width (1 + step), keeping
    what stays feasible; a sweep that gains nothing halves the step, until it is below
    ``cfg.min_step``. An infeasible start shrinks L by (1 - step) down to ``cfg.min_L`` (only
    when ``cfg.grow_L``), then S down to ``cfg.min_scale`` S0, until feasible or out of budget.
    """
    S0 = np.asarray(S0_groups, float)
    out = SearchResult(L=0.0, half_widths=np.zeros(4), result=None, bounds=None)
    n = 0

    def try_(L, S):
        nonlocal n
        n += 1
        res, b = feasibility(model, K, L, S, alpha_lo, alpha_hi, cfg)
        out.history.append((float(L), S.copy(), res.feasible, res.t, res.solve_s))
        if progress:
            progress(f"L={L:.4g} S={np.array2string(S, precision=3)} {'feasible' if res.feasible else 'infeasible'}")
        if res.feasible:
            out.L, out.half_widths, out.result, out.bounds = float(L), S.copy(), res, b
        return res.feasible

    L, S, step = float(L0), S0.copy(), cfg.step0
    ok = try_(L, S)
    while not ok and n < cfg.max_solves:  # shrink phase: L first (S0 is the box asked for), then S
        if cfg.grow_L and L * (1 - step) >= cfg.min_L:
            L *= 1 - step
        elif np.all(S * (1 - step) >= cfg.min_scale * S0):
            S = S * (1 - step)
        else:
            return out
        ok = try_(L, S)
    while ok and step >= cfg.min_step and n < cfg.max_solves:  # growth phase
        gained = False
        if cfg.grow_L and n < cfg.max_solves and try_(L * (1 + step), S):
            L, gained = L * (1 + step), True
        for g in range(4):
            if n >= cfg.max_solves:
                break
            S2 = S.copy()
            S2[g] *= 1 + step
            if try_(L, S2):
                S, gained = S2, True
        if not gained:
            step /= 2
    return out


def level_set(model: QuadModel, K: np.ndarray, P: np.ndarray, box_half: np.ndarray, L: float) -> tuple[float, dict]:
    """Largest c with {s^T P s <= c} inside the box and no motor leaving its limits.

    Per motor i, thrust = hover_i + a_i . s + u_i with a_i = row i of M^-1 K and |u_i| <= L |s|:
    over the ellipsoid, max a_i . s = sqrt(c a_i^T P^-1 a_i) and max |s| = sqrt(c / lambda_min(P))."""
    v = model.vehicle
    Pinv = np.linalg.inv(P)
    c_box = float(np.min(box_half ** 2 / np.diag(Pinv)))
    Acl = model.M_inv @ K
    r_s = 1.0 / np.sqrt(np.linalg.eigvalsh(P).min())  # max |s| per sqrt(c)
    reach = np.sqrt(np.einsum("ij,jk,ik->i", Acl, Pinv, Acl)) + L * r_s  # per sqrt(c)
    up = v.max_thrust_N - model.hover_thrust
    down = model.hover_thrust - v.min_thrust_N
    c_sat = float(np.min(np.minimum(up, down) ** 2 / reach ** 2)) * (1 - 1e-9)  # strictly inside: no round-off
    return min(c_box, c_sat), {"c_box": c_box, "c_saturation": c_sat, "binding": "box" if c_box <= c_sat else "motor limits"}
