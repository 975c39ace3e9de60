"""The actuators: the thrust curve between rotor thrust [N] and normalised motor command [0, 1], and the
actuator channel count of HIL_ACTUATOR_CONTROLS. Thrust curves (vehicle file
``motor_limits.thrust_curve``): "quadratic" thrust = max_thrust cmd^2, "linear" thrust = max_thrust cmd.
The service's controller, the SITL plant and the ArduPilot link all use these."""
from __future__ import annotations

import numpy as np

from rossgc_mav.core.vehicle import Vehicle

__all__ = ["N_CHANNELS", "command_from_thrust", "thrust_from_command"]


N_CHANNELS = 16  # HIL_ACTUATOR_CONTROLS.controls


def command_from_thrust(vehicle: Vehicle, thrust_N: np.ndarray) -> np.ndarray:
    """Normalised command in [0, 1] for rotor thrust [N] (inverse of the vehicle's thrust curve)."""
    x = np.clip(np.asarray(thrust_N, dtype=float) / vehicle.max_thrust_N, 0.0, 1.0)
    return np.sqrt(x) if vehicle.thrust_curve == "quadratic" else x


def thrust_from_command(vehicle: Vehicle, cmd: np.ndarray) -> np.ndarray:
    """Rotor thrust [N] for normalised command(s) in [0, 1] (the vehicle's thrust curve)."""
    c = np.clip(np.asarray(cmd, dtype=float), 0.0, 1.0)
    return vehicle.max_thrust_N * (c * c if vehicle.thrust_curve == "quadratic" else c)
