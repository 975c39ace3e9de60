"""Nominal gain co-design (``rossgc certify --design-gains``): choose the LQR weights whose gain
certifies the largest L on the box S0 (bisection on L per candidate), and write the gain into a
vehicle file so that certificate, service and fallback all fly the same K."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import Vehicle, load_vehicle

from .gains import lqr_gain
from .search import SearchConfig, feasibility

__all__ = ["CANDIDATES", "design_gains", "max_L_on_box", "write_codesigned_vehicle"]

# LQR weights (q position, q angle, q velocity, q rate, r thrust, r torque) on the wrench.
# The first is the calibration gain; the others vary stiffness around it.
CANDIDATES = (
    (10, 10, 1, 1, 0.1, 0.1),
    (10, 10, 1, 1, 0.3, 0.1),
    (10, 30, 1, 1, 0.1, 0.1),
    (10, 10, 3, 1, 0.1, 0.1),
    (3, 10, 1, 1, 0.1, 0.1),
    (10, 10, 1, 0.3, 0.1, 0.03),
    (30, 10, 3, 1, 0.3, 0.1),
)


def weights_gain(model: QuadModel, w) -> np.ndarray:
    qp, qa, qv, qr, rt, rq = w
    return lqr_gain(model, [qp] * 3 + [qa] * 3 + [qv] * 3 + [qr] * 3, [rt] + [rq] * 3)


def max_L_on_box(model, K, half_widths, alpha_lo, alpha_hi, cfg: SearchConfig, L_hi=4.0, iters=6,
                 L_lo=1e-3) -> float:
    """Largest feasible L on the box (bisection in log L between L_lo and L_hi); 0 if none."""
    lo, hi = L_lo, L_hi
    if not feasibility(model, K, lo, half_widths, alpha_lo, alpha_hi, cfg)[0].feasible:
        return 0.0
    for _ in range(iters):
        mid = np.sqrt(lo * hi)
        if feasibility(model, K, mid, half_widths, alpha_lo, alpha_hi, cfg)[0].feasible:
            lo = mid
        else:
            hi = mid
    return float(lo)


def design_gains(vehicle: Vehicle, cfg: SearchConfig, candidates=CANDIDATES, progress=None):
    """(K, info) of the candidate with the largest certified L on S0."""
    model = QuadModel.from_vehicle(vehicle)
    best = (-1.0, None, None)
    table = []
    for w in candidates:
        K = weights_gain(model, w)
        L = max_L_on_box(model, K, vehicle.S0_half_width, vehicle.alpha_lower, vehicle.alpha_upper, cfg)
        table.append({"weights": list(w), "L_on_S0": L})
        if progress:
            progress(f"LQR weights {w}: certified L on S0 = {L:.4g}")
        if L > best[0]:
            best = (L, K, w)
    L, K, w = best
    info = {"source": f"LQR on the wrench, weights (q_pos, q_ang, q_vel, q_rate, r_T, r_tau) = {list(w)}, "
                      f"chosen by rossgc certify --design-gains (L on S0 = {L:.4g}, {cfg.qc_variant}/{cfg.nn_qc})",
            "candidates": table}
    return K, info


def write_codesigned_vehicle(src: Path, out: Path, K: np.ndarray, info: dict) -> Vehicle:
    """Copy the vehicle TOML and append the gain as a [nominal_gain] table; return it loaded."""
    text = src.read_text()
    if "[nominal_gain]" in text:
        text = text[: text.index("[nominal_gain]")].rstrip() + "\n"
    rows = ",\n".join("  [" + ", ".join(f"{x:.12g}" for x in row) + "]" for row in np.asarray(K))
    text += (f"\n# Co-designed nominal gain (4x12, s -> [T - m g, tau_phi, tau_theta, tau_psi]); replaces the PD law.\n"
             f"[nominal_gain]\nsource = {json.dumps(info['source'])}\nK = [\n{rows},\n]\n")
    out.write_text(text)
    return load_vehicle(out)
