"""Training environment of paper §IV-C: the nominally controlled quadcopter of eq. (10), the NN
adding rotor-thrust corrections u_NN [N].

One task definition, :class:`HoverTask`, holds everything the single env (:class:`QuadHoverEnv`,
Gymnasium) and the batched one (``sim.batched_env``) share: the reset distribution, the
explicit-Euler step of ``QuadModel.closed_loop`` with the vehicle's nominal gain K, the reward
and the safety box. All its methods are vectorised over a leading batch dimension.

Observation: s = state - reference (12,), paper state order and frame (NWU, FLU), SI units; the
reference is a hover point (x_d, y_d, z_d, psi_d = 0, zero attitude and rates). This is the
input the flown policy sees. Action: a in [-1, 1]^4 (float32), u_NN = action_scale_N * a [N]
per rotor, in the vehicle file's motor order.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import TimeLimit

from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import N_INPUT, N_STATE, Vehicle, load_vehicle

__all__ = ["HoverTask", "QuadHoverEnv", "make_env", "reward", "SAFETY_BOX", "DT_S", "EPISODE_STEPS",
           "ACTION_SCALE_N", "REF_RADIUS_M", "NEAR_THRESHOLD_M"]

DT_S = 0.01  # explicit-Euler step [s] (paper: "first-order integration")
EPISODE_STEPS = 1000  # 10 s episodes (TimeLimit truncation)
ACTION_SCALE_N = 2.0  # u_NN [N] per rotor at |action| = 1 (hover thrust is 3.68 N for the Iris)
REF_RADIUS_M = 2.0  # reference drawn uniformly in the ball of this radius around the origin
NEAR_THRESHOLD_M = 0.3  # reward switches branch at ||p_e|| = 0.3 m
# Episode terminates once |s_i| exceeds this (per group: position m, angles rad, velocity m/s,
# body rates rad/s): far outside every certified box, where the model is no longer meaningful.
SAFETY_BOX = np.repeat([4.0, 1.0, 5.0, 6.0], 3)


def reward(s: np.ndarray) -> np.ndarray:
    """Reward of §IV-C for s = state - reference (..., 12): with p_e = -s[0:3], psi_e = -s[5],
    nu = s[9:12] (the reference has zero rates),
      0.8 r_pos + 0.2 r_psi             if ||p_e|| > 0.3 m
      0.6 r_pos + 0.2 r_psi + 0.2 r_nu  otherwise,
    r_pos = exp(-2 ||p_e||), r_psi = exp(-|psi_e|), r_nu = exp(-2 ||nu||)."""
    s = np.asarray(s, dtype=float)
    pe = np.linalg.norm(s[..., 0:3], axis=-1)
    r_pos = np.exp(-2.0 * pe)
    r_psi = np.exp(-np.abs(s[..., 5]))
    r_nu = np.exp(-2.0 * np.linalg.norm(s[..., 9:12], axis=-1))
    return np.where(pe > NEAR_THRESHOLD_M, 0.8 * r_pos + 0.2 * r_psi, 0.6 * r_pos + 0.2 * r_psi + 0.2 * r_nu)


@dataclass(frozen=True, eq=False)
class HoverTask:
    """The model, gain and constants of the training task (vectorised helpers)."""

    model: QuadModel
    K: np.ndarray  # (4, 12) nominal gain
    dt_s: float = DT_S
    action_scale_N: float = ACTION_SCALE_N
    ref_radius_m: float = REF_RADIUS_M
    safety_box: np.ndarray = field(default_factory=lambda: SAFETY_BOX.copy())

    @classmethod
    def from_vehicle(cls, vehicle: Vehicle, **kw) -> "HoverTask":
        return cls(QuadModel.from_vehicle(vehicle), nominal_gain(vehicle), **kw)

    @property
    def alpha_lower(self) -> np.ndarray:
        return np.asarray(self.model.vehicle.alpha_lower, dtype=float)

    @property
    def alpha_upper(self) -> np.ndarray:
        return np.asarray(self.model.vehicle.alpha_upper, dtype=float)

    def sample_reference(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 12) hover references, position uniform in the ball of radius ref_radius_m [m]."""
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        r = self.ref_radius_m * rng.random(n) ** (1.0 / 3.0)  # uniform in volume
        ref = np.zeros((n, N_STATE))
        ref[:, 0:3] = d * r[:, None]
        return ref

    def sample_alpha(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 4) parameter variation, uniform in the vehicle's alpha box (drawn every step)."""
        return rng.uniform(self.alpha_lower, self.alpha_upper, size=(n, N_INPUT))

    def thrust_correction(self, action: np.ndarray) -> np.ndarray:
        """u_NN [N] from the normalised action (clipped to [-1, 1])."""
        return self.action_scale_N * np.clip(np.asarray(action, dtype=float), -1.0, 1.0)

    def euler_step(self, state: np.ndarray, reference: np.ndarray, u_nn: np.ndarray,
                   alpha: np.ndarray) -> np.ndarray:
        """Next state after dt_s under u = hover + M^-1 K (state - reference) + u_nn [N].
        f of eq. (10) does not depend on position, so s_dot = closed_loop(state - reference) is
        also the state's derivative when the reference has zero attitude and velocity."""
        return state + self.dt_s * self.model.closed_loop(state - reference, self.K, u_nn, alpha)

    def outside(self, s: np.ndarray) -> np.ndarray:
        """True where s (..., 12) has left the safety box (or is not finite)."""
        s = np.asarray(s)
        return ~np.all(np.abs(s) <= self.safety_box, axis=-1)

    @staticmethod
    def observation_space() -> gym.spaces.Box:
        # Unbounded: the terminating observation lies outside the safety box, and how far one
        # Euler step can carry it there depends on the vehicle's gain K.
        return gym.spaces.Box(-np.inf, np.inf, shape=(N_STATE,), dtype=np.float32)

    @staticmethod
    def action_space() -> gym.spaces.Box:
        return gym.spaces.Box(-1.0, 1.0, shape=(N_INPUT,), dtype=np.float32)


class QuadHoverEnv(gym.Env):
    """Single hover-to-reference episode: start at rest at the origin, reference within 2 m.
    Use :func:`make_env` for the TimeLimit-wrapped version (EPISODE_STEPS)."""

    metadata = {"render_modes": []}

    def __init__(self, vehicle: Vehicle | str | Path = DEFAULT_VEHICLE, task: HoverTask | None = None):
        if task is None:
            v = vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle)
            task = HoverTask.from_vehicle(v)
        self.task = task
        self.observation_space = task.observation_space()
        self.action_space = task.action_space()
        self.state = np.zeros(N_STATE)
        self.reference = np.zeros(N_STATE)

    def _obs(self) -> np.ndarray:
        return (self.state - self.reference).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = np.zeros(N_STATE)
        if options and "reference" in options:
            ref = np.zeros(N_STATE)
            ref[0:3] = np.asarray(options["reference"], dtype=float)
            self.reference = ref
        else:
            self.reference = self.task.sample_reference(self.np_random, 1)[0]
        return self._obs(), {"reference": self.reference.copy()}

    def step(self, action):
        t = self.task
        u_nn = t.thrust_correction(action)
        alpha = t.sample_alpha(self.np_random, 1)[0]
        self.state = t.euler_step(self.state, self.reference, u_nn, alpha)
        s = self.state - self.reference
        terminated = bool(t.outside(s))
        r = float(reward(s))
        return self._obs(), r, terminated, False, {"alpha": alpha}


def make_env(vehicle: Vehicle | str | Path = DEFAULT_VEHICLE, max_episode_steps: int = EPISODE_STEPS) -> gym.Env:
    """QuadHoverEnv truncated by TimeLimit after max_episode_steps steps (10 s by default)."""
    return TimeLimit(QuadHoverEnv(vehicle), max_episode_steps=max_episode_steps)
