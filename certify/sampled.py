"""The digital loop as it runs, lifted to one control period: the linear part.

Timing (:class:`Timing`): one control step per period h; the command computed from the state
sampled at step k is held (zero-order hold) over [(k + d) h, (k + d + 1) h) -- d periods of
actuation delay, as sim/px4_sim.py applies it -- and each rotor thrust T follows it through a
first-order lag, T_dot = (T_cmd - T) / tau (sim/plant.py). The nominal law is
u_k = M^-1 (K s_k + K_i iota_k) + u_NN,k (rotor thrust deviations from hover [N]) with the
integrator iota_{k+1} = iota_k + h s_k[x, y, z, psi] (LQI; absent when K_i is None).

Lifted state z = [s (12); T - T_hover (4); q_1 .. q_d (4 each, q_j = u_{k-j}); iota (0 or 4)];
at hover z_{k+1} = A z_k + B u_NN,k with the exact zero-order-hold discretisation of
s_dot = A0 s + B0 T, T_dot = (v - T) / tau. Its spectral radius (:func:`spectral_radius`) is the
linear sampled-data check: >= 1 means the loop cannot hold hover with that timing, whatever a
continuous-time certificate says; :func:`worst_linear_nn` searches u_NN = G s, ||G||_2 = L, for
the worst one; :func:`small_gain_limit` is 1 / ||(zI - A)^-1 B||_inf from u_NN to s, the largest L any
certificate of the schema-2 form (one quadratic V, the l2 NN constraint |u_NN| <= L |s|) can reach
for that gain, even without alpha, sector bounds or remainder (the discrete bounded-real lemma).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import INTEGRATED, N_INPUT, N_STATE


__all__ = ["INTEGRATED", "Lifted", "Timing", "lift", "norm_weights", "small_gain_limit", "spectral_radius",
           "state_scale_from_groups", "timing_of", "worst_linear_nn", "zoh"]

N, NU = N_STATE, N_INPUT
WIDTH_TOL = 1e-12


def state_scale_from_groups(pos_m: float, ang_rad: float, vel_m_s: float, rate_rad_s: float) -> np.ndarray:
    """(12,) state_scale of the weighted state norm ||s / state_scale||_2 from one scale per group
    (x y z; phi theta psi; vx vy vz; p q r), each > 0."""
    vals = np.array([pos_m, ang_rad, vel_m_s, rate_rad_s], float)
    if not np.all(np.isfinite(vals) & (vals > 0)):
        raise ValueError(f"state norm scales must be > 0 [m, rad, m/s, rad/s], found {vals.tolist()}")
    return np.repeat(vals, 3)


def norm_weights(state_scale: np.ndarray | None) -> np.ndarray:
    """(12,) w with ||s||_W = ||w * s||_2: 1 / state_scale, or ones (the SI 2-norm) for None."""
    return np.ones(N) if state_scale is None else 1.0 / np.asarray(state_scale, float)


@dataclass(frozen=True)
class Timing:
    """What the certificate covers of the loop's timing.

    period_s : control period h [s] (one step per sensor message)
    delay_periods : d, periods between the sampled state and the period its command acts in
    motor_tau_s : first-order lag of each rotor thrust [s], > 0
    """

    period_s: float
    delay_periods: int
    motor_tau_s: float

    def __post_init__(self):
        if not (np.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"timing: period_s must be > 0, found {self.period_s!r}")
        if isinstance(self.delay_periods, bool) or not isinstance(self.delay_periods, int) or self.delay_periods < 0:
            raise ValueError(f"timing: delay_periods must be an integer >= 0, found {self.delay_periods!r}")
        if not (np.isfinite(self.motor_tau_s) and self.motor_tau_s > 0):
            raise ValueError("timing: motor_tau_s must be > 0 for a sampled-data certificate "
                             f"(found {self.motor_tau_s!r}; a vehicle without lag: give a small time constant)")

    @property
    def lag_weights(self) -> tuple[float, float]:
        """(c_a, c_b): period averages of exp(-t/tau) and 1 - exp(-t/tau), the weights of T(0)
        and of the held command in T(t)."""
        x = self.period_s / self.motor_tau_s
        ca = float(-np.expm1(-x) / x)
        return ca, 1.0 - ca


@dataclass(frozen=True)
class Lifted:
    """Index layout and linear part of the lifted loop for one gain and timing."""

    timing: Timing
    K: np.ndarray  # (4, 12) wrench per state deviation
    Ki: np.ndarray | None  # (4, 4) wrench per integrated [x, y, z, psi] error, or None
    A_c: np.ndarray  # (16, 16) continuous [s; T] matrix (centres included)
    B_c: np.ndarray  # (16, 4) continuous held-command input
    Ad: np.ndarray  # (16, 16) its ZOH discretisation
    Bd: np.ndarray  # (16, 4)
    F: np.ndarray  # (4, nz) command u_k (thrust deviation, N) = F z + u_NN
    A: np.ndarray  # (nz, nz) one period, u_NN = 0 and no uncertainty
    B: np.ndarray  # (nz, 4) u_NN into z_{k+1}
    V: np.ndarray  # (4, nz + 4) held command v as a map of [z; u_NN]

    @property
    def nz(self) -> int:
        return self.A.shape[0]

    @property
    def n_int(self) -> int:
        return 0 if self.Ki is None else len(INTEGRATED)

    def sl(self, block: str) -> slice:
        """Slice of a block of z: "s", "T", "q<j>" (1-based), "iota"."""
        d = self.timing.delay_periods
        if block == "s":
            return slice(0, N)
        if block == "T":
            return slice(N, N + NU)
        if block.startswith("q"):
            j = int(block[1:])
            if not 1 <= j <= d:
                raise ValueError(f"no delay-line block {block!r} with d = {d}")
            return slice(N + NU * j, N + NU * (j + 1))
        if block == "iota":
            return slice(N + NU * (d + 1), N + NU * (d + 1) + self.n_int)
        raise ValueError(f"unknown block {block!r}")


def continuous_matrices(model: QuadModel, centres: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(A_c (16, 16), B_c (16, 4)) of [s; T] with s_dot = (A0 + C_s) s + C_T T, T_dot = (v - T)/tau."""
    A0, _ = model.linearize()
    Ac = np.zeros((N + NU, N + NU))
    Ac[:N, :N] = A0 + centres[:, :N]
    Ac[:N, N:] = centres[:, N:]
    Ac[N:, N:] = -np.eye(NU) / tau
    Bc = np.zeros((N + NU, NU))
    Bc[N:] = np.eye(NU) / tau
    return Ac, Bc


def zoh(Ac: np.ndarray, Bc: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (Ad, Bd) over h."""
    n, m = Bc.shape
    E = np.zeros((n + m, n + m))
    E[:n, :n], E[:n, n:] = Ac, Bc
    X = expm(E * h)
    return X[:n, :n], X[:n, n:]


def lift(model: QuadModel, K: np.ndarray, Ki: np.ndarray | None, timing: Timing,
         centres: np.ndarray | None = None) -> Lifted:
    """The lifted loop's linear part (centres: the Jacobian centres, default the linearisation)."""
    d, h = timing.delay_periods, timing.period_s
    C = np.zeros((N, N + NU)) if centres is None else np.asarray(centres, float)
    if centres is None:
        C[:, N:] = model.linearize()[1] @ model.M  # B0: thrust into the rates and vz
    Ac, Bc = continuous_matrices(model, C, timing.motor_tau_s)
    Ad, Bd = zoh(Ac, Bc, h)
    ni = 0 if Ki is None else len(INTEGRATED)
    nz = N + NU * (d + 1) + ni
    F = np.zeros((NU, nz))
    F[:, :N] = model.M_inv @ K
    if Ki is not None:
        F[:, nz - ni:] = model.M_inv @ Ki
    # v: the command acting this period, as a map of [z; u_NN]
    V = np.zeros((NU, nz + NU))
    if d == 0:
        V[:, :nz], V[:, nz:] = F, np.eye(NU)
    else:
        V[:, N + NU * d: N + NU * (d + 1)] = np.eye(NU)
    A = np.zeros((nz, nz + NU))  # [z; u_NN] -> z_{k+1}
    A[:N + NU, :N + NU] = Ad
    A[:N + NU] += Bd @ V
    if d >= 1:
        A[N + NU: N + 2 * NU, :nz], A[N + NU: N + 2 * NU, nz:] = F, np.eye(NU)  # q_1' = u_k
        for j in range(2, d + 1):
            A[N + NU * j: N + NU * (j + 1), N + NU * (j - 1): N + NU * j] = np.eye(NU)
    if ni:
        io = nz - ni
        A[io:, io:nz] = np.eye(ni)
        A[io + np.arange(ni), list(INTEGRATED)] = h
    return Lifted(timing, np.asarray(K, float), None if Ki is None else np.asarray(Ki, float), Ac, Bc, Ad, Bd, F,
                  A[:, :nz], A[:, nz:], V)


def timing_of(vehicle) -> Timing:
    """The vehicle file's [timing] (control period, actuation delay) and motor time constant."""
    return Timing(vehicle.control_period_s, vehicle.actuation_delay_periods, vehicle.motor_time_constant_s)


def _closed(lif: Lifted, G: np.ndarray | None) -> np.ndarray:
    if G is None:
        return lif.A
    return lif.A + lif.B @ np.asarray(G, float) @ np.eye(N, lif.nz)


def spectral_radius(model: QuadModel, K, Ki, timing: Timing, G: np.ndarray | None = None) -> float:
    """Largest |eigenvalue| of the lifted linear loop at hover, u_NN = G s (4, 12) or none."""
    return float(np.abs(np.linalg.eigvals(_closed(lift(model, K, Ki, timing), G))).max())


def worst_linear_nn(model: QuadModel, K, Ki, timing: Timing, L: float, restarts: int = 12, iters: int = 120,
                    seed: int = 0, state_scale: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """(largest spectral radius found, its G (4, 12)) over linear u_NN = G s with ||G diag(state_scale)||_2 = L
    (L in the weighted state norm; ||G||_2 = L for None): projected gradient ascent of the dominant
    |eigenvalue| from random starts. A value >= 1 is a counterexample to any stability claim at that L."""
    lif = lift(model, K, Ki, timing)
    w = norm_weights(state_scale)
    rng = np.random.default_rng(seed)
    E = np.eye(N, lif.nz)
    best = (spectral_radius(model, K, Ki, timing), np.zeros((NU, N)))
    if L <= 0:
        return best
    for _ in range(restarts):
        G = rng.normal(size=(NU, N))  # G' = G diag(state_scale), the search variable
        G *= L / np.linalg.norm(G, 2)
        step = 0.2 * L
        for _ in range(iters):
            ev, Vr = np.linalg.eig(_closed(lif, G * w))
            i = int(np.argmax(np.abs(ev)))
            W = np.linalg.inv(Vr)  # rows: left eigenvectors with W Vr = I
            # d lambda = w dA x (w = W[i], x = Vr[:, i], w x = 1), so d|lambda|/dA_jk = Re(conj(lambda) w_j x_k) / |lambda|
            grad_A = np.real(np.conj(ev[i]) / abs(ev[i]) * np.outer(W[i], Vr[:, i]))
            grad = (lif.B.T @ grad_A @ E.T) * w
            G = G + step * grad / max(np.linalg.norm(grad), 1e-12)
            G *= L / max(np.linalg.norm(G, 2), 1e-12)
            step *= 0.97
        val = spectral_radius(model, K, Ki, timing, G * w)
        if val > best[0]:
            best = (val, G * w)
    return best


def small_gain_limit(model: QuadModel, K, Ki, timing: Timing, n_grid: int = 800,
                     state_scale: np.ndarray | None = None) -> tuple[float, float]:
    """(1 / peak gain, frequency of the peak [rad per period]) of the lifted hover loop from u_NN [N]
    to s [SI, or s / state_scale in the weighted norm]: max over the unit circle of sigma_max(E (e^{jw} I - A)^-1 B), on a log grid refined
    around its peak. With a quadratic V and |u_NN| <= L |s| the one-period decrease at the centre
    alone needs L below this (bounded-real lemma: the S-procedure with one constraint is lossless),
    so no schema-2 certificate of this gain can exceed it. 0 when the loop is unstable."""
    lif = lift(model, K, Ki, timing)
    if np.abs(np.linalg.eigvals(lif.A)).max() >= 1.0:
        return 0.0, 0.0
    E, I = norm_weights(state_scale)[:, None] * np.eye(N, lif.nz), np.eye(lif.nz)

    def gain(w: float) -> float:
        return float(np.linalg.svd(E @ np.linalg.solve(np.exp(1j * w) * I - lif.A, lif.B), compute_uv=False)[0])

    ws = np.logspace(-6, np.log10(np.pi), n_grid)
    g = np.array([gain(w) for w in ws])
    k = int(np.argmax(g))
    fine = np.linspace(ws[max(k - 1, 0)], ws[min(k + 1, n_grid - 1)], 201)
    gf = np.array([gain(w) for w in fine])
    j = int(np.argmax(gf))
    return 1.0 / float(gf[j]), float(fine[j])
