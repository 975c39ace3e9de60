"""Crash detection in the manner of PX4's failure detector. Pure and clock-free:
``CrashDetector(config).update(t_s, state, armed) -> CrashDetection`` with the time passed in.
Two checks, on the estimate while armed:

    attitude   roll or pitch beyond its limit for ``trigger_time_s`` (PX4 FD_FAIL_R, FD_FAIL_P and
               their _TTRI times)
    impact     a fast descent (vz below -impact_speed_m_s) stopped abruptly (vz back above
               -stop_speed_m_s within stop_time_s of the last fast sample), and no climb after it:
               in the ``no_climb_time_s`` after the stop the vehicle rose less than ``climb_m``.
               The reason names the fastest descent: "impact at -3.4 m/s, no climb"

The impact check tells a hit from a landing and from a braking in the air by the deceleration: a
landing descends at MPC_LAND_SPEED (0.5 m/s, at most 2 m/s), and a vehicle brakes with at most its
spare thrust (iris: 0.9 g), which takes (impact_speed_m_s - stop_speed_m_s) / 0.9 g = 0.17 s from
-2 m/s, longer than stop_time_s; the ground stops it in a few hundredths of a second. A hit that
bounces (a compliant ground) counts as a stop: vz above -stop_speed_m_s, upwards included. The
rise is the estimated vz integrated over the window, read once at its end: a bounce comes back
down, and the position steps of an INS filter resetting to GPS after the hit do not count (the
velocity is the part of the estimate that a reset gets right). On a rigid ground whose stop the
accelerometer does not feel (the ideal SITL), the estimate sees the stop when the INS filter
resets to GPS (about 0.5 s later): the detection follows it.

A crash is latched: it stays detected, and the motors off (the caller disarms through the arming
arbiter), until the vehicle is disarmed and armed again; :attr:`CrashDetection.new` is true at the
one step it is detected (announce it once). The estimate is in the paper frame (z up): roll phi =
state[3], pitch theta = state[4] [rad] (ZYX Euler angles; upside down reads |phi| near pi),
vz = state[8] [m/s]. Non-finite values detect nothing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CrashDetectorConfig", "CrashDetection", "CrashDetector"]


@dataclass(frozen=True)
class CrashDetectorConfig:
    max_roll_rad: float = math.radians(60.0)  # PX4 FD_FAIL_R
    max_pitch_rad: float = math.radians(60.0)  # PX4 FD_FAIL_P
    trigger_time_s: float = 0.1  # beyond a limit this long [s] (PX4 FD_FAIL_R_TTRI / FD_FAIL_P_TTRI)
    impact_speed_m_s: float = 2.0  # a descent faster than this [m/s] may end in an impact (landing: 0.5)
    stop_speed_m_s: float = 0.5  # ... which has stopped when vz is above -stop_speed_m_s [m/s]
    stop_time_s: float = 0.1  # ... within this long after the last fast sample [s]
    no_climb_time_s: float = 1.0  # after the stop, the vehicle has this long to climb [s]
    climb_m: float = 0.3  # ... rising at least this far (integrated vz) [m]; else a crash

    def __post_init__(self):
        for name in ("max_roll_rad", "max_pitch_rad", "trigger_time_s", "impact_speed_m_s", "stop_speed_m_s",
                     "stop_time_s", "no_climb_time_s", "climb_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CrashDetectorConfig.{name} must be a finite number >= 0, found {v!r}")
        if not self.stop_speed_m_s < self.impact_speed_m_s:
            raise ValueError("CrashDetectorConfig.stop_speed_m_s must be below impact_speed_m_s")


@dataclass(frozen=True)
class CrashDetection:
    crashed: bool  # latched until the vehicle is disarmed and armed again
    new: bool  # detected at this update (announce once)
    reason: str  # e.g. "roll 92 deg > 60", "impact at -3.1 m/s, no climb"; "" without a crash


class CrashDetector:
    """The attitude and impact checks of the module docstring. Not thread-safe: call from the
    control loop."""

    def __init__(self, config: CrashDetectorConfig = CrashDetectorConfig()):
        self.config = config
        self._beyond_since: float | None = None
        self._reason = ""
        self._was_armed = False
        self._fast_t: float | None = None  # time of the last sample of a fast descent [s]
        self._fast_vz = 0.0  # the fastest vz of that descent [m/s]
        self._impact: _Stop | None = None  # the stop whose no-climb window is open

    def update(self, t_s: float, state: np.ndarray, armed: bool) -> CrashDetection:
        """Check the estimate ``state`` at ``t_s``.

        Parameters
        ----------
        t_s : float
            Time of this step [s], any monotonic origin.
        state : (12,) array
            The estimate, paper order (phi = state[3], theta = state[4] [rad], vz = state[8]
            [m/s], z up).
        armed : bool
            Whether the motors may run; disarmed, nothing is checked, and a latched crash clears
            at the next arming.

        Returns
        -------
        CrashDetection
            Whether a crash is latched, whether it was detected now, and why.
        """
        if armed and not self._was_armed:
            self._reason = ""
        self._was_armed = bool(armed)
        if not armed or self._reason:
            self._beyond_since = self._fast_t = self._impact = None
            return CrashDetection(bool(self._reason), False, self._reason)
        why = self._attitude(t_s, state) or self._impact_check(t_s, float(state[8]))
        if not why:
            return CrashDetection(False, False, "")
        self._reason = why
        return CrashDetection(True, True, why)

    def _attitude(self, t_s: float, state: np.ndarray) -> str:
        """The attitude check: its reason once a limit has been exceeded trigger_time_s, else ""."""
        c = self.config
        roll, pitch = float(state[3]), float(state[4])
        why = (f"roll {math.degrees(roll):.0f} deg > {math.degrees(c.max_roll_rad):.0f}" if abs(roll) > c.max_roll_rad
               else f"pitch {math.degrees(pitch):.0f} deg > {math.degrees(c.max_pitch_rad):.0f}"
               if abs(pitch) > c.max_pitch_rad else "")
        if not why:
            self._beyond_since = None
            return ""
        if self._beyond_since is None:
            self._beyond_since = t_s
        return why if t_s - self._beyond_since >= c.trigger_time_s else ""

    def _impact_check(self, t_s: float, vz: float) -> str:
        """The impact check on the vertical velocity vz [m/s]: its reason at the end of a no-climb
        window, else ""."""
        c = self.config
        stop = self._impact
        if stop is not None and math.isfinite(vz):
            stop.rise_m += vz * (t_s - stop.t_prev)
            stop.t_prev = t_s
        if vz < -c.impact_speed_m_s:  # descending fast: a new descent replaces a pending stop
            self._fast_vz = min(self._fast_vz, vz) if self._fast_t is not None else vz
            self._fast_t, self._impact = t_s, None
        elif self._fast_t is not None and vz > -c.stop_speed_m_s:
            if t_s - self._fast_t <= c.stop_time_s:
                self._impact = _Stop(t_s, self._fast_vz, t_s)
            self._fast_t = None
        elif self._fast_t is not None and t_s - self._fast_t > c.stop_time_s:
            self._fast_t = None  # slowed down gradually: braking, not a hit
        stop = self._impact
        if stop is None or t_s - stop.t_s < c.no_climb_time_s:
            return ""
        self._impact = None
        return "" if stop.rise_m >= c.climb_m else f"impact at {stop.fastest_vz_m_s:.1f} m/s, no climb"


@dataclass
class _Stop:
    """An abrupt stop of a fast descent, and the rise since (integrated vz)."""

    t_s: float  # time of the stop [s]
    fastest_vz_m_s: float  # the fastest vz of the descent it ended [m/s]
    t_prev: float  # the latest update the rise includes [s]
    rise_m: float = 0.0  # integrated vz since the stop [m]
