"""The paper's experiments (§V) and their metrics, shared by ``rossgc fly`` (the service against the
built-in SITL) and tools/evaluate_policy.py (the same vehicle in the training env's model).

Scenarios: the step from a hover at the origin to :data:`STEP_TARGET_M` (§V-A) and the Table 6
S-trajectory through minimum snap (§V-B, :func:`s_trajectory`); the flown target is the
reference's next sample. Metrics: :func:`position_error_m`, :func:`rms` and
:func:`settling_time_s`, whose band is the usual control-engineering one: the position error
stays within :data:`SETTLING_BAND` = 2 % of the step size. The model-loop evaluation itself is
:func:`simulate_model` and :func:`model_metrics`.

Paper frame and state order throughout (x, y, z, φ, θ, ψ, ẋ, ẏ, ż, p, q, r; NWU, z up), SI units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rossgc_mav.artifacts.certificate import Certificate
from rossgc_mav.core.trajectory import TABLE6_TIMES_S, TABLE6_WAYPOINTS_M, Trajectory, min_snap
from rossgc_mav.core.vehicle import N_INPUT, N_STATE
from sim.env import HoverTask, reward

__all__ = ["STEP_TARGET_M", "STEP_SIZE_M", "SETTLING_BAND", "s_trajectory", "position_error_m", "rms",
           "settling_time_s", "ModelRun", "ModelMetrics", "simulate_model", "model_metrics"]

STEP_TARGET_M = (1.4, 0.0, 0.0)  # §V-A step target [m], from a hover at the origin
STEP_SIZE_M = float(np.linalg.norm(STEP_TARGET_M))  # [m]
SETTLING_BAND = 0.02  # settling band, fraction of the step size (the standard 2 % criterion)


def s_trajectory(time_scale: float = 1.0) -> Trajectory:
    """The Table 6 S-trajectory: minimum snap through its five waypoints (all at z = 0).

    Parameters
    ----------
    time_scale : float
        Factor on the Table 6 times (1: the paper's 18 s; below 1 the same path, faster).

    Returns
    -------
    Trajectory
        Position [m] against time [s], at rest at the first and the last waypoint.
    """
    return min_snap(TABLE6_WAYPOINTS_M, TABLE6_TIMES_S * time_scale)


def position_error_m(position_m: np.ndarray, reference_m: np.ndarray) -> np.ndarray:
    """Distance ||p_ref - p|| [m] per sample.

    Parameters
    ----------
    position_m, reference_m : (n, 3) array
        Flown and reference positions [m]; a (3,) reference is the same at every sample.

    Returns
    -------
    (n,) array
        Position error [m].
    """
    return np.linalg.norm(np.asarray(reference_m) - np.asarray(position_m), axis=-1)


def rms(values: np.ndarray) -> float:
    """Root mean square of ``values`` (n,), in their unit."""
    return float(np.sqrt(np.mean(np.square(values))))


def settling_time_s(t_s: np.ndarray, error_m: np.ndarray, step_size_m: float) -> float:
    """Settling time: the first sample time from which the error stays within the 2 % band
    (``SETTLING_BAND * step_size_m``) to the end of the run.

    Parameters
    ----------
    t_s : (n,) array
        Sample times [s] since the start of the run.
    error_m : (n,) array
        Position error [m] at those times.
    step_size_m : float
        Size of the step [m].

    Returns
    -------
    float
        Settling time [s]: 0 if the error never leaves the band, nan if it is outside at the
        last sample (not settled).
    """
    outside = np.flatnonzero(np.asarray(error_m) > SETTLING_BAND * step_size_m)
    if outside.size == 0:
        return 0.0
    return float(t_s[outside[-1] + 1]) if outside[-1] + 1 < len(t_s) else math.nan


@dataclass(frozen=True)
class ModelRun:
    """One model-loop flight, sample k taken after Euler step k.

    Attributes
    ----------
    t_s : (n,) array
        Time after each step [s].
    state : (n, 12) array
        State after each step (paper order, SI units).
    ref_pos_m : (n, 3) array
        Reference position at ``t_s`` [m] (error metrics).
    target : (n, 12) array
        Target the controller tracked during the step.
    u_nominal_N : (n, 4) array
        Nominal rotor thrusts hover + M⁻¹K s [N].
    u_nn_N : (n, 4) array
        NN correction u_NN [N].
    """

    t_s: np.ndarray
    state: np.ndarray
    ref_pos_m: np.ndarray
    target: np.ndarray
    u_nominal_N: np.ndarray
    u_nn_N: np.ndarray


@dataclass(frozen=True)
class ModelMetrics:
    """Metrics of one :class:`ModelRun`.

    Attributes
    ----------
    settling_s : float
        :func:`settling_time_s` [s]; nan for a trajectory or when not settled.
    rms_error_m, max_error_m : float
        RMS and maximum of :func:`position_error_m` [m].
    effort_N : float
        RMS of ||u - u_hover|| [N].
    inside_level_set : float
        Fraction of samples with V(s) = sᵀPs <= level, s = state - target; nan without a certificate.
    reward_return : float
        Sum of the §IV-C reward (sim.env.reward).
    """

    settling_s: float
    rms_error_m: float
    max_error_m: float
    effort_N: float
    inside_level_set: float
    reward_return: float


def simulate_model(task: HoverTask, controller: Callable[[np.ndarray], np.ndarray] | None,
                   target_fn: Callable[[float], np.ndarray], ref_fn: Callable[[float], np.ndarray],
                   duration_s: float, seed: int) -> ModelRun:
    """Fly u = hover + M⁻¹K s + controller(s), s = state - target, from rest at the origin with the
    training env's explicit-Euler step and α drawn uniformly in the vehicle's box every step.

    Parameters
    ----------
    task : sim.env.HoverTask
        Model, nominal gain K and Euler step ``dt_s`` [s].
    controller : callable or None
        s (12,) -> u_NN (4,) [N]; None flies the nominal law alone.
    target_fn, ref_fn : callable
        t [s] -> target position (3,) [m] at the start of a step, and reference position (3,) [m]
        at the sample time after it.
    duration_s : float
        Flight time [s], rounded to whole steps.
    seed : int
        Seed of the α sequence (the same for every controller).

    Returns
    -------
    ModelRun
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration_s / task.dt_s))
    state = np.zeros(N_STATE)
    out = {k: np.empty((n, d)) for k, d in (("state", N_STATE), ("ref", 3), ("target", N_STATE), ("u0", N_INPUT), ("unn", N_INPUT))}
    t = np.arange(1, n + 1) * task.dt_s
    for k in range(n):
        target = np.zeros(N_STATE)
        target[0:3] = target_fn(k * task.dt_s)
        s = state - target
        u_nn = np.zeros(N_INPUT) if controller is None else np.asarray(controller(s), dtype=float)
        alpha = task.sample_alpha(rng, 1)[0]
        out["u0"][k] = task.model.nominal_thrusts(s, task.K)
        out["unn"][k] = u_nn
        out["target"][k] = target
        state = task.euler_step(state, target, u_nn, alpha)
        out["state"][k] = state
        out["ref"][k] = ref_fn(t[k])
    return ModelRun(t, out["state"], out["ref"], out["target"], out["u0"], out["unn"])


def model_metrics(task: HoverTask, run: ModelRun, certificate: Certificate | None,
                  step_size_m: float | None) -> ModelMetrics:
    """The :class:`ModelMetrics` of ``run``.

    Parameters
    ----------
    task : sim.env.HoverTask
        The task that flew it (hover thrust [N]).
    run : ModelRun
    certificate : Certificate or None
        For the level-set fraction.
    step_size_m : float or None
        Step size [m] for the settling time; None for a trajectory (no settling time).
    """
    err = position_error_m(run.state[:, 0:3], run.ref_pos_m)
    settling = settling_time_s(run.t_s, err, step_size_m) if step_size_m else math.nan
    u = run.u_nominal_N + run.u_nn_N
    effort = float(np.sqrt(np.mean(np.sum((u - task.model.hover_thrust) ** 2, axis=1))))
    s = run.state - run.target
    inside = math.nan if certificate is None else float(np.mean(certificate.lyapunov(s) <= certificate.level))
    return ModelMetrics(settling, rms(err), float(err.max()), effort, inside, float(np.sum(reward(s))))
