"""The one place where the paper frame meets MAVLink's frames.

Paper frame: world NWU (x north, y west, z up), body FLU (x forward, y left, z up), ZYX Euler.
MAVLink: world NED, body FRD. The two differ by a rotation of pi about x (north), so
    position/velocity: (n, w, u) <-> (n, -w, -u) = (north, east, down)
    body vectors:      (f, l, u) <-> (f, -l, -u) = (forward, right, down)
    Euler angles:      (phi, theta, psi) <-> (roll, -pitch, -yaw)
    body rates:        (p, q, r) <-> (p, -q, -r)
Quaternions are [w, x, y, z], Hamilton, body -> world, as in MAVLink.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = [
    "FLIP", "dcm_from_quat", "dcm_into", "state_from_ned", "state_to_ned", "euler_from_quat", "quat_from_euler",
    "wrap_pi",
]

FLIP = np.array([1.0, -1.0, -1.0])  # NWU <-> NED and FLU <-> FRD, component-wise


def wrap_pi(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def state_from_ned(pos_ned_m, euler_frd_rad, vel_ned_m_s, rates_frd_rad_s) -> np.ndarray:
    """Paper state (12,) from NED position/velocity, FRD-body Euler angles (roll, pitch, yaw)
    and FRD body rates."""
    return np.concatenate([FLIP * np.asarray(pos_ned_m, float), FLIP * np.asarray(euler_frd_rad, float),
                           FLIP * np.asarray(vel_ned_m_s, float), FLIP * np.asarray(rates_frd_rad_s, float)])


def state_to_ned(s: np.ndarray):
    """Inverse of :func:`state_from_ned`: (pos_ned_m, euler_frd_rad, vel_ned_m_s, rates_frd_rad_s)."""
    s = np.asarray(s, float)
    return FLIP * s[0:3], FLIP * s[3:6], FLIP * s[6:9], FLIP * s[9:12]


def quat_from_euler(roll, pitch, yaw) -> np.ndarray:
    """[w, x, y, z] of ZYX Euler angles (any consistent frame pair)."""
    if isinstance(roll, float) and isinstance(pitch, float) and isinstance(yaw, float):  # per-sample callers
        cos, sin = math.cos, math.sin
    else:
        cos, sin = np.cos, np.sin
    cr, sr = cos(roll / 2), sin(roll / 2)
    cp, sp = cos(pitch / 2), sin(pitch / 2)
    cy, sy = cos(yaw / 2), sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@njit(cache=True)
def dcm_into(q, R):
    """R (3, 3) <- rotation matrix of the unit quaternion q = [w, x, y, z] (tuple or array),
    body -> world. Compiled: the INS kernels call it every IMU sample."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0], R[0, 1], R[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


def dcm_from_quat(q) -> np.ndarray:
    """(3, 3) rotation matrix of a unit [w, x, y, z] quaternion, body -> world."""
    R = np.empty((3, 3))
    dcm_into(q if isinstance(q, tuple) else np.ascontiguousarray(q, dtype=float), R)
    return R


def euler_from_quat(q) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) of a [w, x, y, z] quaternion."""
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])
