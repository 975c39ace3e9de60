"""The SITL plant: the nonlinear 6-DoF model of rossgc_mav/model.py (QuadModel.f) integrated at a
fixed physics rate, with motor curve, first-order motor lag, thrust/torque variation alpha and a
flat ground.

Frames and state as everywhere in the project: paper frame (world NWU z up, body FLU), state
x y z phi theta psi vx vy vz p q r. Rotor commands are normalised [0, 1] per actuator output
channel (vehicle.motors[i].output); thrusts [N] are in the vehicle file's motor order.

Integration (one physics step of dt = 1 / rate_hz):
  1. alpha for the step: drawn uniformly in [alpha.lower, alpha.upper] (random), fixed, or zero;
  2. motor thrusts relax towards their targets, exact first-order lag T += (T* - T)(1 - e^(-dt/tau));
  3. classic RK4 of QuadModel.f(s, T, alpha) with T, alpha and the wind held over the step; the
     wind (sim/wind.py, world NWU, held over each advance call) enters through the linear drag,
     which acts on the air-relative velocity: + D / m * wind;
  4. ground contact, one of
     rigid (default, the ideal plant): below the ground plane the body is put on it, level (yaw
       kept), at rest; a landed body stays put until the model's vertical acceleration is
       positive (take-off). The stop is not a force: truth.accel_m_s2 is the model's (free-flight)
       acceleration at the end of the step, zero while landed;
     compliant (GroundContact, sim/contact.py): spring-damper feet with friction add their force
       and torque in every RK4 stage, so the body can rock and tip; truth.accel_m_s2 is the mean
       acceleration over the last advance call, (v_end - v_start) / its duration: the velocity
       change an IMU integrates, touch-down deceleration and ground reaction included.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rossgc_mav.core.actuators import thrust_from_command
from rossgc_mav.core.model import QuadModel, eq10
from rossgc_mav.core.vehicle import N_INPUT, N_STATE, Vehicle

from .contact import GroundContact, contact_force
from .wind import Wind

__all__ = ["AlphaSpec", "Plant", "TruthLog", "TruthState", "MIN_PHYSICS_RATE_HZ"]

MIN_PHYSICS_RATE_HZ = 500.0


@dataclass(frozen=True)
class AlphaSpec:
    """How the plant chooses alpha (paper Table 3) each physics step."""

    mode: str = "off"  # "random" (uniform in the vehicle's box per step), "fixed", "off" (zero)
    value: tuple[float, float, float, float] | None = None  # for "fixed"

    def __post_init__(self):
        if self.mode not in ("random", "fixed", "off"):
            raise ValueError(f"alpha mode must be random, fixed or off, found {self.mode!r}")
        if (self.mode == "fixed") != (self.value is not None):
            raise ValueError("alpha: a value is given exactly when the mode is fixed")
        if self.value is not None and (len(self.value) != N_INPUT or not all(map(math.isfinite, self.value))):
            raise ValueError(f"alpha: fixed value must be {N_INPUT} finite numbers, found {self.value!r}")

    @classmethod
    def parse(cls, text: str) -> "AlphaSpec":
        """``random``, ``off`` or ``fixed:a,b,c,d`` (the command-line form)."""
        if text in ("random", "off"):
            return cls(text)
        if text.startswith("fixed:"):
            try:
                vals = tuple(float(x) for x in text[len("fixed:"):].split(","))
            except ValueError:
                raise ValueError(f"alpha: cannot read numbers in {text!r} (expected fixed:a,b,c,d)") from None
            return cls("fixed", vals)
        raise ValueError(f"alpha: expected random, off or fixed:a,b,c,d, found {text!r}")


@dataclass(frozen=True)
class TruthState:
    """Snapshot of the plant (paper frame). Arrays are read-only copies."""

    time_s: float  # simulated time
    state: np.ndarray  # (12,) x y z [m] phi theta psi [rad] vx vy vz [m/s, world] p q r [rad/s, body]
    thrusts_N: np.ndarray  # (4,) actual rotor thrusts, vehicle motor order
    alpha: np.ndarray  # (4,) variation used in the last physics step
    accel_m_s2: np.ndarray  # (3,) linear acceleration [m/s^2], world NWU (module docstring, step 4)
    landed: bool


@dataclass(frozen=True)
class TruthLog:
    """Plant truth over time (paper frame): a simulator's history, stacked."""

    time_s: np.ndarray  # (N,)
    state: np.ndarray  # (N, 12)
    thrusts_N: np.ndarray  # (N, 4)
    alpha: np.ndarray  # (N, 4)

    @classmethod
    def of(cls, rows) -> "TruthLog":
        """Stacked from TruthState rows."""
        return cls(time_s=np.array([r.time_s for r in rows]), state=np.array([r.state for r in rows]),
                   thrusts_N=np.array([r.thrusts_N for r in rows]), alpha=np.array([r.alpha for r in rows]))


@njit(cache=True, inline="always")
def _derivative(s, w, par, wind, ground_z, feet, cpar, out):
    """out = s_dot: eq. (10) for body wrench w, plus the drag of the wind (3,) [m/s, world NWU]
    and the contact of the feet (n, 3) [m, body FLU] with the ground plane z = ground_z
    (sim/contact.py). wind None: still air; feet (and cpar) None: no compliant ground (the rigid
    one is _integrate's). None is a compile-time branch: the ideal plant compiles to bare eq. (10).
    Returns the contact's normal force [N]."""
    eq10(s, w, par, out)
    if wind is not None:
        m = par[0]
        out[6] += par[5] / m * wind[0]
        out[7] += par[6] / m * wind[1]
        out[8] += par[7] / m * wind[2]
    if feet is not None and s[2] - ground_z <= cpar[4]:  # a foot may reach the ground: no call when not
        return contact_force(s, par, ground_z, feet, cpar, out)
    return 0.0


@njit(cache=True)
def _integrate(s, thrust, target, lag_keep, alphas, thrust_deviation, M, hover_w, par, h, ground_z, landed,
               wind, feet, cpar):
    """alphas.shape[0] physics steps (module docstring, steps 2-4) on s (12,) and thrust (4,) in
    place; ground_z = NaN: no ground; wind, feet, cpar as in _derivative (feet None: rigid ground).
    Returns whether the body is landed (rigid) or touches the ground (compliant) after the last step."""
    w, k1, k2, k3, k4, tmp = np.empty(4), np.empty(12), np.empty(12), np.empty(12), np.empty(12), np.empty(12)
    for i in range(alphas.shape[0]):
        for j in range(4):
            thrust[j] = target[j] + (thrust[j] - target[j]) * lag_keep
        for r in range(4):  # QuadModel.effective_wrench of M thrust
            mu = M[r, 0] * thrust[0] + M[r, 1] * thrust[1] + M[r, 2] * thrust[2] + M[r, 3] * thrust[3]
            w[r] = hover_w[r] + (1.0 + alphas[i, r]) * (mu - hover_w[r]) if thrust_deviation else (1.0 + alphas[i, r]) * mu
        _derivative(s, w, par, wind, ground_z, feet, cpar, k1)
        if feet is None and landed:
            if k1[8] <= 0.0:  # thrust does not lift the weight: stay put
                continue
            landed = False
        for j in range(12):
            tmp[j] = s[j] + 0.5 * h * k1[j]
        _derivative(tmp, w, par, wind, ground_z, feet, cpar, k2)
        for j in range(12):
            tmp[j] = s[j] + 0.5 * h * k2[j]
        _derivative(tmp, w, par, wind, ground_z, feet, cpar, k3)
        for j in range(12):
            tmp[j] = s[j] + h * k3[j]
        _derivative(tmp, w, par, wind, ground_z, feet, cpar, k4)
        for j in range(12):
            s[j] += (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        if feet is None and s[2] < ground_z:  # False for NaN
            landed = True
            for j in range(12):  # on the ground plane, level, at rest, x y and yaw kept
                if j != 0 and j != 1 and j != 5:
                    s[j] = 0.0
            s[2] = ground_z
    if feet is not None:
        landed = contact_force(s, par, ground_z, feet, cpar, tmp) > 0.0
    return landed


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


class Plant:
    """Fixed-rate RK4 integration of QuadModel.f for one vehicle."""

    def __init__(self, vehicle: Vehicle, *, rate_hz: float = 1000.0, alpha: AlphaSpec = AlphaSpec(),
                 alpha_model: str | None = None, motor_lag: bool = True, ground_z_m: float | None = 0.0,
                 initial_state=None, initial_thrusts_N=None, rng: np.random.Generator | None = None,
                 wind: Wind | None = None, contact: GroundContact | None = None):
        if not rate_hz >= MIN_PHYSICS_RATE_HZ:
            raise ValueError(f"physics rate {rate_hz} Hz is below the minimum {MIN_PHYSICS_RATE_HZ} Hz")
        if alpha_model not in (None, "thrust_deviation", "total"):
            raise ValueError(f"alpha model must be thrust_deviation or total, found {alpha_model!r}")
        self.vehicle = vehicle
        self.model = QuadModel.from_vehicle(vehicle)
        self.dt_s = 1.0 / rate_hz
        self.alpha_spec = alpha
        self.alpha_model = alpha_model or vehicle.alpha_model
        self._alpha_lo = np.asarray(vehicle.alpha_lower, dtype=float)
        self._alpha_hi = np.asarray(vehicle.alpha_upper, dtype=float)
        self._alpha = np.array(alpha.value if alpha.mode == "fixed" else np.zeros(N_INPUT), dtype=float)
        tau = vehicle.motor_time_constant_s
        self._lag_keep = math.exp(-self.dt_s / tau) if (motor_lag and tau > 0) else 0.0
        self.ground_z_m = ground_z_m
        self.wind = wind
        self._wind_now = np.zeros(3) if wind is not None else None  # [m/s, world NWU] held over the last advance
        self.contact = contact if ground_z_m is not None else None  # no ground: nothing to touch
        self._feet = self.contact.feet_body_flu_m(vehicle) if self.contact else None
        self._cpar = self.contact.kernel_params(vehicle) if self.contact else None
        self._rng = rng if rng is not None else np.random.default_rng()
        self._outputs = np.array([m.output for m in vehicle.motors])
        s = np.zeros(N_STATE) if initial_state is None else np.array(initial_state, dtype=float)
        if s.shape != (N_STATE,) or not np.all(np.isfinite(s)):
            raise ValueError(f"initial state must be {N_STATE} finite numbers (x y z phi theta psi vx vy vz p q r)")
        sink = self._cpar[4] if self.contact else 0.0  # a compliant ground may hold a body sunk into it
        if ground_z_m is not None and s[2] < ground_z_m - sink:
            raise ValueError(f"initial z = {s[2]} m is below the ground plane z = {ground_z_m} m")
        self._s = s
        self._thrust = np.zeros(N_INPUT) if initial_thrusts_N is None else np.array(initial_thrusts_N, float)
        if self._thrust.shape != (N_INPUT,) or not np.all(np.isfinite(self._thrust)):
            raise ValueError(f"initial thrusts must be {N_INPUT} finite numbers [N]")
        self._target = self._thrust.copy()
        self._steps = 0
        self._landed = ground_z_m is not None and s[2] <= ground_z_m
        self._accel: np.ndarray | None = None
        self.advance(0)  # load the compiled kernels now, not in the first (timed) physics period
        self._model_accel()
        if self._landed and self.contact is None:
            self._settle_on_ground()

    # --- inputs -------------------------------------------------------------------------------
    def set_controls(self, controls) -> None:
        """Normalised commands [0, 1] indexed by actuator output channel (e.g. the 16
        HIL_ACTUATOR_CONTROLS.controls); each motor reads its vehicle.motors[i].output entry,
        clipped to [0, 1] (NaN = off) and mapped by the vehicle's thrust curve."""
        c = np.asarray(controls, dtype=float).ravel()
        if c.size <= self._outputs.max():
            raise ValueError(f"controls has {c.size} channels; the vehicle uses output {self._outputs.max()}")
        sel = c[self._outputs]
        sel[np.isnan(sel)] = 0.0
        self._target = thrust_from_command(self.vehicle, sel)

    def set_thrust_targets(self, thrusts_N) -> None:
        """Rotor thrust targets [N] in motor order, clipped to [0, max_thrust_N]."""
        t = np.asarray(thrusts_N, dtype=float)
        if t.shape != (N_INPUT,) or not np.all(np.isfinite(t)):
            raise ValueError(f"thrust targets must be {N_INPUT} finite numbers [N]")
        self._target = np.clip(t, 0.0, self.vehicle.max_thrust_N)

    def stop_motors(self) -> None:
        """Zero thrust targets (disarmed)."""
        self._target = np.zeros(N_INPUT)

    # --- stepping -----------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        return self._steps * self.dt_s

    @property
    def steps(self) -> int:
        return self._steps

    def step(self) -> None:
        """Advance one physics step (see the module docstring for the scheme)."""
        self.advance(1)

    def advance(self, n_steps: int) -> None:
        """Advance n_steps physics steps (one compiled call; alpha drawn per step)."""
        if n_steps < 0:
            raise ValueError(f"cannot advance {n_steps} steps")
        if self.alpha_spec.mode == "random" and n_steps:
            alphas = self._rng.uniform(self._alpha_lo, self._alpha_hi, size=(n_steps, N_INPUT))
            self._alpha = alphas[-1]
        else:
            alphas = np.tile(self._alpha, (n_steps, 1))
        if self.wind is not None and n_steps:
            self._wind_now = self.wind.advance(n_steps * self.dt_s)
        m = self.model
        v0 = self._s[6:9].copy() if self.contact is not None else None
        self._landed = _integrate(self._s, self._thrust, self._target, self._lag_keep, alphas,
                                  self.alpha_model == "thrust_deviation", m.M, m.hover_wrench, m.params, self.dt_s,
                                  self._ground(), self._landed, self._wind_now, self._feet, self._cpar)
        if self.contact is not None:  # the velocity change over the call; none yet: derived in truth()
            self._accel = (self._s[6:9] - v0) / (n_steps * self.dt_s) if n_steps else None
        else:
            self._accel = np.zeros(3) if self._landed else None  # else derived lazily in truth()
        self._steps += n_steps

    def truth(self) -> TruthState:
        if self._accel is None:
            self._accel = self._model_accel()
        return TruthState(time_s=self.time_s, state=_frozen(self._s), thrusts_N=_frozen(self._thrust),
                          alpha=_frozen(self._alpha), accel_m_s2=_frozen(self._accel), landed=self._landed)

    # --- internals ----------------------------------------------------------------------------
    def _model_accel(self) -> np.ndarray:
        """(3,) the model's linear acceleration [m/s^2, world NWU] now: wind and contact included."""
        sdot = np.empty(N_STATE)
        _derivative(self._s, self._wrench(), self.model.params, self._wind_now, self._ground(), self._feet,
                    self._cpar, sdot)
        return sdot[6:9]

    def _ground(self) -> float:
        """The ground plane's z [m] for the kernels; NaN: no ground."""
        return math.nan if self.ground_z_m is None else float(self.ground_z_m)

    def _wrench(self) -> np.ndarray:
        """Wrench on the body: QuadModel.f's own M u and alpha model, for the actual thrusts."""
        return self.model.effective_wrench(self._thrust @ self.model.M.T, self._alpha, self.alpha_model)

    def _settle_on_ground(self) -> None:
        s = np.zeros(N_STATE)
        s[0:2] = self._s[0:2]
        s[2] = self.ground_z_m
        s[5] = self._s[5]
        self._s = s
        self._accel = np.zeros(3)
