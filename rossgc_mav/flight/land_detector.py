"""Land detector in the manner of PX4's MulticopterLandDetector: three stages, each entered after
its condition has held for a third of ``trigger_time_s`` (PX4 LNDMC_TRIG_TIME) and left after it
has failed for ``release_time_s`` (PX4 leaves at once; the short delay rides out estimate noise on
the ground). Pure and clock-free: ``LandDetector(config).update(t_s, inputs) ->
LandDetection`` with the time passed in.

    still           |vz| <= max_climb_rate_m_s and |v_xy| <= max_horizontal_speed_m_s
    hit ground      a commanded descent that the vehicle does not follow: |vz| at most
                    hit_ground_fraction of the commanded descent rate (PX4: half of it)
    ground contact  still, and low thrust (<= low_thrust_fraction of hover) or hit ground
    maybe landed    ground contact, minimal thrust (<= minimal_thrust_fraction of hover), and no
                    roll/pitch rotation faster than max_rotation_rad_s
    landed          maybe landed
A stage needs the one before it: leaving ground contact leaves all three. Disarmed, the vehicle is
landed (all three stages, as PX4). The first update, when armed, starts in the air (a service that
takes over a flying vehicle).

:attr:`LandDetection.idle`: ground contact during a commanded descent. The motors then go to zero
thrust (PX4's mc_pos_control does so once it flies with ground contact), which lets the thrust
conditions of the later stages hold; a reference that stops descending (a takeoff) ends it.

Inputs are the estimate (paper frame: z up, velocities [m/s], body rates [rad/s]) and what was sent
at the previous step: the collective thrust [N] and the reference's vertical velocity [m/s] (a
commanded descent when below -descent_m_s). NaN means unknown: an unknown thrust is neither low nor
minimal, an unknown reference no descent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LandDetectorConfig", "LandInputs", "LandDetection", "LandDetector"]


@dataclass(frozen=True)
class LandDetectorConfig:
    hover_thrust_N: float  # collective hover thrust of the vehicle [N]
    trigger_time_s: float = 1.0  # PX4 LNDMC_TRIG_TIME: the three stages together [s]
    release_time_s: float = 0.1  # a stage ends after its condition failed this long [s]
    max_climb_rate_m_s: float = 0.25  # PX4 LNDMC_Z_VEL_MAX
    max_horizontal_speed_m_s: float = 1.5  # PX4 LNDMC_XY_VEL_MAX
    max_rotation_rad_s: float = math.radians(20.0)  # PX4 LNDMC_ROT_MAX
    low_thrust_fraction: float = 0.3  # PX4 LNDMC_LOW_T_THR, of hover thrust
    minimal_thrust_fraction: float = 0.1  # PX4's maybe-landed thrust, of hover thrust
    descent_m_s: float = 0.05  # a reference descending faster than this commands a descent [m/s]
    hit_ground_fraction: float = 0.5  # slower than this fraction of the commanded descent: hit the ground

    def __post_init__(self):
        for name in ("hover_thrust_N", "trigger_time_s", "release_time_s", "max_climb_rate_m_s",
                     "max_horizontal_speed_m_s", "max_rotation_rad_s", "low_thrust_fraction",
                     "minimal_thrust_fraction", "descent_m_s", "hit_ground_fraction"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"LandDetectorConfig.{name} must be a finite number >= 0, found {v!r}")
        if not self.hover_thrust_N > 0:
            raise ValueError("LandDetectorConfig.hover_thrust_N must be > 0")


@dataclass(frozen=True)
class LandInputs:
    state: np.ndarray  # (12,) estimate, paper order and frame
    thrust_N: float  # collective thrust sent at the previous step [N]; NaN: unknown
    reference_vz_m_s: float  # vertical velocity of the previous step's reference [m/s], z up; NaN: unknown
    armed: bool


@dataclass(frozen=True)
class LandDetection:
    t_s: float  # time of the update [s]
    ground_contact: bool
    maybe_landed: bool
    landed: bool
    descending: bool  # a descent was commanded (the reference's vz below -descent_m_s)

    @classmethod
    def on_ground(cls, t_s: float) -> "LandDetection":
        """Landed in every stage, no descent commanded: what a disarmed vehicle reads."""
        return cls(float(t_s), True, True, True, False)

    @property
    def idle(self) -> bool:
        """Motors to zero thrust: ground contact during a commanded descent."""
        return self.ground_contact and self.descending


class _Hysteresis:
    """A boolean that turns true after its condition held ``on_s`` and false after it failed ``off_s``."""

    def __init__(self, on_s: float, off_s: float):
        self.on_s, self.off_s = on_s, off_s
        self.state = False
        self._since: float | None = None  # when the condition last started to differ from the state

    def update(self, t_s: float, condition: bool) -> bool:
        if condition == self.state:
            self._since = None
        elif self._since is None:
            self._since = t_s
        if self._since is not None and t_s - self._since >= (self.off_s if self.state else self.on_s):
            self.state, self._since = condition, None
        return self.state

    def force(self, state: bool) -> None:
        self.state, self._since = state, None


class LandDetector:
    """The three-stage detector of the module docstring. Not thread-safe: call from the control loop."""

    def __init__(self, config: LandDetectorConfig):
        self.config = config
        third, off = config.trigger_time_s / 3.0, config.release_time_s
        self._stages = (_Hysteresis(third, off), _Hysteresis(third, off), _Hysteresis(third, off))

    def update(self, t_s: float, inputs: LandInputs) -> LandDetection:
        """Advance the stages to ``t_s``.

        Parameters
        ----------
        t_s : float
            Time of this step [s], any monotonic origin.
        inputs : LandInputs
            ``state`` (12,) estimate in paper order (x y z [m], phi theta psi [rad], vx vy vz
            [m/s], p q r [rad/s]); the previous step's collective thrust [N] and reference vertical
            velocity [m/s] (NaN: unknown); armed.

        Returns
        -------
        LandDetection
            Ground contact, maybe landed, landed, and whether a descent was commanded.
        """
        c = self.config
        descending = bool(inputs.reference_vz_m_s < -c.descent_m_s)  # False for NaN
        contact, maybe, landed = self._stages
        if not inputs.armed:
            for stage in self._stages:
                stage.force(True)
            return LandDetection(float(t_s), True, True, True, descending)
        s = np.asarray(inputs.state, dtype=float)
        still = bool(abs(s[8]) <= c.max_climb_rate_m_s and math.hypot(s[6], s[7]) <= c.max_horizontal_speed_m_s)
        thrust = float(inputs.thrust_N)
        rotating = not math.hypot(s[9], s[10]) <= c.max_rotation_rad_s  # NaN rates count as rotating
        hit_ground = descending and abs(s[8]) <= -c.hit_ground_fraction * inputs.reference_vz_m_s
        in_contact = contact.update(t_s, still and (thrust <= c.low_thrust_fraction * c.hover_thrust_N or hit_ground))
        in_maybe = maybe.update(t_s, in_contact and thrust <= c.minimal_thrust_fraction * c.hover_thrust_N
                                and not rotating)
        landed.update(t_s, in_maybe)
        if not in_contact:  # a stage needs the one before it
            maybe.force(False)
            landed.force(False)
        elif not in_maybe:
            landed.force(False)
        return LandDetection(float(t_s), in_contact, maybe.state, landed.state, descending)
