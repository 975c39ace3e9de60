"""The certified control law of one step (paper §III-A, §IV-A), and the map to motor commands.

    s = estimate - reference                       (12,) paper state order, yaw error wrapped
    u = hover + M^-1 (K s + K_i iota) + pi_NN(s)   (4,) rotor thrusts [N], vehicle motor order
    iota += h s[x, y, z, psi]                      integral action (LQI) when the vehicle has K_i
    thrust = clip(u, min_thrust_N, max_thrust_N)   the motor limits
    cmd = thrust curve^-1(thrust)                  (4,) normalised commands in [0, 1]
    controls[motor.output] = cmd                   (16,) actuator channels (HIL_ACTUATOR_CONTROLS)

The thrust curve is the vehicle's (rossgc_mav.core.actuators). No MAVLink here.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import INTEGRATED, N_INPUT, N_STATE
from rossgc_mav.core.actuators import N_CHANNELS
from rossgc_mav.flight.messages import ControlOutput

__all__ = ["Controller", "deviation"]

_YAW = 5


def deviation(estimate: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """s = estimate - reference (12,), yaw error wrapped to [-pi, pi)."""
    s = np.asarray(estimate, dtype=float) - np.asarray(reference, dtype=float)
    s[_YAW] = (s[_YAW] + np.pi) % (2 * np.pi) - np.pi
    return s


class Controller:
    """u = hover + M^-1 K s (+ pi_NN(s)), saturated and mapped to actuator channels.

    Parameters
    ----------
    model : QuadModel of the flown vehicle (allocation, hover thrust, limits).
    K : (4, 12) nominal gain, s -> [T - m g, tau_phi, tau_theta, tau_psi] [N, N m].
    policy : callable (12,) -> (4,) [N], or None for PD only.
    Ki : (4, 4) wrench per integrated [x, y, z, psi] error [N s/m, N m s/rad], or None: no integrators.
    period_s : the control period h [s] the integrator steps with (one step per sensor sample).

    Anti-windup: the integrator holds while a motor is at a thrust limit or the motors are off
    (:meth:`hold_integrator`); it is part of the certified state (schema-2 certificates).
    """

    def __init__(self, model: QuadModel, K: np.ndarray, policy: Callable[[np.ndarray], np.ndarray] | None = None,
                 Ki: np.ndarray | None = None, period_s: float | None = None):
        K = np.asarray(K, dtype=float)
        if K.shape != (N_INPUT, N_STATE):
            raise ValueError(f"nominal gain must have shape ({N_INPUT}, {N_STATE}), found {K.shape}")
        self.model = model
        self.vehicle = model.vehicle
        self.policy = policy
        self._G = model.M_inv @ K  # (4, 12): s -> thrust deviation [N]
        self._hover = model.hover_thrust.copy()
        self._lo, self._hi = self.vehicle.min_thrust_N, self.vehicle.max_thrust_N
        self._outputs = np.array([m.output for m in self.vehicle.motors])
        self._inv_max = 1.0 / self.vehicle.max_thrust_N
        self._quadratic = self.vehicle.thrust_curve == "quadratic"
        self._zero = np.zeros(N_INPUT)
        self._zero.setflags(write=False)
        self._Gi = None if Ki is None else model.M_inv @ np.asarray(Ki, dtype=float)  # iota -> thrust [N]
        if self._Gi is not None and self._Gi.shape != (N_INPUT, len(INTEGRATED)):
            raise ValueError(f"integral gain must have shape ({N_INPUT}, {len(INTEGRATED)}), found {np.shape(Ki)}")
        self._h = float(period_s if period_s is not None else self.vehicle.control_period_s)
        self._integrated = np.array(INTEGRATED)  # the state errors iota integrates
        self.iota = np.zeros(len(INTEGRATED))  # integrated [x, y, z, psi] error [m s, rad s]
        self._hold = False

    def hold_integrator(self, hold: bool) -> None:
        """Freeze (True) or release the integrator for the next steps (motors off, on the ground)."""
        self._hold = bool(hold)

    @property
    def has_policy(self) -> bool:
        return self.policy is not None

    def step(self, t_s: float, s: np.ndarray, use_nn: bool) -> ControlOutput:
        """One control step at time t_s [s] for the deviation s = :func:`deviation` (12,)."""
        u_pd = self._G @ s
        if self._Gi is not None:
            u_pd = u_pd + self._Gi @ self.iota
        u_nn = self._zero
        if use_nn and self.policy is not None:
            out = np.asarray(self.policy(s), dtype=float)
            if out.shape == (N_INPUT,) and math.isfinite(out.sum()):  # a broken output never reaches the motors
                u_nn = out
        u = self._hover + u_pd + u_nn
        if not math.isfinite(u.sum()):  # non-finite estimate: hold hover rather than send NaN
            u = self._hover.copy()
        thrust = np.minimum(np.maximum(u, self._lo), self._hi)
        cmd = thrust * self._inv_max  # command_from_thrust, inlined: thrust is already in [0, max]
        if self._quadratic:
            cmd = np.sqrt(cmd)
        controls = np.zeros(N_CHANNELS)
        controls[self._outputs] = cmd
        saturated = bool((u != thrust).any())
        if self._Gi is not None and not (saturated or self._hold) and math.isfinite(s.sum()):
            self.iota = self.iota + self._h * s[self._integrated]
        return ControlOutput(t_s=float(t_s), s=s, u_pd_N=u_pd, u_nn_N=u_nn, thrust_N=thrust, motor_cmd=cmd,
                             controls=controls, saturated=saturated)
