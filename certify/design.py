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
from .lqi import dlqi_gain, parse_weights
from .sampled import spectral_radius, timing_of, worst_linear_nn
from .search import SearchConfig, feasibility

__all__ = ["CANDIDATES", "design_gains", "max_L_on_box", "read_candidates", "write_codesigned_vehicle"]

# LQR weights (q position, q angle, q velocity, q rate, r thrust, r torque) on the wrench.
# The first is the calibration gain; the next six vary stiffness around it (all of them are
# unstable with 2 periods of actuation delay on the Iris and the jMAVSim quad: refused by the
# sampled-data check); the last three weigh torque 30-100x more (attitude loops that delay tolerates).
CANDIDATES = (
    (10, 10, 1, 1, 0.1, 0.1),
    (10, 10, 1, 1, 0.3, 0.1),
    (10, 30, 1, 1, 0.1, 0.1),
    (10, 10, 3, 1, 0.1, 0.1),
    (3, 10, 1, 1, 0.1, 0.1),
    (10, 10, 1, 0.3, 0.1, 0.03),
    (30, 10, 3, 1, 0.3, 0.1),
    (10, 10, 3, 1, 0.1, 10),
    (10, 10, 3, 1, 0.1, 3),
    (10, 10, 1, 1, 0.1, 10),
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


def read_candidates(path: Path) -> list[tuple[float, ...]]:
    """Weights, one 'q_pos,q_ang,q_vel,q_rate,r_T,r_tau' line each ('#' starts a comment)."""
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if line:
            try:
                out.append(parse_weights(line))
            except ValueError as e:
                raise ValueError(f"{path}:{n}: {e}") from None
    if not out:
        raise ValueError(f"{path}: no weights (one 'q_pos,q_ang,q_vel,q_rate,r_T,r_tau' line each)")
    return out


def design_gains(vehicle: Vehicle, cfg: SearchConfig, candidates=CANDIDATES, discrete: bool = False,
                 progress=None):
    """(K, info) of the candidate with the largest certified L on S0, among those whose loop as it
    runs (the vehicle's control period, actuation delay and motor lag, linear at hover) stays stable
    with the worst linear u_NN found at that L; ValueError when every candidate is refused.
    discrete: discrete LQR at the control period (:func:`certify.lqi.dlqi_gain`), else continuous."""
    model = QuadModel.from_vehicle(vehicle)
    timing = timing_of(vehicle)
    say = progress or (lambda m: None)
    best = (-1.0, None, None)
    table = []
    for w in candidates:
        K = dlqi_gain(model, w, timing.period_s)[0] if discrete else weights_gain(model, w)
        rho0 = spectral_radius(model, K, None, timing)
        if rho0 >= 1.0:
            table.append({"weights": list(w), "L_on_S0": 0.0, "spectral_radius": rho0, "refused": True})
            say(f"LQR weights {w}: refused, spectral radius {rho0:.5f} >= 1 with the vehicle's timing "
                f"({timing.period_s:g} s period, {timing.delay_periods} periods delay, {timing.motor_tau_s:g} s lag)")
            continue
        L = max_L_on_box(model, K, vehicle.S0_half_width, vehicle.alpha_lower, vehicle.alpha_upper, cfg)
        rho, _ = worst_linear_nn(model, K, None, timing, L)
        while L > 0 and rho >= 1.0:  # the certified L would destabilise the loop as it runs: lower it
            L *= 0.8
            rho, _ = worst_linear_nn(model, K, None, timing, L)
        table.append({"weights": list(w), "L_on_S0": L, "spectral_radius": rho, "refused": False})
        say(f"LQR weights {w}: certified L on S0 = {L:.4g}, spectral radius with the worst linear NN {rho:.5f}")
        if L > best[0]:
            best = (L, K, w)
    L, K, w = best
    if K is None:
        raise ValueError(f"every candidate gain is unstable with the vehicle's timing ({timing.period_s:g} s period, "
                         f"{timing.delay_periods} periods of actuation delay, {timing.motor_tau_s:g} s motor lag): "
                         + "; ".join(f"{c['weights']}: spectral radius {c['spectral_radius']:.5f}" for c in table))
    kind = "discrete LQR at the control period" if discrete else "LQR"
    info = {"source": f"{kind} on the wrench, weights (q_pos, q_ang, q_vel, q_rate, r_T, r_tau) = {list(w)}, "
                      f"chosen by rossgc certify --design-gains (L on S0 = {L:.4g}, {cfg.qc_variant}/{cfg.nn_qc}; "
                      "linear sampled-data check passed)",
            "candidates": table}
    return K, info


def write_codesigned_vehicle(src: Path, out: Path, K: np.ndarray, info: dict, Ki: np.ndarray | None = None) -> Vehicle:
    """Copy the vehicle TOML and append the gain (and the integral gain Ki, when given) as a
    [nominal_gain] table; return it loaded."""
    text = src.read_text()
    if "[nominal_gain]" in text:
        text = text[: text.index("[nominal_gain]")].rstrip() + "\n"
    rows = ",\n".join("  [" + ", ".join(f"{x:.12g}" for x in row) + "]" for row in np.asarray(K))
    text += (f"\n# Co-designed nominal gain (4x12, s -> [T - m g, tau_phi, tau_theta, tau_psi]); replaces the PD law.\n"
             f"[nominal_gain]\nsource = {json.dumps(info['source'])}\nK = [\n{rows},\n]\n")
    if Ki is not None:
        irows = ",\n".join("  [" + ", ".join(f"{x:.12g}" for x in row) + "]" for row in np.asarray(Ki))
        text += f"# wrench per integrated [x, y, z, psi] error (LQI)\nKi = [\n{irows},\n]\n"
    out.write_text(text)
    return load_vehicle(out)
