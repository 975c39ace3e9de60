"""Certificate files (``certificates/*.json``, schema "rossgc-certificate/1"): reading,
validating and writing. No solver here: the flight service loads certificates with numpy only.

A certificate states: for the model it names (vehicle parameters, alpha model, nominal gain K),
every u_NN = pi_NN(s) with pi_NN(0) = 0 and ||pi_NN(s1) - pi_NN(s2)||_2 <= L ||s1 - s2||_2 on the
box, and every alpha(t) in [alpha_lower, alpha_upper], V(s) = s^T P s decreases along
s_dot = f(s, hover + M^-1 K s + u_NN, alpha) on the box; the level set {V <= level} lies inside
the box (so it is invariant) and keeps every motor inside its thrust limits.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rossgc_mav.core.vehicle import N_INPUT, N_STATE, STATE_ORDER, Vehicle

__all__ = ["SCHEMA", "Certificate", "CertificateError", "load_certificate", "file_sha256"]

SCHEMA = "rossgc-certificate/1"


class CertificateError(ValueError):
    """A certificate file is malformed, tampered with, or does not match its vehicle/policy."""


def file_sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@dataclass(frozen=True)
class Certificate:
    vehicle: dict  # all parameters used, incl. "sha256" of the TOML
    nominal_gain: np.ndarray  # (4, 12) s -> [T - m g, tau_phi, tau_theta, tau_psi]
    alpha_lower: np.ndarray  # (4,)
    alpha_upper: np.ndarray  # (4,)
    box_lower: np.ndarray  # (12,) state box S, paper state order and units
    box_upper: np.ndarray  # (12,)
    lipschitz_bound: float  # L, l2 -> l2, u_NN in N per motor, s in SI units
    P: np.ndarray  # (12, 12) Lyapunov matrix
    level: float  # c of the invariant set {s^T P s <= c}
    qc_variant: str
    bounds_method: str
    solver: str
    lmi_margin: float
    assumptions: str
    verified: bool
    extra: dict = field(default_factory=dict)  # everything else in the file (multipliers, checks...)
    source: str = "<certificate>"

    @property
    def vehicle_sha256(self) -> str:
        return str(self.vehicle.get("sha256", ""))

    def lyapunov(self, s: np.ndarray) -> np.ndarray:
        """V(s) = s^T P s for s (..., 12)."""
        s = np.asarray(s, dtype=float)
        return np.einsum("...i,ij,...j->...", s, self.P, s)

    def check_vehicle(self, vehicle: Vehicle, K: np.ndarray) -> None:
        """Raise unless this certificate was made for ``vehicle`` flown with nominal gain ``K``."""
        if self.vehicle_sha256 != vehicle.sha256:
            raise CertificateError(
                f"{self.source}: vehicle.sha256 {self.vehicle_sha256[:12]}… does not match "
                f"{vehicle.source} ({vehicle.sha256[:12]}…): the certificate covers another vehicle file")
        if not np.allclose(self.nominal_gain, K, rtol=1e-9, atol=1e-12):
            raise CertificateError(f"{self.source}: nominal_gain differs from the gain of {vehicle.source}")

    def to_json(self) -> dict:
        d = {
            "schema": SCHEMA,
            "vehicle": self.vehicle,
            "state_order": list(STATE_ORDER),
            "nominal_gain": self.nominal_gain.tolist(),
            "alpha_lower": self.alpha_lower.tolist(),
            "alpha_upper": self.alpha_upper.tolist(),
            "box_lower": self.box_lower.tolist(),
            "box_upper": self.box_upper.tolist(),
            "lipschitz_bound": self.lipschitz_bound,
            "P": self.P.tolist(),
            "level": self.level,
            "qc_variant": self.qc_variant,
            "bounds_method": self.bounds_method,
            "solver": self.solver,
            "lmi_margin": self.lmi_margin,
            "assumptions": self.assumptions,
            "verified": self.verified,
        }
        d.update(self.extra)
        return d

    def save(self, path: str | Path) -> None:
        write_document(path, self.to_json())


def write_document(path: str | Path, doc: dict) -> None:
    """Write a certificate document as indented JSON (numpy values as plain numbers)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(doc, indent=1, default=_jsonable) + "\n")


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.bool_):
        return bool(x)
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


_CORE = {"schema", "vehicle", "state_order", "nominal_gain", "alpha_lower", "alpha_upper", "box_lower",
         "box_upper", "lipschitz_bound", "P", "level", "qc_variant", "bounds_method", "solver",
         "lmi_margin", "assumptions", "verified"}


def peek_document(path: str | Path) -> dict | None:
    """The file's JSON object, or None when it cannot be read as one (the loaders then name why):
    to tell schema 1 from schema 2 before loading."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def read_document(path: str | Path, schema: str, core: set) -> tuple[dict, str]:
    """(JSON object, source name) of a certificate file with every ``core`` field, the ``schema``
    asked for, the project's state order and a vehicle with its sha256; CertificateError otherwise."""
    path = Path(path)
    src = str(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as e:
        raise CertificateError(f"{src}: cannot read certificate: {e.strerror}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CertificateError(f"{src}: not valid JSON: {e}") from e
    if not isinstance(doc, dict):
        raise CertificateError(f"{src}: top level must be a JSON object")
    for k in sorted(core):
        if k not in doc:
            raise CertificateError(f"{src}: missing field {k}")
    if doc["schema"] != schema:
        raise CertificateError(f"{src}: schema is {doc['schema']!r}, expected {schema!r}")
    if list(doc["state_order"]) != list(STATE_ORDER):
        raise CertificateError(f"{src}: state_order {doc['state_order']} is not {list(STATE_ORDER)}")
    if not isinstance(doc["vehicle"], dict) or not isinstance(doc["vehicle"].get("sha256"), str):
        raise CertificateError(f"{src}: vehicle must be an object with a sha256 string")
    return doc, src


def load_certificate(path: str | Path) -> Certificate:
    """Read and validate a certificate; every problem is a CertificateError naming the field."""
    doc, src = read_document(path, SCHEMA, _CORE)
    arr = lambda k, shape: _array(doc, k, shape, src)  # noqa: E731
    P = arr("P", (N_STATE, N_STATE))
    if not np.allclose(P, P.T, atol=1e-9 * max(1.0, np.abs(P).max())):
        raise CertificateError(f"{src}: P is not symmetric")
    P = 0.5 * (P + P.T)
    if np.linalg.eigvalsh(P).min() <= 0:
        raise CertificateError(f"{src}: P is not positive definite")
    lo, hi = arr("box_lower", (N_STATE,)), arr("box_upper", (N_STATE,))
    if np.any(lo >= 0) or np.any(hi <= 0):
        raise CertificateError(f"{src}: box_lower < 0 < box_upper must hold in every state (the box holds the origin)")
    alo, ahi = arr("alpha_lower", (N_INPUT,)), arr("alpha_upper", (N_INPUT,))
    if np.any(alo > ahi):
        raise CertificateError(f"{src}: alpha_lower exceeds alpha_upper")
    L = _number(doc, "lipschitz_bound", src)
    c = _number(doc, "level", src)
    if L < 0 or c <= 0:
        raise CertificateError(f"{src}: lipschitz_bound must be >= 0 and level > 0")
    if not isinstance(doc["verified"], bool):
        raise CertificateError(f"{src}: verified must be true or false")
    return Certificate(
        vehicle=doc["vehicle"], nominal_gain=arr("nominal_gain", (N_INPUT, N_STATE)),
        alpha_lower=alo, alpha_upper=ahi, box_lower=lo, box_upper=hi, lipschitz_bound=L, P=P, level=c,
        qc_variant=str(doc["qc_variant"]), bounds_method=str(doc["bounds_method"]), solver=str(doc["solver"]),
        lmi_margin=_number(doc, "lmi_margin", src), assumptions=str(doc["assumptions"]),
        verified=doc["verified"], extra={k: v for k, v in doc.items() if k not in _CORE}, source=src)


def _number(doc: dict, key: str, src: str) -> float:
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise CertificateError(f"{src}: {key} must be a finite number, found {v!r}")
    return float(v)


def _array(doc: dict, key: str, shape: tuple, src: str) -> np.ndarray:
    try:
        a = np.array(doc[key], dtype=float)
    except (TypeError, ValueError) as e:
        raise CertificateError(f"{src}: {key} must be a numeric array of shape {shape}") from e
    if a.shape != shape:
        raise CertificateError(f"{src}: {key} has shape {a.shape}, expected {shape}")
    if not np.all(np.isfinite(a)):
        raise CertificateError(f"{src}: {key} holds NaN or inf")
    return a
