"""Ground contact as a force: a spring-damper under each foot, with viscous friction capped by
Coulomb's limit, so that touch-down decelerates the body over tens of milliseconds (and shows in
the accelerometer, which reads the plant's actual velocity change), an uneven push can tip it,
and resting on the ground is an equilibrium the dynamics hold, not a reset.

Feet: one under each motor, at the end of its arm (body FLU (l cos a, l sin a, -h)), with h the
static deflection g / omega^2, so that a level vehicle at rest has its origin exactly on the
ground plane (z = ground), as the rigid ground of the ideal plant puts it.
Per foot in contact (penetration d = ground - z_foot > 0, world NWU z up):
    normal     N = max(0, k d - c vz_foot)                       [N], along world +z
    friction   F = -c_t (vx_foot, vy_foot), |F| <= mu N          [N], world horizontal
with k = m omega^2 / n_feet and c = 2 zeta m omega / n_feet, so the body on all feet is a
vertical oscillator of natural frequency ``natural_hz`` and damping ratio ``damping_ratio``.
Defaults: 5 Hz and 0.6: a drop from 0.3 m (2.4 m/s) peaks near 9 g in 4 ms IMU samples, below
the 16 g a consumer IMU (and the service's plausibility limit) saturates at.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from rossgc_mav.core.vehicle import Vehicle

__all__ = ["GroundContact", "contact_force"]


@dataclass(frozen=True)
class GroundContact:
    """The compliant ground's parameters (module docstring). Units: Hz, 1, 1/s, 1."""

    natural_hz: float = 5.0
    damping_ratio: float = 0.6
    friction_per_s: float = 400.0  # c_t summed over the feet / mass: how fast sliding stops
    friction_coefficient: float = 0.8  # mu

    def __post_init__(self):
        for name in ("natural_hz", "damping_ratio", "friction_per_s", "friction_coefficient"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ground contact: {name} must be a finite number > 0, found {v!r}")

    def feet_body_flu_m(self, vehicle: Vehicle) -> np.ndarray:
        """(n, 3) foot positions [m, body FLU]: under each motor at the end of its arm."""
        a = np.radians([m.angle_deg for m in vehicle.motors])
        h = vehicle.gravity_m_s2 / (2.0 * math.pi * self.natural_hz) ** 2
        L = vehicle.arm_length_m
        return np.column_stack([L * np.cos(a), L * np.sin(a), np.full(len(a), -h)])

    def kernel_params(self, vehicle: Vehicle) -> np.ndarray:
        """(5,) what :func:`contact_force` reads: per-foot k [N/m], c [N s/m], c_t [N s/m], mu,
        and the reach [m] (the farthest a foot is from the body origin)."""
        n, m = len(vehicle.motors), vehicle.mass_kg
        w = 2.0 * math.pi * self.natural_hz
        reach = float(np.max(np.linalg.norm(self.feet_body_flu_m(vehicle), axis=1)))
        return np.array([m * w * w / n, 2.0 * self.damping_ratio * m * w / n, self.friction_per_s * m / n,
                         self.friction_coefficient, reach])


@njit(cache=True)
def contact_force(s, par, ground_z, feet, cpar, out):
    """Add the feet's contact accelerations to out (12,), the s_dot of state s (paper frame):
    world force / m to out[6:9], body torque / principal inertia to out[9:12]. par =
    QuadModel.params (m, g, Ixx, Iyy, Izz, ...), ground_z [m], feet (n, 3) body FLU [m], cpar (5,)
    from GroundContact.kernel_params. Returns the total normal force [N] (0: no foot touches)."""
    if s[2] - ground_z > cpar[4]:  # no foot can reach the ground
        return 0.0
    k, c, c_t, mu = cpar[0], cpar[1], cpar[2], cpar[3]
    sf, cf = math.sin(s[3]), math.cos(s[3])
    st, cth = math.sin(s[4]), math.cos(s[4])
    ss, cs = math.sin(s[5]), math.cos(s[5])
    # R: body FLU -> world NWU, ZYX Euler (the rotation eq. (10) uses)
    r00, r01, r02 = cs * cth, cs * st * sf - ss * cf, cs * st * cf + ss * sf
    r10, r11, r12 = ss * cth, ss * st * sf + cs * cf, ss * st * cf - cs * sf
    r20, r21, r22 = -st, cth * sf, cth * cf
    p, q, r = s[9], s[10], s[11]
    total_n = fx_sum = fy_sum = tx = ty = tz = 0.0
    for i in range(feet.shape[0]):
        bx, by, bz = feet[i, 0], feet[i, 1], feet[i, 2]
        d = ground_z - (s[2] + r20 * bx + r21 * by + r22 * bz)
        if d <= 0.0:
            continue
        ux, uy, uz = q * bz - r * by, r * bx - p * bz, p * by - q * bx  # omega x foot, body
        vx = s[6] + r00 * ux + r01 * uy + r02 * uz
        vy = s[7] + r10 * ux + r11 * uy + r12 * uz
        vz = s[8] + r20 * ux + r21 * uy + r22 * uz
        n = k * d - c * vz
        if n <= 0.0:
            continue
        fx, fy = -c_t * vx, -c_t * vy
        f = math.sqrt(fx * fx + fy * fy)
        if f > mu * n:
            fx, fy = fx * (mu * n / f), fy * (mu * n / f)
        total_n += n
        fx_sum += fx
        fy_sum += fy
        # torque about the body origin, in body axes: foot x (R^T F)
        gx = r00 * fx + r10 * fy + r20 * n
        gy = r01 * fx + r11 * fy + r21 * n
        gz = r02 * fx + r12 * fy + r22 * n
        tx += by * gz - bz * gy
        ty += bz * gx - bx * gz
        tz += bx * gy - by * gx
    m = par[0]
    out[6] += fx_sum / m
    out[7] += fy_sum / m
    out[8] += total_n / m
    out[9] += tx / par[2]
    out[10] += ty / par[3]
    out[11] += tz / par[4]
    return total_n
