"""N copies of the §IV-C hover task stepped as one numpy array operation, implementing
stable-baselines3's VecEnv directly (no per-env Python objects), with auto-reset.

Same semantics as ``sim.env.QuadHoverEnv`` under ``TimeLimit``: everything task-specific
(reset distribution, Euler step, reward, safety box) is ``sim.env.HoverTask`` / ``reward``.
One numpy Generator drives all N envs (seeded from ``seed()``'s first seed), so a batched
run is reproducible but not sample-identical to N single envs.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import N_STATE, Vehicle, load_vehicle

from .env import EPISODE_STEPS, HoverTask, reward

__all__ = ["BatchedHoverEnv"]


class BatchedHoverEnv(VecEnv):
    def __init__(self, num_envs: int, vehicle: Vehicle | str | Path = DEFAULT_VEHICLE,
                 max_episode_steps: int = EPISODE_STEPS, task: HoverTask | None = None):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, found {num_envs}")
        if task is None:
            task = HoverTask.from_vehicle(vehicle if isinstance(vehicle, Vehicle) else load_vehicle(vehicle))
        self.task = task
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = None  # read by VecEnv.__init__ through get_attr
        super().__init__(num_envs, task.observation_space(), task.action_space())
        self.rng = np.random.default_rng()
        self.state = np.zeros((num_envs, N_STATE))
        self.reference = np.zeros((num_envs, N_STATE))
        self.steps = np.zeros(num_envs, dtype=np.int64)
        self._actions = np.zeros((num_envs, 4))

    def _reset_where(self, idx: np.ndarray) -> None:
        self.state[idx] = 0.0
        self.reference[idx] = self.task.sample_reference(self.rng, len(idx))
        self.steps[idx] = 0

    def _obs(self) -> np.ndarray:
        return (self.state - self.reference).astype(np.float32)

    def reset(self) -> np.ndarray:
        if self._seeds[0] is not None:
            self.rng = np.random.default_rng(self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        self._reset_where(np.arange(self.num_envs))
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=float).reshape(self.num_envs, -1)

    def step_wait(self):
        t = self.task
        alpha = t.sample_alpha(self.rng, self.num_envs)
        self.state = t.euler_step(self.state, self.reference, t.thrust_correction(self._actions), alpha)
        s = self.state - self.reference
        rewards = reward(s).astype(np.float32)
        terminated = t.outside(s)
        self.steps += 1
        truncated = (self.steps >= self.max_episode_steps) & ~terminated
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        obs = s.astype(np.float32)
        done_idx = np.flatnonzero(dones)
        if done_idx.size:
            for i in done_idx:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i])
            self._reset_where(done_idx)
            obs[done_idx] = self._obs()[done_idx]
        return obs, rewards, dones, infos

    def close(self) -> None:
        pass

    # The VecEnv attribute API: all envs share one task, so attributes are the batch's.
    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"BatchedHoverEnv has no per-env attributes to set ({attr_name})")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise AttributeError(f"BatchedHoverEnv has no per-env methods ({method_name})")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))
