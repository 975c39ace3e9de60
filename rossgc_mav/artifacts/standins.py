"""Stand-in artifacts in the real file formats, for tests and benchmarks that need a certificate and
a policy without solving an LMI or training: not ROSS-GC proofs (their ``qc_variant`` says
``stand-in``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

from rossgc_mav.artifacts.certificate import Certificate, file_sha256
from rossgc_mav.artifacts.policy import save_policy, zero_output_at_origin
from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.vehicle import Vehicle

__all__ = ["standin_certificate", "standin_policy"]


def standin_certificate(vehicle: Vehicle, path, *, level_pos_m: float = 0.5, L: float = 1.0, verified: bool = True,
                        sha: str | None = None) -> Path:
    """A certificate file with the real schema for the linearised PD loop: P from
    A_K^T P + P A_K = -I, level = V of a level_pos_m offset in x. Not a ROSS-GC proof."""
    model = QuadModel.from_vehicle(vehicle)
    K = nominal_gain(vehicle)
    A_K, _ = model.closed_loop_linear(K)
    P = solve_continuous_lyapunov(A_K.T, -np.eye(12))
    P = 0.5 * (P + P.T)
    e = np.zeros(12)
    e[0] = level_pos_m
    box = vehicle.S0_box
    Certificate(vehicle={"sha256": sha or vehicle.sha256}, nominal_gain=K,
                alpha_lower=np.array(vehicle.alpha_lower), alpha_upper=np.array(vehicle.alpha_upper),
                box_lower=-box, box_upper=box, lipschitz_bound=L, P=P, level=float(e @ P @ e), qc_variant="stand-in",
                bounds_method="stand-in", solver="scipy-lyapunov", lmi_margin=0.0,
                assumptions="stand-in for tests and benchmarks", verified=verified).save(path)
    return Path(path)


def standin_policy(path, certificate_path, *, gain: float = 0.3, seed: int = 0, hidden: int = 64) -> Path:
    """A random 12-hidden-hidden-4 ReLU net, pi(0) = 0, l2 gain <= gain (product of spectral norms),
    naming certificate_path."""
    rng = np.random.default_rng(seed)
    Ws = [rng.normal(size=(hidden, 12)), rng.normal(size=(hidden, hidden)), rng.normal(size=(4, hidden))]
    Ws[-1] *= gain / np.prod([np.linalg.norm(W, 2) for W in Ws])
    bs = zero_output_at_origin(Ws, [rng.normal(size=hidden) * 0.1, rng.normal(size=hidden) * 0.1, np.zeros(4)])
    save_policy(path, Ws, bs, lipschitz_lipsdp=gain, lipschitz_inf_product=gain, scale=1.0,
                certificate_sha256=file_sha256(certificate_path))
    return Path(path)
