"""The vehicle's PX4 parameters as ground stations and MAVSDK read them: names, types, units, ranges
and values, each either ACTING (held in rossgc_mav.flight.commander CommanderConfig.PARAMS, same range:
the commander flies by it, except COM_LOW_BAT_ACT, which the face's battery failsafe reads) or READ-ONLY (it reports what the service does, and a set is
refused with the reason). The wire side is rossgc_mav/gcs/parameters.py, the file side
rossgc_mav/gcs/param_file.py.

Types are PX4's: REAL32 for PX4's float parameters, INT32 for its int32 and enum ones (carried in
PARAM_VALUE's float field bytewise, as PX4 does). Values are in each parameter's unit (``unit``);
REAL32 values are kept rounded to float32, the precision of the wire.

Defaults are PX4's except where the flown behaviour needs another value (``px4_default`` keeps
PX4's, the description says why):
    MPC_XY_CRUISE   1 m/s, not 5: moves are min-snap references flown without attitude feed-forward
                    or a setpoint shaper; a 5 m move at 5 m/s peaks at 7.9 m/s^2 (39 deg of tilt),
                    far outside the certified set (0.11 rad of roll/pitch in iris-sampled.json)
    MPC_LAND_SPEED  0.5 m/s, not 0.7: the land detector's touchdown -> disarm times were measured at 0.5
    RTL_RETURN_ALT  1 m, not 60: the return as flown before the parameter existed (at the current
                    altitude, at least 1 m above home); a 60 m climb takes over 2 min at 1 m/s, and the
                    ground-station-loss failsafe flies the RTL
Read-only values come from the configurations the service runs with (:func:`vehicle_table`): the
failsafe (NAV_DLL_ACT, COM_DL_LOSS_T, COM_FAIL_ACT_T), the simulated battery (BAT*), the land
detector (LNDMC_*), the GPS delay (EKF2_GPS_DELAY) and the link's ids (MAV_SYS_ID, MAV_COMP_ID).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from rossgc_mav.flight.commander import CommanderConfig
from rossgc_mav.flight.failsafe.policy import FailsafeConfig
from rossgc_mav.flight.land_detector import LandDetectorConfig
from rossgc_mav.gcs.battery import BatteryParams

__all__ = ["REAL32", "INT32", "INT32_EXACT", "ParamDef", "ParamTable", "vehicle_table", "NAV_DLL_ACT_OF"]

REAL32, INT32 = "REAL32", "INT32"
# Every int32 in this range survives the float32 of PARAM_VALUE through Python (bytewise): the others
# are signalling NaNs, which a float -> double -> float round trip quiets (a changed bit).
INT32_EXACT = (-4194304, 2139095040)
# rossgc serve --gcs-loss-action -> PX4 NAV_DLL_ACT (0 disabled, 1 hold, 2 return, 3 land); PX4 has no
# "hold, then land": that is its Land with COM_FAIL_ACT_T seconds of hold first
NAV_DLL_ACT_OF = {"none": 0, "hold": 1, "rtl": 2, "land": 3, "hold_then_land": 3}


@dataclass(frozen=True)
class ParamDef:
    """One parameter. ``default``: its value without a parameter file (a read-only one's: what the
    service does). ``field``: the CommanderConfig field it sets (acting), or None; ``read_only``: why a
    set is refused ("" for an acting one)."""

    name: str
    type: str  # REAL32 or INT32
    default: float
    min: float
    max: float
    unit: str
    description: str
    px4_default: float
    field: str | None = None
    read_only: str = ""

    def __post_init__(self):
        problems = []
        if not (0 < len(self.name) <= 16 and self.name.isascii() and self.name == self.name.upper()):
            problems.append("name must be 1-16 upper-case ASCII characters")
        if self.type not in (REAL32, INT32):
            problems.append(f"type must be {REAL32} or {INT32}")
        if (self.field is None) == (not self.read_only):
            problems.append("exactly one of field (acting) and read_only (the reason) must be given")
        if not (math.isfinite(self.default) and self.min <= self.max):
            problems.append("default must be finite and min <= max")
        if self.field is not None and not self.min <= self.default <= self.max:
            problems.append(f"default {self.default} outside [{self.min}, {self.max}]")
        if self.type == INT32:
            lo, hi = INT32_EXACT
            values = (self.default, self.px4_default, self.min, self.max)
            if not all(float(v).is_integer() and lo <= v <= hi for v in values):
                problems.append(f"INT32 values must be integers in [{lo}, {hi}]")
        if problems:
            raise ValueError(f"parameter {self.name}: {'; '.join(problems)}")

    @property
    def acting(self) -> bool:
        return self.field is not None


def _rounded(kind: str, value: float) -> float:
    """A value as the wire carries it: float32 for REAL32, the integer for INT32."""
    return float(np.float32(value)) if kind == REAL32 else float(int(value))


class ParamTable:
    """The parameters in PARAM_VALUE order (by name: param_index 0..n-1) and their current values.
    Not thread-safe: use from the face's loop.

    Parameters
    ----------
    defs : the parameters (names unique).
    on_set : called with the table after every accepted set (the parameter file's save); None: nothing.
    """

    def __init__(self, defs: Iterable[ParamDef], on_set: Callable[["ParamTable"], None] | None = None):
        ordered = sorted(defs, key=lambda d: d.name)
        self._defs = {d.name: d for d in ordered}
        if len(self._defs) != len(ordered):
            raise ValueError("parameter names must be unique")
        self._index = {name: i for i, name in enumerate(self._defs)}
        self._values = {d.name: _rounded(d.type, d.default) for d in ordered}
        self.on_set = on_set

    def __len__(self) -> int:
        return len(self._defs)

    def __contains__(self, name) -> bool:
        return name in self._defs

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._defs)

    def definition(self, name: str) -> ParamDef:
        return self._defs[name]

    def index(self, name: str) -> int:
        """PARAM_VALUE param_index of ``name``."""
        return self._index[name]

    def value(self, name: str) -> float:
        return self._values[name]

    def values(self) -> dict[str, float]:
        """name -> current value, in table order."""
        return dict(self._values)

    def changed(self) -> dict[str, float]:
        """The acting parameters whose value differs from their default (what a parameter file keeps)."""
        return {n: v for n, v in self._values.items()
                if self._defs[n].acting and v != _rounded(self._defs[n].type, self._defs[n].default)}

    def refusal(self, name: str, value: float) -> str:
        """Why setting ``name`` to ``value`` is refused ("" when it is acceptable): unknown, read-only,
        not a number, an INT32 not an integer, or outside [min, max]."""
        d = self._defs.get(name)
        if d is None:
            return f"unknown parameter {name}"
        if d.read_only:
            return f"{name} read-only: {d.read_only}"
        if not math.isfinite(value):
            return f"{name} = {value} is not a number"
        if d.type == INT32 and not float(value).is_integer():
            return f"{name} is an integer, found {value}"
        if not d.min <= value <= d.max:
            return f"{name} = {value:g} outside [{d.min:g}, {d.max:g}]"
        return ""

    def set(self, name: str, value: float) -> float:
        """Store an accepted value (rounded as the wire carries it) and call ``on_set``; the value.
        ValueError (the :meth:`refusal`) when it is not acceptable."""
        why = self.refusal(name, value)
        if why:
            raise ValueError(why)
        self._values[name] = _rounded(self._defs[name].type, value)
        if self.on_set is not None:
            self.on_set(self)
        return self._values[name]

    def load(self, values: Mapping[str, float]) -> None:
        """Set several acting parameters at start (a parameter file), without ``on_set``; ValueError
        naming the first refused one (nothing is set then)."""
        for name, value in values.items():
            why = self.refusal(name, value)
            if why:
                raise ValueError(why)
        for name, value in values.items():
            self._values[name] = _rounded(self._defs[name].type, value)

    def set_fact(self, name: str, value: float) -> None:
        """Set a read-only parameter to what the service does (e.g. the link's MAV_SYS_ID)."""
        if not self._defs[name].read_only:
            raise ValueError(f"{name} is not read-only: set it with set()")
        self._values[name] = _rounded(self._defs[name].type, value)

    def commander_config(self, base: CommanderConfig | None = None) -> CommanderConfig:
        """``base`` (default CommanderConfig()) with every acting parameter's current value."""
        cfg = base or CommanderConfig()
        for name, d in self._defs.items():
            if d.acting:
                cfg = cfg.with_param(name, self._values[name])
        return cfg


# --- the table -------------------------------------------------------------------------------------------
# Acting parameters: PX4's metadata (type, unit, PX4's default, description) for each CommanderConfig.PARAMS
# name; range and value come from CommanderConfig.
_ACTING = {
    "MIS_TAKEOFF_ALT": (REAL32, "m", 2.5, "takeoff altitude above home (TAKEOFF, NAV_TAKEOFF without one)"),
    "MPC_XY_CRUISE": (REAL32, "m/s", 5.0, "peak speed of moves and missions; 1 m/s, not PX4's 5: no setpoint "
                      "shaper yet, and a 5 m/s move leaves the certified set"),
    "MPC_LAND_SPEED": (REAL32, "m/s", 0.7, "descent rate of LAND and of the RTL's landing; 0.5, not PX4's 0.7: "
                       "the land detector was tuned at 0.5"),
    "COM_DISARM_PRFLT": (REAL32, "s", 10.0, "armed on the ground this long without a takeoff: disarm"),
    "COM_DISARM_LAND": (REAL32, "s", 2.0, "landed this long after a flight: disarm; <= 0: never"),
    "COM_OF_LOSS_T": (REAL32, "s", 1.0, "no offboard setpoint this long in OFFBOARD: HOLD (COM_OBL_RC_ACT)"),
    "RTL_RETURN_ALT": (REAL32, "m", 60.0, "the RTL climbs to this height above home before returning; 1 m, "
                       "not PX4's 60: the RTL as flown before (the failsafe flies it)"),
    "RTL_DESCEND_ALT": (REAL32, "m", 30.0, "above home, the RTL descends to this height before landing"),
    "RTL_LAND_DELAY": (REAL32, "s", 0.0, "hover this long at RTL_DESCEND_ALT before landing; -1: no landing "
                       "(HOLD there)"),
    "MPC_XY_VEL_MAX": (REAL32, "m/s", 12.0, "cap on the peak speed of every move (cruise and mission speeds); "
                       "min 0.1, not PX4's 0: a move needs a speed"),
    "MPC_Z_VEL_MAX_UP": (REAL32, "m/s", 3.0, "cap on the peak climb rate of every move (takeoff included)"),
    "MPC_Z_VEL_MAX_DN": (REAL32, "m/s", 1.5, "cap on the peak descent rate of every move (not the LAND descent: "
                         "MPC_LAND_SPEED)"),
    "MPC_ACC_HOR": (REAL32, "m/s^2", 3.0, "the setpoint shaper's horizontal acceleration limit (offboard)"),
    "MPC_TILTMAX_AIR": (REAL32, "deg", 45.0, "caps the setpoint shaper's horizontal acceleration at g tan(tilt)"),
    "GF_MAX_HOR_DIST": (REAL32, "m", 0.0, "setpoints and gotos farther from home are refused, flying farther "
                        "breaches the geofence; 0: no limit (1000 m, not PX4's 0: a 100 km typo is refused)"),
    "GF_MAX_VER_DIST": (REAL32, "m", 0.0, "gotos and mission items higher above home are refused, flying higher "
                        "breaches the geofence; 0: no limit"),
    "GF_ACTION": (INT32, "", 2, "geofence breach action: 0 none, 1 warning, 2 hold, 3 return, 4 terminate "
                  "(motors off), 5 land"),
    "MPC_JERK_AUTO": (REAL32, "m/s^3", 4.0, "mission legs change speed within this jerk and MPC_ACC_HOR (cruise "
                      "between smooth ramps, corners blended inside the legs)"),
    "COM_LOW_BAT_ACT": (INT32, "", 0, "battery failsafe: 0 warning, 1 return, 2 land at critical, 3 return at "
                        "critical and land at emergency (gcs/battery_failsafe.py)"),
}

# PX4 SITL's simulated sensor device ids (calibrated: QGroundControl's sensor setup reads these)
_SITL_ACCEL_ID, _SITL_GYRO_ID, _SITL_MAG_ID = 1310988, 1310988, 197388


def _field_default(cls, name: str) -> float:
    return float(next(f.default for f in dataclasses.fields(cls) if f.name == name))


def _read_only(failsafe: FailsafeConfig | None, battery: BatteryParams, gps_delay_ms: float,
               system_id: int, component_id: int) -> list[ParamDef]:
    fs = failsafe
    dll = 0 if fs is None else NAV_DLL_ACT_OF[fs.gcs_loss_action]
    dll_t = FailsafeConfig().gcs_timeout_s if fs is None else fs.gcs_timeout_s
    act_t = fs.hold_s if fs is not None and fs.gcs_loss_action == "hold_then_land" else 0.0
    ld = {f: _field_default(LandDetectorConfig, f) for f in
          ("trigger_time_s", "max_climb_rate_m_s", "max_horizontal_speed_m_s", "max_rotation_rad_s",
           "low_thrust_fraction")}
    b = battery
    rows = [
        # name, type, value, min, max, unit, PX4 default, reason it is read-only, description
        ("NAV_DLL_ACT", INT32, dll, 0, 6, "", 0, "set by --gcs-loss-action",
         "ground-station link loss: 0 none, 1 hold, 2 return, 3 land (after COM_FAIL_ACT_T of hold)"),
        ("COM_DL_LOSS_T", INT32, round(dll_t), 5, 300, "s", 10, "the failsafe's", "ground-station link loss time"),
        ("COM_FAIL_ACT_T", REAL32, act_t, 0.0, 25.0, "s", 5.0, "set by --gcs-loss-action",
         "hold this long before the link-loss action (hold_then_land), else 0"),
        ("COM_OBL_RC_ACT", INT32, 5, 0, 7, "", 0, "offboard loss holds", "offboard loss: 5 hold"),
        ("COM_RC_IN_MODE", INT32, 4, 0, 8, "", 3, "no manual control", "4: sticks disabled"),
        ("NAV_RCL_ACT", INT32, 0, 0, 7, "", 2, "no RC link", "RC loss action: 0 disabled (no RC)"),
        ("RTL_TYPE", INT32, 0, 0, 3, "", 0, "RTL goes home directly", "0: home, direct"),
        ("RTL_CONE_ANG", INT32, 0, 0, 90, "deg", 45, "RTL always climbs", "0: climb to RTL_RETURN_ALT"),
        ("MAV_SYS_ID", INT32, system_id, 1, 250, "", 1, "the face's system id", "MAVLink system id"),
        ("MAV_COMP_ID", INT32, component_id, 1, 250, "", 1, "the face's comp id", "MAVLink component id"),
        ("MAV_TYPE", INT32, 2, 0, 22, "", 0, "a quadrotor", "MAV_TYPE: 2 quadrotor"),
        ("SYS_AUTOSTART", INT32, 4001, 0, 9999999, "", 0, "the vehicle file's",
         "airframe: 4001 generic quadrotor x"),
        ("SYS_AUTOCONFIG", INT32, 0, 0, 2, "", 0, "no parameter reset", "0: keep parameters"),
        ("SYS_HITL", INT32, 0, -1, 1, "", 0, "no HITL", "0: HITL disabled"),
        ("SYS_HAS_MAG", INT32, 1, 0, 1, "", 1, "the estimator's sensors", "1: magnetometer"),
        ("SYS_HAS_BARO", INT32, 1, 0, 1, "", 1, "the estimator's sensors", "1: barometer"),
        ("CBRK_SUPPLY_CHK", INT32, 894281, 0, 894281, "", 0, "no supply check",
         "894281: check off (as PX4 SITL)"),
        ("COM_ARM_WO_GPS", INT32, 1, 0, 2, "", 1, "estimate must converge",
         "1: arming allowed without GNSS (the estimate must converge)"),
        ("EKF2_GPS_DELAY", REAL32, gps_delay_ms, 0.0, 300.0, "ms", 110.0, "set by --gps-delay-ms",
         "GPS measurement delay"),
        ("CAL_ACC0_ID", INT32, _SITL_ACCEL_ID, 0, INT32_EXACT[1], "", 0, "simulated sensor",
         "accelerometer 0 (calibrated)"),
        ("CAL_GYRO0_ID", INT32, _SITL_GYRO_ID, 0, INT32_EXACT[1], "", 0, "simulated sensor",
         "gyroscope 0 (calibrated)"),
        ("CAL_MAG0_ID", INT32, _SITL_MAG_ID, 0, INT32_EXACT[1], "", 0, "simulated sensor",
         "magnetometer 0 (calibrated)"),
        ("SENS_BOARD_ROT", INT32, 0, 0, 40, "", 0, "simulated sensor", "0: no board rotation"),
        ("LNDMC_TRIG_TIME", REAL32, ld["trigger_time_s"], 0.1, 10.0, "s", 1.0, "the land detector's",
         "land detector: the three stages together"),
        ("LNDMC_Z_VEL_MAX", REAL32, ld["max_climb_rate_m_s"], 0.1, 10.0, "m/s", 0.25, "the land detector's",
         "land detector: vertical speed limit"),
        ("LNDMC_XY_VEL_MAX", REAL32, ld["max_horizontal_speed_m_s"], 0.1, 10.0, "m/s", 1.5,
         "the land detector's", "land detector: horizontal speed limit"),
        ("LNDMC_ROT_MAX", REAL32, math.degrees(ld["max_rotation_rad_s"]), 0.1, 180.0, "deg/s", 20.0,
         "the land detector's", "land detector: rotation limit"),
        ("LNDMC_LOW_T_THR", REAL32, ld["low_thrust_fraction"], 0.1, 0.9, "", 0.3, "the land detector's",
         "land detector: low thrust, of hover thrust"),
        ("BAT1_N_CELLS", INT32, b.n_cells, 1, 16, "", 0, "the simulated pack", "cells in series"),
        ("BAT1_CAPACITY", REAL32, b.capacity_mah, -1.0, 100000.0, "mAh", -1.0, "set by --battery-mah", "capacity"),
        ("BAT1_V_CHARGED", REAL32, b.v_charged_v, 1.0, 10.0, "V", 4.05, "the simulated pack", "full cell voltage"),
        ("BAT1_V_EMPTY", REAL32, b.v_empty_v, 1.0, 10.0, "V", 3.6, "the simulated pack", "empty cell voltage"),
        ("BAT1_R_INTERNAL", REAL32, b.r_internal_ohm, -1.0, 0.2, "Ohm", -1.0, "the simulated pack",
         "internal resistance per cell"),
        ("BAT_LOW_THR", REAL32, b.low_thr, 0.12, 0.5, "", 0.15, "the simulated pack", "low battery, of capacity"),
        ("BAT_CRIT_THR", REAL32, b.crit_thr, 0.05, 0.5, "", 0.07, "the simulated pack",
         "critical battery, of capacity"),
        ("BAT_EMERGEN_THR", REAL32, b.emergen_thr, 0.03, 0.5, "", 0.05, "the simulated pack",
         "emergency battery, of capacity"),
    ]
    return [ParamDef(name, kind, float(value), float(lo), float(hi), unit, desc, float(px4), read_only=why)
            for name, kind, value, lo, hi, unit, px4, why, desc in rows]


def vehicle_table(commander: CommanderConfig | None = None, failsafe: FailsafeConfig | None = FailsafeConfig(),
                  battery: BatteryParams | None = None, gps_delay_ms: float = 0.0, system_id: int = 1,
                  component_id: int = 1, on_set: Callable[[ParamTable], None] | None = None) -> ParamTable:
    """The PX4 parameters of a vehicle flown with these configurations (each default: what ``rossgc
    serve --gcs`` runs with; ``failsafe`` None: --no-failsafe) - acting ones at the commander's values."""
    cfg = commander or CommanderConfig()
    acting = []
    for name, (f, lo, hi) in CommanderConfig.PARAMS.items():
        kind, unit, px4, desc = _ACTING[name]
        acting.append(ParamDef(name, kind, float(getattr(cfg, f)), lo, hi, unit, desc, px4, field=f))
    return ParamTable(acting + _read_only(failsafe, battery or BatteryParams(), gps_delay_ms, system_id,
                                          component_id), on_set)
