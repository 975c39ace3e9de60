"""Mission legs: a stretch of mission positions flown from rest to rest as straight legs at the
mission speed, corners blended within their acceptance radius (what the commander's MISSION mode
flies; rossgc_mav/flight/commander.py)."""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

from rossgc_mav.flight.mission_items import MissionSpeed

__all__ = ["LegTarget", "Legs", "MISSION_MIN_CLIMB_M", "SIGMA_ACC", "YAW_RATE_RAD_S", "smoothstep", "speed_after"]

# A stretch of mission legs runs from rest to rest. Each leg is a straight line with a speed profile along it:
# quintic-smoothstep ramps (acceleration and jerk continuous, at most MPC_ACC_HOR and MPC_JERK_AUTO) between
# constant speeds, the cruise in the middle. At a fly-through corner the leg in ramps down to rest while the
# next leg ramps up from rest over the same time (the two motions add), so the reference turns inside the
# corner, within the triangle of the two legs, and passes the waypoint closer than the blend's half length.
# The corner speed is the fastest whose blend stays within the waypoint's acceptance radius and a quarter of
# each leg (so every leg has room for its own ramps) with at most MPC_ACC_HOR during the turn.
SIGMA_ACC = 15.0 / 8.0  # peak slope of the quintic smoothstep: a speed ramp of dv over T peaks at 15/8 dv / T
_SIGMA_JERK = 10.0 / math.sqrt(3.0)  # its peak curvature: jerk 10/sqrt(3) dv / T^2
_MIN_BLEND_S = 0.5  # shortest corner blend [s] (collinear legs need none; keeps the polynomials tame)
_MIN_CORNER_SPEED_M_S = 0.05  # a corner slower than this is flown as a stop
YAW_RATE_RAD_S = math.radians(45.0)  # PX4 MPC_YAWRAUTO_MAX: heading changes of mission items
MISSION_MIN_CLIMB_M = 1.0  # a mission started on the ground climbs at least this high before its first leg
# (PX4: MIS_TAKEOFF_ALT; a NAV_TAKEOFF item climbs to its own altitude)
_NCOEF = 7  # polynomial coefficients of a speed ramp's distance (degree 6)
_DERIV = np.arange(1.0, _NCOEF)  # d/dt of sum c_k t^k: coefficients c_k k


@dataclass(frozen=True)
class LegTarget:
    pos_m: np.ndarray  # (3,) NWU [m]
    speed_m_s: float  # cruise speed of the leg to it
    corner_m: float  # > 0: fly through, the blend within this distance [m] of it; 0: stop here (the last is)


def _ramp_s(dv: float, acc: float, jerk: float) -> float:
    """Duration [s] of a smoothstep speed change by dv [m/s] that peaks at acc [m/s^2] and jerk [m/s^3]."""
    dv = abs(dv)
    return max(SIGMA_ACC * dv / acc, math.sqrt(_SIGMA_JERK * dv / jerk))


def _ramp_coeffs(s0: float, v0: float, v1: float, T: float) -> np.ndarray:
    """(7,) coefficients (in the ramp's own time) of the distance along a leg [m] while the speed goes from
    v0 to v1 [m/s] in T [s] as a quintic smoothstep: s0 + v0 t + (v1 - v0)(5/2 t^4/T^3 - 3 t^5/T^4 + t^6/T^5)."""
    c = np.zeros(_NCOEF)
    c[0], c[1] = s0, v0
    if T > 0.0:
        dv = v1 - v0
        c[4], c[5], c[6] = 2.5 * dv / T ** 3, -3.0 * dv / T ** 4, dv / T ** 5
    return c


def _largest(ok, lo: float, hi: float) -> float:
    """The largest v in [lo, hi] with ok(v), for ok true up to some value (lo is taken as ok)."""
    if ok(hi):
        return hi
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _leg_speed(u: np.ndarray, speed: float, climb: float, descent: float) -> float:
    """Cruise speed [m/s] along the unit direction u (3,): ``speed``, its vertical part at most climb / descent."""
    if u[2] > 1e-9:
        return min(speed, climb / u[2])
    if u[2] < -1e-9:
        return min(speed, descent / -u[2])
    return speed


class Legs:
    """The reference of one stretch from rest at ``start_m`` (3,) through ``targets`` (LegTarget; the last
    a stop) from t0 [s], within acc [m/s^2], jerk [m/s^3] and the climb / descent rates [m/s]. Each leg is
    planned when it is about to start (it needs only its two corners), so a stretch of many legs costs a
    step no more than a short one. Duck-types core.trajectory.Trajectory's ``sample``, ``derivative`` and
    ``times_s`` for _Move."""

    def __init__(self, start_m, targets, t0: float, acc: float, jerk: float, climb: float, descent: float):
        P = np.vstack([np.asarray(start_m, float)[None]] + [np.asarray(g.pos_m, float)[None] for g in targets])
        d = np.diff(P, axis=0)
        self._P, self._L = P, np.linalg.norm(d, axis=1)
        self._U = np.where(self._L[:, None] > 1e-9, d / np.maximum(self._L, 1e-12)[:, None], 0.0)
        self._n, self._targets, self._t0 = len(self._L), targets, float(t0)
        self._acc, self._jerk = acc, jerk
        self._vleg = [_leg_speed(self._U[k], targets[k].speed_m_s, climb, descent) for k in range(self._n)]
        self._corners: dict[int, tuple[float, float]] = {0: (0.0, 0.0), self._n: (0.0, 0.0)}  # k: (speed, blend s)
        self._starts: list[float] = []  # planned legs: start [s], end [s], pieces (t_a, t_b, coefficients (8,))
        self._ends: list[float] = []
        self._pieces: list[list] = []
        self._reach: list[float] = []
        self._offsets = [P[0].copy()]  # position [m] once legs 0..k-1 are done
        self._t_next = float(t0)

    @property
    def times_s(self) -> np.ndarray:
        """(2,) start and end [s] (the end is inf until the last leg is planned)."""
        return np.array([self._t0, self.end_s])

    @property
    def end_s(self) -> float:
        return self._ends[-1] if len(self._ends) == self._n and self._n else (self._t0 if not self._n else math.inf)

    def start_s(self, k: int) -> float:
        """When leg k (to target k) starts [s]."""
        self._plan_to(k)
        return self._starts[k]

    def reach_s(self, k: int) -> float:
        """When target k is reached [s]: the middle of its corner blend, or its arrival."""
        self._plan_to(k)
        return self._reach[k]

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position [m], velocity [m/s], acceleration [m/s^2] (not given: zeros)), each (3,), at t_s."""
        return self.derivative(t_s, 0), self.derivative(t_s, 1), np.zeros(3)

    def derivative(self, t_s: float, d: int) -> np.ndarray:
        """(3,) position (d = 0) [m] or velocity (d = 1) [m/s] at t_s (at rest before the start, after the end)."""
        while len(self._starts) < self._n and self._t_next <= t_s:
            self._plan_to(len(self._starts))
        if not self._starts:
            return self._P[0].copy() if d == 0 else np.zeros(3)
        i = bisect.bisect_right(self._starts, t_s) - 1  # legs i-1 and i may be under way (a blend), the rest done
        if i < 0:
            return self._P[0].copy() if d == 0 else np.zeros(3)
        j = max(i - 1, 0)
        out = self._offsets[j].copy() if d == 0 else np.zeros(3)
        for k in range(j, i + 1):
            out += self._U[k] * self._along(k, t_s, d)
        return out

    def _along(self, k: int, t: float, d: int) -> float:
        """Distance [m] (d = 0) or speed [m/s] (d = 1) along leg k at t."""
        if t >= self._ends[k]:
            return self._L[k] if d == 0 else 0.0
        for a, b, c in self._pieces[k]:
            if t < b:
                tau = max(t - a, 0.0)
                return float(np.polyval(c[::-1], tau) if d == 0 else np.polyval((c[1:] * _DERIV)[::-1], tau))
        return self._L[k] if d == 0 else 0.0

    def _corner(self, k: int) -> tuple[float, float]:
        """(speed [m/s], blend duration [s]) at the corner between legs k-1 and k (target k-1)."""
        if k in self._corners:
            return self._corners[k]
        acc, jerk, L, U = self._acc, self._jerk, self._L, self._U
        r, room = self._targets[k - 1].corner_m, min(L[k - 1], L[k]) / 4.0
        v, T = 0.0, 0.0
        if r > 0.0 and room > 1e-6:
            half = math.sin(0.5 * math.acos(float(np.clip(U[k - 1] @ U[k], -1.0, 1.0))))  # |u_in - u_out| / 2

            def blend_s(v):
                return max(_ramp_s(2.0 * v * half, acc, jerk), _MIN_BLEND_S)
            v = _largest(lambda v: v * blend_s(v) / 2.0 <= min(r, room) and v * _ramp_s(v, acc, jerk) / 2.0 <= room,
                         0.0, min(self._vleg[k - 1], self._vleg[k]))
            v, T = (v, blend_s(v)) if v >= _MIN_CORNER_SPEED_M_S else (0.0, 0.0)
        self._corners[k] = (v, T)
        return v, T

    def _plan_to(self, k: int):
        """Plan the legs up to k: [blend in 0 -> v0], ramp v0 -> vp, cruise vp, ramp vp -> v1, [blend out v1 -> 0]."""
        acc, jerk = self._acc, self._jerk
        while len(self._starts) <= min(k, self._n - 1):
            m = len(self._starts)
            (v0, Tb0), (v1, Tb1) = self._corner(m), self._corner(m + 1)
            room = self._L[m] - v0 * Tb0 / 2.0 - v1 * Tb1 / 2.0

            def ramps(vp, v0=v0, v1=v1):
                return (v0 + vp) / 2.0 * _ramp_s(vp - v0, acc, jerk) + (vp + v1) / 2.0 * _ramp_s(vp - v1, acc, jerk)
            vp = _largest(lambda v: ramps(v) <= room, max(v0, v1), max(self._vleg[m], v0, v1))
            cruise_s = max(room - ramps(vp), 0.0) / vp if vp > 1e-9 else 0.0
            pieces, s, ta = [], 0.0, self._t_next
            for va, vb, T in ((0.0, v0, Tb0), (v0, vp, _ramp_s(vp - v0, acc, jerk)), (vp, vp, cruise_s),
                              (vp, v1, _ramp_s(vp - v1, acc, jerk)), (v1, 0.0, Tb1)):
                if T > 1e-9:
                    pieces.append((ta, ta + T, _ramp_coeffs(s, va, vb, T)))
                    s, ta = s + (va + vb) / 2.0 * T, ta + T
            self._starts.append(self._t_next)
            self._ends.append(ta)
            self._pieces.append(pieces)
            self._reach.append(ta - Tb1 / 2.0)
            self._offsets.append(self._offsets[-1] + self._L[m] * self._U[m])
            self._t_next = ta - Tb1  # the next leg starts with this one's blend out


def speed_after(speed: float | None, item: MissionSpeed) -> float | None:
    """The mission speed [m/s] after a DO_CHANGE_SPEED (None: MPC_XY_CRUISE)."""
    return speed if item.speed_m_s is not None and not math.isfinite(item.speed_m_s) else item.speed_m_s


def smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
