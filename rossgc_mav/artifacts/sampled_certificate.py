"""Sampled-data certificate files (schema "rossgc-certificate/2"): reading, validating, writing.

A schema-2 certificate states: for the model it names (vehicle parameters, alpha model
"thrust_deviation" read as variation of the commanded wrench deviation, alpha(t) arbitrary in the
box and constant within a control period or not), the loop as it runs -- one control step per
``timing.period_s``, the command applied ``timing.delay_periods`` periods after the state it
answers and held (zero-order hold), rotor thrusts lagging it by ``timing.motor_tau_s`` -- with
u_k = hover + M^-1 (K s_k + K_i iota_k) + pi_NN(s_k), every pi_NN with pi_NN(0) = 0 and
||pi_NN(s1) - pi_NN(s2)||_2 <= L ||s1 - s2||_2, satisfies V(z_{k+1}) < V(z_k) for V(z) = z^T P z on
the lifted state z = [s; T - T_hover; u_{k-1} .. u_{k-d}; iota] inside {V <= level}, which lies in
the region where the sector bounds hold and keeps every rotor (commands, thrusts) inside its limits.
The service needs only numpy to read it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rossgc_mav.core.vehicle import INTEGRATED, N_INPUT, N_STATE, STATE_ORDER

from .certificate import Certificate, CertificateError, _array, _number, load_certificate, peek_document, read_document, write_document

__all__ = ["SCHEMA2", "SampledCertificate", "load_any_certificate", "load_sampled_certificate"]

SCHEMA2 = "rossgc-certificate/2"
INTEGRATED_NAMES = tuple(STATE_ORDER[i] for i in INTEGRATED)  # x, y, z, psi


@dataclass(frozen=True)
class SampledCertificate:
    vehicle: dict  # all parameters, incl. "sha256" of the TOML and its [timing]
    timing: dict  # {"period_s", "delay_periods", "motor_tau_s"}
    nominal_gain: np.ndarray  # (4, 12) wrench per state deviation [N, N m]
    integral_gain: np.ndarray | None  # (4, 4) wrench per integrated [x, y, z, psi] error, or None
    lipschitz_bound: float  # L: N of rotor thrust per unit of ||s||_2 (SI: m, rad, m/s, rad/s)
    P: np.ndarray  # (nz, nz) on the lifted state
    level: float
    region: dict  # angle_rad, yaw_rad, rate_rad_s, thrust_dev_N
    assumptions: str
    verified: bool
    extra: dict = field(default_factory=dict)  # bounds, multipliers, remainder, check results ...
    source: str = "<certificate>"
    # (12,) SI units per unit of the weighted state norm ||s||_W = ||s / state_scale||_2 that L is measured in
    # (e.g. 0.2 m, 0.1 rad, 0.3 m/s, 0.5 rad/s: L then means N per "one typical deviation" whatever units a
    # user picks); None: the plain SI 2-norm (m, rad, m/s, rad/s mixed)
    state_scale: np.ndarray | None = None

    @property
    def delay_periods(self) -> int:
        return int(self.timing["delay_periods"])

    @property
    def n_integrators(self) -> int:
        return 0 if self.integral_gain is None else len(INTEGRATED_NAMES)

    @property
    def nz(self) -> int:
        return N_STATE + N_INPUT * (self.delay_periods + 1) + self.n_integrators

    @property
    def vehicle_sha256(self) -> str:
        return str(self.vehicle.get("sha256", ""))

    def to_json(self) -> dict:
        d = {"schema": SCHEMA2, "vehicle": self.vehicle, "state_order": list(STATE_ORDER),
             "lifted_state": ["s (12, state_order)", "T - T_hover (4, motor order) [N]",
                              *[f"u_(k-{j}) (4) [N]" for j in range(1, self.delay_periods + 1)],
                              *([f"iota_{n}" for n in INTEGRATED_NAMES] if self.n_integrators else [])],
             "timing": self.timing, "nominal_gain": self.nominal_gain.tolist(),
             "integral_gain": None if self.integral_gain is None else self.integral_gain.tolist(),
             "lipschitz_bound": self.lipschitz_bound, "P": self.P.tolist(), "level": self.level,
             "region": self.region, "assumptions": self.assumptions, "verified": self.verified}
        if self.state_scale is not None:
            d["state_scale"] = self.state_scale.tolist()
        d.update(self.extra)
        return d

    def save(self, path: str | Path) -> None:
        write_document(path, self.to_json())


_CORE = {"schema", "vehicle", "state_order", "lifted_state", "timing", "nominal_gain", "integral_gain",
         "lipschitz_bound", "P", "level", "region", "assumptions", "verified"}


def load_sampled_certificate(path: str | Path) -> SampledCertificate:
    """Read and validate a schema-2 certificate; every problem is a CertificateError naming the field."""
    doc, src = read_document(path, SCHEMA2, _CORE)
    t = doc["timing"]
    if not isinstance(t, dict):
        raise CertificateError(f"{src}: timing must be an object")
    for k in ("period_s", "motor_tau_s"):
        v = t.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise CertificateError(f"{src}: timing.{k} must be a number > 0, found {v!r}")
    d = t.get("delay_periods")
    if isinstance(d, bool) or not isinstance(d, int) or d < 0:
        raise CertificateError(f"{src}: timing.delay_periods must be an integer >= 0, found {d!r}")
    K = _array(doc, "nominal_gain", (N_INPUT, N_STATE), src)
    Ki = None if doc["integral_gain"] is None else _array(doc, "integral_gain", (N_INPUT, len(INTEGRATED_NAMES)), src)
    nz = N_STATE + N_INPUT * (d + 1) + (0 if Ki is None else len(INTEGRATED_NAMES))
    P = _array(doc, "P", (nz, nz), src)
    if not np.allclose(P, P.T, atol=1e-9 * max(1.0, np.abs(P).max())):
        raise CertificateError(f"{src}: P is not symmetric")
    P = 0.5 * (P + P.T)
    if np.linalg.eigvalsh(P).min() <= 0:
        raise CertificateError(f"{src}: P is not positive definite")
    L, c = _number(doc, "lipschitz_bound", src), _number(doc, "level", src)
    if L < 0 or c <= 0:
        raise CertificateError(f"{src}: lipschitz_bound must be >= 0 and level > 0")
    reg = doc["region"]
    for k in ("angle_rad", "yaw_rad", "rate_rad_s", "thrust_dev_N"):
        v = reg.get(k) if isinstance(reg, dict) else None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
            raise CertificateError(f"{src}: region.{k} must be a number > 0, found {v!r}")
    if not isinstance(doc["verified"], bool):
        raise CertificateError(f"{src}: verified must be true or false")
    scale = None
    if doc.get("state_scale") is not None:
        scale = _array(doc, "state_scale", (N_STATE,), src)
        if np.any(scale <= 0):
            raise CertificateError(f"{src}: state_scale must be > 0 in every entry, found {scale.tolist()}")
    return SampledCertificate(vehicle=doc["vehicle"], timing={"period_s": float(t["period_s"]), "delay_periods": d,
                                                              "motor_tau_s": float(t["motor_tau_s"])},
                              nominal_gain=K, integral_gain=Ki, lipschitz_bound=L, P=P, level=c,
                              region={k: float(reg[k]) for k in ("angle_rad", "yaw_rad", "rate_rad_s", "thrust_dev_N")},
                              assumptions=str(doc["assumptions"]), verified=doc["verified"],
                              extra={k: v for k, v in doc.items() if k not in _CORE | {"state_scale"}}, source=src,
                              state_scale=scale)


def load_any_certificate(path: str | Path) -> Certificate | SampledCertificate:
    """A certificate of either schema (the file's ``schema`` field says which); CertificateError
    naming the file when it is neither."""
    if (peek_document(path) or {}).get("schema") == SCHEMA2:
        return load_sampled_certificate(path)
    return load_certificate(path)
