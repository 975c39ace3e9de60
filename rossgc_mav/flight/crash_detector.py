"""Crash detection in the manner of PX4's failure detector (FD_FAIL_R, FD_FAIL_P): a roll or pitch
beyond its limit for ``trigger_time_s`` while armed is a crash. Pure and clock-free:
``CrashDetector(config).update(t_s, state, armed) -> CrashDetection`` with the time passed in.

A crash is latched: it stays detected, and the motors off (the caller disarms through the arming
arbiter), until the vehicle is disarmed and armed again; :attr:`CrashDetection.new` is true at the
one step it is detected (announce it once). Angles are the estimate's roll phi and pitch theta
[rad] (paper frame, ZYX Euler angles); an upside-down vehicle reads |phi| near pi.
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

    def __post_init__(self):
        for name in ("max_roll_rad", "max_pitch_rad", "trigger_time_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CrashDetectorConfig.{name} must be a finite number >= 0, found {v!r}")


@dataclass(frozen=True)
class CrashDetection:
    crashed: bool  # latched until the vehicle is disarmed and armed again
    new: bool  # detected at this update (announce once)
    reason: str  # e.g. "roll 92 deg > 60"; "" without a crash


class CrashDetector:
    """The attitude check of the module docstring. Not thread-safe: call from the control loop."""

    def __init__(self, config: CrashDetectorConfig = CrashDetectorConfig()):
        self.config = config
        self._beyond_since: float | None = None
        self._reason = ""
        self._was_armed = False

    def update(self, t_s: float, state: np.ndarray, armed: bool) -> CrashDetection:
        """Check the attitude of the estimate ``state`` at ``t_s``.

        Parameters
        ----------
        t_s : float
            Time of this step [s], any monotonic origin.
        state : (12,) array
            The estimate, paper order (phi = state[3], theta = state[4] [rad]).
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
            self._beyond_since = None
            return CrashDetection(bool(self._reason), False, self._reason)
        c = self.config
        roll, pitch = float(state[3]), float(state[4])
        why = (f"roll {math.degrees(roll):.0f} deg > {math.degrees(c.max_roll_rad):.0f}" if abs(roll) > c.max_roll_rad
               else f"pitch {math.degrees(pitch):.0f} deg > {math.degrees(c.max_pitch_rad):.0f}"
               if abs(pitch) > c.max_pitch_rad else "")
        if not why:
            self._beyond_since = None
            return CrashDetection(False, False, "")
        if self._beyond_since is None:
            self._beyond_since = t_s
        if t_s - self._beyond_since < c.trigger_time_s:
            return CrashDetection(False, False, "")
        self._reason = why
        return CrashDetection(True, True, why)
