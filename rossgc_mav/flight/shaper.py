"""The setpoint shaper: every position or velocity a client asks for becomes a smooth reference
(position, velocity, acceleration) within PX4's limits, never a raw step.

Per control step of dt [s], horizontally and vertically apart (PX4's split):
  velocity wanted  position mode: towards the target at the largest speed from which the shaper can
                   still stop there (about sqrt(2 a |e|)), and no faster than the speed limit or |e| / dt
                   (no overshoot in one step); velocity mode: the asked velocity, clipped
  acceleration     the change of velocity towards it, at most a * dt (a horizontally the smaller of
                   MPC_ACC_HOR and g tan(MPC_TILTMAX_AIR): the tilt the acceleration needs)
  position         integrated from the velocity (trapezoidal)
Paper frame (x y z NWU, z up) [m, m/s, m/s^2]. Pure numpy, time passed in.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ShaperLimits", "SetpointShaper"]


@dataclass(frozen=True)
class ShaperLimits:
    xy_vel_max_m_s: float = 12.0  # PX4 MPC_XY_VEL_MAX
    z_vel_max_up_m_s: float = 3.0  # PX4 MPC_Z_VEL_MAX_UP
    z_vel_max_dn_m_s: float = 1.5  # PX4 MPC_Z_VEL_MAX_DN
    acc_hor_m_s2: float = 3.0  # PX4 MPC_ACC_HOR
    acc_up_m_s2: float = 4.0  # PX4 MPC_ACC_UP_MAX
    acc_down_m_s2: float = 3.0  # PX4 MPC_ACC_DOWN_MAX
    tilt_max_rad: float = math.radians(35.0)  # PX4 MPC_TILTMAX_AIR
    gravity_m_s2: float = 9.81

    def __post_init__(self):
        for name in ("xy_vel_max_m_s", "z_vel_max_up_m_s", "z_vel_max_dn_m_s", "acc_hor_m_s2", "acc_up_m_s2",
                     "acc_down_m_s2", "gravity_m_s2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ShaperLimits.{name} must be a finite number > 0, found {v!r}")
        if not 0 < self.tilt_max_rad < math.pi / 2:
            raise ValueError(f"ShaperLimits.tilt_max_rad must lie in (0, pi/2), found {self.tilt_max_rad!r}")

    @property
    def acc_xy_m_s2(self) -> float:
        """Horizontal acceleration limit [m/s^2]: MPC_ACC_HOR, and no more than the tilt limit allows."""
        return min(self.acc_hor_m_s2, self.gravity_m_s2 * math.tan(self.tilt_max_rad))


class SetpointShaper:
    """State: the shaped reference position and velocity (3,) each; :meth:`reset` puts it on the
    vehicle, :meth:`step` moves it one control period towards a target position or velocity."""

    def __init__(self, limits: ShaperLimits = ShaperLimits()):
        self.limits = limits
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.acc = np.zeros(3)

    def reset(self, pos_m, vel_m_s=(0.0, 0.0, 0.0)) -> None:
        """Start from this position [m] and velocity [m/s] (the vehicle's, or the last reference's)."""
        self.pos = np.array(pos_m, dtype=float).reshape(3)
        self.vel = np.array(vel_m_s, dtype=float).reshape(3)
        self.acc = np.zeros(3)

    def step(self, dt_s: float, target_m=None, velocity_m_s=None, speed_m_s: float | None = None) -> np.ndarray:
        """One period of dt_s [s]. Per axis group (horizontal x y, vertical z): velocity mode where
        velocity_m_s (3,) [m/s] is given (finite; a horizontal one with one NaN entry counts that one as
        0), else position mode towards target_m (3,) [m] (NaN entries, or None: hold where the shaped
        reference is); horizontally no faster than speed_m_s [m/s] (None: MPC_XY_VEL_MAX).
        Returns the (9,) reference [pos, vel, acc]."""
        lim = self.limits
        dt = float(dt_s)
        if not dt > 0:
            return np.concatenate([self.pos, self.vel, self.acc])
        v_xy = lim.xy_vel_max_m_s if speed_m_s is None else min(float(speed_m_s), lim.xy_vel_max_m_s)
        target = self.pos.copy() if target_m is None else np.array(target_m, dtype=float).reshape(3)
        target = np.where(np.isfinite(target), target, self.pos)
        want = self._towards(target, dt, v_xy)
        vel = None if velocity_m_s is None else np.array(velocity_m_s, dtype=float).reshape(3)
        if vel is not None and np.isfinite(vel[0:2]).any():
            w = np.nan_to_num(vel[0:2], nan=0.0)
            n = float(np.linalg.norm(w))
            want[0:2] = w * (v_xy / n) if n > v_xy else w
        if vel is not None and np.isfinite(vel[2]):
            want[2] = np.clip(vel[2], -lim.z_vel_max_dn_m_s, lim.z_vel_max_up_m_s)
        dv = want - self.vel
        a_xy = lim.acc_xy_m_s2
        n = np.linalg.norm(dv[0:2])
        if n > a_xy * dt:
            dv[0:2] *= a_xy * dt / n
        dv[2] = np.clip(dv[2], -lim.acc_down_m_s2 * dt, lim.acc_up_m_s2 * dt)
        v_new = self.vel + dv
        self.pos = self.pos + 0.5 * (self.vel + v_new) * dt
        self.vel, self.acc = v_new, dv / dt
        return np.concatenate([self.pos, self.vel, self.acc])

    def _towards(self, target: np.ndarray, dt: float, v_xy: float) -> np.ndarray:
        """The velocity wanted towards target (3,): a stop at it is still reachable at the limits."""
        lim = self.limits
        e = target - self.pos
        want = np.zeros(3)
        d = float(np.linalg.norm(e[0:2]))
        if d > 0:
            u = e[0:2] / d
            ahead = max(d - max(float(self.vel[0:2] @ u), 0.0) * dt, 0.0)  # where this step's travel ends
            want[0:2] = u * min(v_xy, _stop_speed(ahead, lim.acc_xy_m_s2, dt), d / dt)
        dz = float(e[2])
        a_z, v_z = (lim.acc_down_m_s2, lim.z_vel_max_up_m_s) if dz > 0 else (lim.acc_up_m_s2, lim.z_vel_max_dn_m_s)
        ahead = max(abs(dz) - max(math.copysign(float(self.vel[2]), dz), 0.0) * dt, 0.0)
        want[2] = math.copysign(min(v_z, _stop_speed(ahead, a_z, dt), abs(dz) / dt), dz)
        return want


def _stop_speed(d: float, a: float, dt: float) -> float:
    """The largest speed [m/s] from which braking at a [m/s^2] in steps of dt [s] stops within d [m]:
    v with v dt / 2 + v^2 / (2 a) = d (the step's own travel at the braking speed, then the stop)."""
    h = 0.5 * a * dt
    return -h + math.sqrt(h * h + 2.0 * a * d)
