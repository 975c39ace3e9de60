"""A simulated flight battery: what a PX4 power module would report (pack voltage, current, charge
used, remaining charge) for the rotor thrusts the service sends. The ground-station face reports it in
SYS_STATUS and BATTERY_STATUS, and its battery failsafe (rossgc_mav/gcs/battery_failsafe.py,
COM_LOW_BAT_ACT) acts on the warning level computed here.

The capacity is set at start (``rossgc serve --battery-mah N``, reported read-only as BAT1_CAPACITY):
a small pack runs out within one test flight. PX4 SITL drains its simulated battery by time instead
(SIM_BAT_DRAIN, down to SIM_BAT_MIN_PCT, whatever the vehicle does); here the drain follows the thrust
flown, so a longer hover or a climb empties the pack sooner, as a real one.

Model, on the sensor clock (simulated time in SITL); units in the names:
    rotor power    P = sum_i max(T_i, 0)^1.5 / (eta * sqrt(2 rho A))      [W], T_i rotor thrust [N]
                   (ideal momentum theory per rotor, A the disk area, rho the air density, eta the figure
                   of merit times the motor and ESC efficiency)
    open circuit   E = n * (V_empty + (V_charged - V_empty) * soc)         [V], soc in [0, 1]
                   (linear between PX4's BAT1_V_EMPTY and BAT1_V_CHARGED: the map PX4's voltage-based
                   estimate inverts, so PX4 would read our soc back from the compensated voltage)
    terminal       V = E - n R I,  I = I_avionics + P / V                  [V], [A]
                   solved in closed form, V^2 - (E - n R I_avionics) V + n R P = 0 (larger root); a power
                   beyond what the pack can deliver, E^2 / 4nR, is capped at that maximum-power point
    charge         d soc / dt = -I / (3.6 C)                               C [mAh] (1 mAh = 3.6 A s)
The current of a step is held until the next (zero-order hold, as the thrust is). The remaining charge
reported is the coulomb count ``soc``, as PX4 reports it once BAT1_CAPACITY is set. Not modelled:
temperature, the cell voltage collapse below empty (at soc = 0 the pack stays at n * V_empty), charging.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["BatteryParams", "BatteryState", "SimulatedBattery", "WARNINGS"]

WARNINGS = ("OK", "LOW", "CRITICAL", "EMERGENCY")  # BatteryState.warning, by PX4's BAT_*_THR


@dataclass(frozen=True)
class BatteryParams:
    """The simulated pack. PX4 parameter names and defaults where PX4 has them; where PX4's default
    means "not configured", the value a simulation needs instead, with the reason."""

    n_cells: int = 4
    """BAT1_N_CELLS: cells in series. PX4 SITL's rcS sets 4 (the generic default 0 means unconfigured)."""
    v_charged_v: float = 4.05
    """BAT1_V_CHARGED [V per cell]: full under a mild load (PX4 default 4.05)."""
    v_empty_v: float = 3.6
    """BAT1_V_EMPTY [V per cell]: empty (PX4 default 3.6)."""
    capacity_mah: float = 5000.0
    """BAT1_CAPACITY [mAh]. PX4's default -1 means unknown; a simulated pack needs one: 5000 mAh, a
    common 4S pack for a 1.5 kg quadrotor (about 25 min of hover in this model)."""
    r_internal_ohm: float = 0.01
    """BAT1_R_INTERNAL [ohm per cell]. PX4's default -1 means "derive it from BAT1_V_LOAD_DROP", the
    drop per cell at full throttle (default 0.3 V): 0.01 ohm gives 0.3 V at 30 A, this model's current
    at 4 x 7 N (the iris's full thrust)."""
    low_thr: float = 0.15
    """BAT_LOW_THR: remaining charge below which the pack reads LOW (PX4 default 0.15)."""
    crit_thr: float = 0.07
    """BAT_CRIT_THR: ... CRITICAL (PX4 default 0.07)."""
    emergen_thr: float = 0.05
    """BAT_EMERGEN_THR: ... EMERGENCY (PX4 default 0.05)."""
    rotor_disk_area_m2: float = 0.0507
    """Disk area of one rotor [m^2]: a 10-inch (0.254 m) propeller, as the iris flies."""
    efficiency: float = 0.45
    """Figure of merit (about 0.6) times motor and ESC efficiency (about 0.75): ideal rotor power over
    electrical power. With the defaults the iris hovers (4 x 3.68 N) at 178 W, 11.5 A."""
    air_density_kg_m3: float = 1.225
    """Air density [kg/m^3] (ISA sea level)."""
    avionics_current_a: float = 0.5
    """Current drawn with the motors off [A] (flight controller, GPS, radios)."""
    initial_soc: float = 1.0
    """State of charge at start, 0 to 1."""
    max_step_s: float = 1.0
    """Longest interval integrated at once [s]: a gap in the sensor clock (a restart, a stall) is not
    taken as that long at the last current."""

    def __post_init__(self):
        checks = {
            "n_cells": self.n_cells >= 1 and int(self.n_cells) == self.n_cells,
            "v_empty_v": 0.0 < self.v_empty_v < self.v_charged_v,
            "capacity_mah": self.capacity_mah > 0.0,
            "r_internal_ohm": self.r_internal_ohm >= 0.0,
            "low_thr": 0.0 <= self.emergen_thr <= self.crit_thr <= self.low_thr <= 1.0,
            "rotor_disk_area_m2": self.rotor_disk_area_m2 > 0.0,
            "efficiency": 0.0 < self.efficiency <= 1.0,
            "air_density_kg_m3": self.air_density_kg_m3 > 0.0,
            "avionics_current_a": self.avionics_current_a >= 0.0,
            "initial_soc": 0.0 <= self.initial_soc <= 1.0,
            "max_step_s": self.max_step_s > 0.0,
        }
        bad = [name for name, ok in checks.items() if not ok]  # (NaN fails every check)
        if bad:
            raise ValueError(f"BatteryParams: invalid {', '.join(bad)}")

    @property
    def power_coeff_w_per_n15(self) -> float:
        """P = coeff * T^1.5 per rotor [W / N^1.5]."""
        return 1.0 / (self.efficiency * math.sqrt(2.0 * self.air_density_kg_m3 * self.rotor_disk_area_m2))


@dataclass(frozen=True)
class BatteryState:
    """The pack at one step."""

    time_s: float  # sensor clock [s]
    voltage_v: float  # terminal voltage of the pack [V]
    current_a: float  # drawn [A]
    soc: float  # remaining charge, 0 to 1
    consumed_mah: float  # charge drawn since start [mAh]
    energy_j: float  # energy drawn since start [J]
    warning: str  # one of WARNINGS

    @property
    def remaining_pct(self) -> int:
        """Remaining charge [%], 0 to 100."""
        return int(round(100.0 * min(max(self.soc, 0.0), 1.0)))


class SimulatedBattery:
    """The pack's state, advanced by :meth:`update` once per control step."""

    def __init__(self, params: BatteryParams | None = None):
        self.params = p = params or BatteryParams()
        self._k = p.power_coeff_w_per_n15
        self._t: float | None = None
        self._soc = p.initial_soc
        self._current_a = p.avionics_current_a
        self._voltage_v = self._terminal(0.0)[0]
        self._mah = self._joules = 0.0

    def update(self, t_s: float, thrust_N=None) -> BatteryState:
        """Drain the pack at the last step's current up to t_s [s], then load it with the rotor
        thrusts ``thrust_N`` [N] sent at t_s ((n_rotors,) or None: motors off)."""
        p = self.params
        if self._t is not None:
            dt = min(max(t_s - self._t, 0.0), p.max_step_s)
            coulombs = self._current_a * dt
            self._soc = max(self._soc - coulombs / (3.6 * p.capacity_mah), 0.0)
            self._mah += coulombs / 3.6
            self._joules += self._voltage_v * coulombs
        self._t = t_s if self._t is None else max(self._t, t_s)
        power_w = 0.0
        if thrust_N is not None:
            t = np.asarray(thrust_N, dtype=float)
            t = np.where(np.isfinite(t), np.maximum(t, 0.0), 0.0)
            power_w = self._k * float(np.sum(t * np.sqrt(t)))
        self._voltage_v, self._current_a = self._terminal(power_w)
        return BatteryState(self._t, self._voltage_v, self._current_a, self._soc, self._mah, self._joules,
                            self._warning())

    def _terminal(self, power_w: float) -> tuple[float, float]:
        """(terminal voltage [V], current [A]) at rotor power ``power_w`` [W] and the present charge."""
        p = self.params
        e = p.n_cells * (p.v_empty_v + (p.v_charged_v - p.v_empty_v) * self._soc)
        r = p.n_cells * p.r_internal_ohm
        if r == 0.0:
            return e, p.avionics_current_a + power_w / e
        a = e - r * p.avionics_current_a
        disc = a * a - 4.0 * r * power_w
        v = 0.5 * (a + math.sqrt(disc)) if disc > 0.0 else 0.5 * a  # past the maximum-power point: capped
        return v, (e - v) / r

    def _warning(self) -> str:
        p, soc = self.params, self._soc
        if soc < p.emergen_thr:
            return "EMERGENCY"
        if soc < p.crit_thr:
            return "CRITICAL"
        return "LOW" if soc < p.low_thr else "OK"
