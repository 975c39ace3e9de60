"""The certified control law of one step (paper §III-A, §IV-A), and the map to motor commands.

    s = estimate - reference                       (12,) paper state order, yaw error wrapped
    u = hover + M^-1 (K s + K_i iota) + pi_NN(s)   (4,) rotor thrusts [N], vehicle motor order
    iota += h s[x, y, z, psi]                      integral action (LQI) when the vehicle has K_i
    thrust = clip(u, min_thrust_N, max_thrust_N)   the motor limits
    cmd = thrust curve^-1(thrust)                  (4,) normalised commands in [0, 1]
    controls[motor.output] = cmd                   (16,) actuator channels (HIL_ACTUATOR_CONTROLS)

The thrust curve is the vehicle's (rossgc_mav.core.actuators). No MAVLink here.

Without an estimate to fly on, the command is the descent (:meth:`Controller.descend`): every
rotor at DESCEND_FRACTION of its hover thrust, no feedback (PX4's Descend without a valid vertical
velocity also flies a fixed thrust below hover, a "crash landing"). :meth:`Controller.step` gives it
for a non-finite u (a non-finite estimate or reference); ControlLoop decides when to send it and when
to send zero thrust instead (on the ground).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import INTEGRATED, N_INPUT, N_STATE
from rossgc_mav.core.actuators import N_CHANNELS
from rossgc_mav.flight.messages import ControlOutput

__all__ = ["DESCEND_FRACTION", "Controller", "deviation"]

_YAW = 5
_HORIZONTAL = ((0, 1), (6, 7))  # the (x, y) position and velocity index pairs
# Descent without an estimate: each rotor's thrust as a fraction of its hover thrust. The vertical
# acceleration is then -(1 - DESCEND_FRACTION) g (about -1 m/s^2 for the modelled thrust), down as
# long as the real thrust is within 10 % of the model's (iris: alpha +-5 %), and the rotors keep
# their hover balance (no torque from the command). PX4's Descend accelerates at -0.15 m/s^2
# (FlightTaskDescend); a larger margin here, as the hover thrust is the model's, not a learnt one.
DESCEND_FRACTION = 0.9


def deviation(estimate: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """s = estimate - reference (12,) in the reference's heading frame: the horizontal position and
    velocity errors rotated by -psi_ref, the yaw error wrapped to [-pi, pi). The model is symmetric
    about the vertical axis (eq. (10): yaw enters only through the rotation, drag is isotropic), so
    the loop in these coordinates is the loop at psi_ref = 0 where K, the policy and the certificate
    were made; in world axes a gain made at yaw 0 mixes roll and pitch up at other headings (a 90 deg
    yaw step flipped the vehicle)."""
    ref = np.asarray(reference, dtype=float)
    s = np.asarray(estimate, dtype=float) - ref
    s[_YAW] = (s[_YAW] + np.pi) % (2 * np.pi) - np.pi
    c, sn = math.cos(ref[_YAW]), math.sin(ref[_YAW])
    for i, j in _HORIZONTAL:  # (x, y) and (vx, vy): world -> heading axes
        s[i], s[j] = c * s[i] + sn * s[j], -sn * s[i] + c * s[j]
    return s


def heading_rotation(yaw_rad: float) -> np.ndarray:
    """(3, 3) world -> heading axes for a reference yaw [rad] (what :func:`deviation` applies to
    position and velocity errors)."""
    c, sn = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, sn, 0.0], [-sn, c, 0.0], [0.0, 0.0, 1.0]])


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
        if not math.isfinite(u.sum()):  # non-finite estimate (or reference): descend, never send NaN
            return self.descend(t_s, s, u_pd, u_nn)
        out = self._command(t_s, s, u_pd, u_nn, u)
        if self._Gi is not None and not (out.saturated or self._hold) and math.isfinite(s.sum()):
            self.iota = self.iota + self._h * s[self._integrated]
        return out

    def descend(self, t_s: float, s: np.ndarray, u_pd: np.ndarray | None = None,
                u_nn: np.ndarray | None = None) -> ControlOutput:
        """The descent without an estimate at t_s [s] (module docstring): each rotor at
        DESCEND_FRACTION of its hover thrust [N], whatever s; the integrator is left as it is.
        u_pd, u_nn: what the feedback computed, for the record (default zeros)."""
        zero = self._zero
        return self._command(t_s, s, zero if u_pd is None else u_pd, zero if u_nn is None else u_nn,
                             DESCEND_FRACTION * self._hover)

    def _command(self, t_s: float, s: np.ndarray, u_pd: np.ndarray, u_nn: np.ndarray, u: np.ndarray) -> ControlOutput:
        """Rotor thrusts u (4,) [N] clipped to the motor limits, through the thrust curve, on the channels."""
        thrust = np.minimum(np.maximum(u, self._lo), self._hi)
        cmd = thrust * self._inv_max  # command_from_thrust, inlined: thrust is already in [0, max]
        if self._quadratic:
            cmd = np.sqrt(cmd)
        controls = np.zeros(N_CHANNELS)
        controls[self._outputs] = cmd
        return ControlOutput(t_s=float(t_s), s=s, u_pd_N=u_pd, u_nn_N=u_nn, thrust_N=thrust, motor_cmd=cmd,
                             controls=controls, saturated=bool((u != thrust).any()))
