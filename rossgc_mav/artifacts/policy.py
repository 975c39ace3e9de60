"""The NN policy pi_NN of the certified loop u = hover + M^-1 K s + pi_NN(s), and its file
format (``policies/*.npz``). numpy (and a numba kernel for one state): the flight service
evaluates it every control step.

pi_NN maps s (12,) -- paper state order, SI units (m, rad, m/s, rad/s), deviation from the
reference -- to u_NN (4,) rotor-thrust corrections [N] in the vehicle file's motor order.
Layers: h_{i+1} = relu(W_i h_i + b_i), output W_k h_k + b_k (last layer linear, so scaling it
by ``scale`` scales the Lipschitz constant by exactly ``scale``, paper §III-B).

File keys: W0, b0, ..., Wk, bk (W_i shape (out, in)), ``lipschitz_lipsdp`` (l2 bound of the
final weights, LipSDP-Neuron), ``lipschitz_inf_product`` (paper's inf-norm baseline),
``scale`` (factor applied to the last layer), ``certificate_sha256`` (sha256 of the certificate
file the bound was checked against, or "" when none yet), plus free extra metadata. Optional extra
key ``state_scale`` (12,) [SI units per unit of the weighted norm, each > 0]: both stored bounds
are then in the weighted state norm, ||pi(s1) - pi(s2)||_2 <= L ||(s1 - s2) / state_scale||_2, i.e.
the bounds of the net with first layer W0 @ diag(state_scale); absent: the plain SI 2-norm
(m, rad, m/s, rad/s mixed). It must match the certificate's state_scale.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numba import njit

from rossgc_mav.artifacts.certificate import file_sha256
from rossgc_mav.core.vehicle import N_INPUT, N_STATE

__all__ = ["Policy", "PolicyError", "check_against_certificate", "describe_norm", "forward", "local_jacobian",
           "load_policy", "same_norm", "save_policy", "weights_in_norm", "zero_output_at_origin"]

ORIGIN_TOL = 1e-9  # |pi(0)| allowed [N]: the certificate's sector form needs pi(0) = 0
_META = ("lipschitz_lipsdp", "lipschitz_inf_product", "scale", "certificate_sha256")
_LAYER_KEY = re.compile(r"^[Wb](\d+)$")
_SHA = re.compile(r"^([0-9a-f]{64})?$")
# Seeded probe states for the cheap self-consistency check of the stored bound in load_policy.
_PROBES = np.random.default_rng(20240601).normal(size=(16, N_STATE))


class PolicyError(ValueError):
    """A policy file is malformed, or its stored bound does not match the net or the certificate."""


def forward(weights, biases, s: np.ndarray) -> np.ndarray:
    """pi(s) for s (..., in): ReLU between layers, last layer linear."""
    h = np.asarray(s, dtype=float)
    for W, b in zip(weights[:-1], biases[:-1]):
        h = np.maximum(h @ W.T + b, 0.0)
    return h @ weights[-1].T + biases[-1]


@njit(cache=True)
def _forward_one(weights, biases, s):
    """forward() for one state s (in,), compiled: weights/biases are tuples of C-contiguous arrays."""
    h = s
    n = len(weights)
    for i in range(n - 1):
        h = np.maximum(weights[i] @ h + biases[i], 0.0)
    return weights[n - 1] @ h + biases[n - 1]


def local_jacobian(weights, biases, s: np.ndarray) -> np.ndarray:
    """d pi / d s at s (..., in) -> (..., out, in); at a kink the inactive side (relu'(0) = 0) is taken."""
    h = np.asarray(s, dtype=float)
    J = np.broadcast_to(weights[0], h.shape[:-1] + weights[0].shape)
    for W, b, W_next in zip(weights[:-1], biases[:-1], weights[1:]):
        z = h @ W.T + b
        h = np.maximum(z, 0.0)
        J = W_next @ ((z > 0)[..., :, None] * J)
    return J


def zero_output_at_origin(weights, biases) -> list[np.ndarray]:
    """Biases with the last one shifted so that pi(0) = 0 (same hidden layers, same Jacobian)."""
    biases = [np.array(b, dtype=float) for b in biases]
    weights = [np.asarray(W, dtype=float) for W in weights]
    biases[-1] = biases[-1] - forward(weights, biases, np.zeros(weights[0].shape[1]))
    return biases


def weights_in_norm(weights, state_scale: np.ndarray | None) -> list[np.ndarray]:
    """The layers of y -> pi(state_scale * y): first layer W0 @ diag(state_scale), so that their l2
    Lipschitz bound is pi's bound in the norm ||s / state_scale||_2 (None: the SI weights, copied)."""
    W = [np.array(w, dtype=float) for w in weights]
    if state_scale is not None:
        W[0] = W[0] * np.asarray(state_scale, dtype=float)[None, :]
    return W


def same_norm(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Whether two state_scale values (None: SI) define the same state norm."""
    if a is None or b is None:
        return a is None and b is None
    return bool(np.allclose(a, b, rtol=1e-12, atol=0.0))


def describe_norm(state_scale: np.ndarray | None) -> str:
    """The state norm a bound is measured in, for messages."""
    if state_scale is None:
        return "SI 2-norm"
    return f"weighted norm ||s / state_scale||_2, state_scale = {np.array2string(np.asarray(state_scale), precision=4)}"


@dataclass(frozen=True, eq=False)
class Policy:
    weights: tuple[np.ndarray, ...]  # W_i (out, in), read-only float64
    biases: tuple[np.ndarray, ...]
    lipschitz_lipsdp: float  # l2 -> l2 bound [N per unit of the state norm, see state_scale] of these weights
    lipschitz_inf_product: float  # inf-norm product baseline (paper Table 5)
    scale: float  # factor the last layer was multiplied by to meet L*
    certificate_sha256: str  # "" when not yet checked against a certificate
    source: str = "<policy>"
    extra: dict = field(default_factory=dict)  # further metadata stored in the file

    def __post_init__(self):
        # C-contiguous copies for the compiled single-state path (the stored arrays stay read-only)
        object.__setattr__(self, "_c", (tuple(np.ascontiguousarray(W, dtype=float) for W in self.weights),
                                        tuple(np.ascontiguousarray(b, dtype=float) for b in self.biases)))
        if self.weights and self.weights[0].ndim == 2 and self.weights[0].shape[1] == N_STATE:
            self(np.zeros(N_STATE))  # load the compiled kernel now, not in the first control period

    @property
    def state_scale(self) -> np.ndarray | None:
        """(12,) SI units per unit of the state norm the stored bounds are in; None: the SI 2-norm."""
        return self.extra.get("state_scale")

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        return (self.weights[0].shape[1],) + tuple(W.shape[0] for W in self.weights)

    def __call__(self, s: np.ndarray) -> np.ndarray:
        """u_NN [N] (..., 4) for state deviation s (..., 12)."""
        s = np.asarray(s, dtype=float)
        if s.shape[-1:] != (N_STATE,):
            raise PolicyError(f"{self.source}: state must have shape (..., {N_STATE}), found {s.shape}")
        if s.ndim != 1:
            return forward(self.weights, self.biases, s)
        return _forward_one(*self._c, np.ascontiguousarray(s))


def save_policy(path: str | Path, weights, biases, *, lipschitz_lipsdp: float, lipschitz_inf_product: float,
                scale: float, certificate_sha256: str, **extra) -> Path:
    """Validate and write a policy .npz (atomically: the flight service may be reading it)."""
    path = Path(path)
    for k in extra:
        if k in _META or _LAYER_KEY.match(k):
            raise PolicyError(f"{path}: extra metadata key {k!r} clashes with a reserved key")
    doc = {}
    for i, (W, b) in enumerate(zip(weights, biases, strict=True)):
        doc[f"W{i}"], doc[f"b{i}"] = np.asarray(W, dtype=float), np.asarray(b, dtype=float)
    doc.update(lipschitz_lipsdp=float(lipschitz_lipsdp), lipschitz_inf_product=float(lipschitz_inf_product),
               scale=float(scale), certificate_sha256=str(certificate_sha256), **extra)
    _from_doc(doc, str(path))  # refuse to write what load_policy would reject
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **{k: np.asarray(v) for k, v in doc.items()})
    os.replace(tmp, path)
    return path


def load_policy(path: str | Path) -> Policy:
    """Read and validate a policy file; every problem is a PolicyError naming the file and key."""
    path = Path(path)
    src = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            doc = {k: z[k] for k in z.files}
    except OSError as e:
        raise PolicyError(f"{src}: cannot read policy file: {e.strerror or e}") from e
    except ValueError as e:  # not a zip / pickled object arrays
        raise PolicyError(f"{src}: not a valid policy .npz: {e}") from e
    return _from_doc(doc, src)


def _from_doc(doc: dict, src: str) -> Policy:
    idx = sorted({int(m.group(1)) for k in doc if (m := _LAYER_KEY.match(k))})
    if not idx:
        raise PolicyError(f"{src}: no layers (keys W0, b0, ... missing)")
    if idx != list(range(len(idx))):
        missing = sorted(set(range(max(idx) + 1)) - set(idx))
        raise PolicyError(f"{src}: layer keys are not contiguous, missing W{missing[0]}/b{missing[0]}")
    weights, biases = [], []
    n_in = N_STATE
    for i in idx:
        for k in (f"W{i}", f"b{i}"):
            if k not in doc:
                raise PolicyError(f"{src}: missing key {k}")
        W, b = _float_array(doc, f"W{i}", src), _float_array(doc, f"b{i}", src)
        if i == idx[-1]:
            n_out = N_INPUT
        elif W.ndim == 2 and W.shape[0] > 0:
            n_out = W.shape[0]
        else:
            raise PolicyError(f"{src}: W{i} has shape {W.shape}, expected (n >= 1, {n_in})")
        if W.shape != (n_out, n_in):
            raise PolicyError(f"{src}: W{i} has shape {W.shape}, expected {(n_out, n_in)}")
        if b.shape != (n_out,):
            raise PolicyError(f"{src}: b{i} has shape {b.shape}, expected ({n_out},)")
        W.setflags(write=False)
        b.setflags(write=False)
        weights.append(W)
        biases.append(b)
        n_in = n_out
    meta = {}
    for k in _META:
        if k not in doc:
            raise PolicyError(f"{src}: missing metadata key {k}")
    for k in ("lipschitz_lipsdp", "lipschitz_inf_product", "scale"):
        v = doc[k]
        if np.ndim(v) != 0 or not np.issubdtype(np.asarray(v).dtype, np.number) or not np.isfinite(v):
            raise PolicyError(f"{src}: {k} must be a finite number, found {v!r}")
        meta[k] = float(v)
        if meta[k] < 0 or (k == "scale" and meta[k] == 0):
            raise PolicyError(f"{src}: {k} must be {'> 0' if k == 'scale' else '>= 0'}, found {meta[k]}")
    sha = doc["certificate_sha256"]
    if isinstance(sha, np.ndarray):
        sha = str(sha) if sha.ndim == 0 and sha.dtype.kind == "U" else None
    if not isinstance(sha, str) or not _SHA.match(sha):
        raise PolicyError(f"{src}: certificate_sha256 must be 64 lowercase hex digits or '', "
                          f"found {doc['certificate_sha256']!r}")
    u0 = forward(weights, biases, np.zeros(N_STATE))
    if np.max(np.abs(u0)) > ORIGIN_TOL:
        raise PolicyError(f"{src}: pi(0) = {np.array2string(u0, precision=3)} N, must be 0 within {ORIGIN_TOL} "
                          "(shift the last bias with zero_output_at_origin)")
    state_scale = None
    if "state_scale" in doc:
        state_scale = _float_array(doc, "state_scale", src)
        if state_scale.shape != (N_STATE,) or not np.all(state_scale > 0):
            raise PolicyError(f"{src}: state_scale must have shape ({N_STATE},) with every entry > 0, "
                              f"found {np.array2string(state_scale, precision=4)}")
        state_scale.setflags(write=False)
    # A Jacobian norm anywhere is a lower bound on the Lipschitz constant: a stored bound below it is wrong
    # (e.g. the weights were changed after the bound was computed). In the weighted norm the gain is
    # that of J @ diag(state_scale).
    J = local_jacobian(weights, biases, _PROBES)
    if state_scale is not None:
        J = J * state_scale
    probe = float(np.linalg.norm(J, ord=2, axis=(-2, -1)).max())
    if probe > meta["lipschitz_lipsdp"] * (1 + 1e-9):
        raise PolicyError(f"{src}: lipschitz_lipsdp = {meta['lipschitz_lipsdp']:.6g} is below the local "
                          f"gain {probe:.6g} of the stored weights: the bound does not belong to these weights")
    extra = {k: (np.asarray(v).item() if np.ndim(v) == 0 else np.asarray(v)) for k, v in doc.items()
             if k not in _META and not _LAYER_KEY.match(k)}
    if state_scale is not None:
        extra["state_scale"] = state_scale
    return Policy(weights=tuple(weights), biases=tuple(biases), certificate_sha256=sha, source=src,
                  extra=extra, **meta)


def _float_array(doc: dict, key: str, src: str) -> np.ndarray:
    a = np.asarray(doc[key])
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise PolicyError(f"{src}: {key} must be a numeric array, found dtype {a.dtype}")
    a = np.array(a, dtype=float)  # own, contiguous copy
    if not np.all(np.isfinite(a)):
        raise PolicyError(f"{src}: {key} holds NaN or inf")
    return a


def check_against_certificate(policy: Policy, certificate_path_or_sha: str | Path, L_cert: float,
                              state_scale: np.ndarray | None = None) -> None:
    """Raise PolicyError unless the policy's bound is in the certificate's state norm (its
    ``state_scale``, None: SI), meets L_cert there and the policy names this certificate file."""
    ref = str(certificate_path_or_sha)
    if ref and _SHA.match(ref) and not Path(ref).exists():
        sha = ref
    else:
        try:
            sha = file_sha256(ref)
        except OSError as e:
            raise PolicyError(f"{policy.source}: cannot read certificate {ref}: {e.strerror or e}") from e
    if not same_norm(policy.state_scale, state_scale):  # the two numbers are not comparable
        raise PolicyError(f"{policy.source}: policy bound is in the {describe_norm(policy.state_scale)}, "
                          f"certificate's L is in the {describe_norm(state_scale)} ({ref})")
    if policy.lipschitz_lipsdp > L_cert:
        raise PolicyError(f"{policy.source}: lipschitz_lipsdp = {policy.lipschitz_lipsdp:.6g} exceeds the "
                          f"certified bound L = {L_cert:.6g} of {ref}")
    if policy.certificate_sha256 != sha:
        got = policy.certificate_sha256[:12] or "''"
        raise PolicyError(f"{policy.source}: certificate_sha256 {got}… does not match {ref} ({sha[:12]}…)")
