"""References for the service: what the state should be at each control step.

A reference is a path r(lam) of positions [m] (paper frame, world NWU) with a yaw [rad]; the
reference state is [r, 0, 0, yaw, 0 x 6] (the certified loop regulates to a hover point).
lam advances with time at ``rate`` per second from the first sample on:

- :func:`setpoint`: fixed position/yaw (a step when it is away from the vehicle);
- :func:`trajectory`: lam = time along a min-snap trajectory; the target is the trajectory's
  position one control period ahead ("the next sample instant", paper §V-B);
- :func:`line`: from a start to a target at a speed [m/s] (lam = distance along the line).

:data:`REFERENCES` names the ones a command line can ask for ("setpoint", "line", "table6"), each a
factory of a :class:`ReferenceSpec`; :func:`make_reference` builds one, and the named paths among
them (:data:`PATHS`) are the choices of ``rossgc serve --trajectory``.

A :class:`Governor` (reference governor) advances lam only as far as keeps
V(estimate - reference) = s^T P s <= fraction * c, so the vehicle stays inside the certified set
and the NN stays engaged on long moves; when the vehicle lags, the reference waits for it. It
looks along the path on two grids (vectorised: :meth:`PathReference.positions_at`) and stops
before the first point that leaves the bound.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from rossgc_mav.flight.controller import deviation, heading_rotation
from rossgc_mav.core.trajectory import TABLE6_TIMES_S, TABLE6_WAYPOINTS_M, Trajectory, min_snap
from rossgc_mav.core.vehicle import N_STATE
from rossgc_mav.flight.messages import ReferenceSample

__all__ = ["GOVERNOR_FRACTION", "Governor", "PATHS", "PathReference", "REFERENCES", "ReferenceSpec", "line",
           "make_reference", "setpoint", "table6", "trajectory"]

GOVERNOR_FRACTION = 0.5  # keep V <= 0.5 c: margin below the monitor's re-engage level 0.8 c
_GRID = 32  # points per governor grid; two grids resolve (lam_next - lam) / 1024


class Governor:
    """Reference governor on V = x^T P x: keep V(estimate - r(lam)) <= fraction * level.

    Schema 1: x = s, P is (12, 12). Schema 2: x = z = [s; rest] is the certificate's lifted state
    (rossgc_mav.flight.lifted) and P is its (n, n) matrix; the reference moves only s, and the rest
    (rotor thrusts, delay line, integrators) comes from ``bind_rest`` (the loop's, at this step).
    """

    def __init__(self, P: np.ndarray, level: float, fraction: float = GOVERNOR_FRACTION):
        P = np.asarray(P, dtype=float)
        if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] < N_STATE:
            raise ValueError(f"P must be square with at least {N_STATE} rows (the state first), found {P.shape}")
        if not 0 < fraction <= 1 or not level > 0:
            raise ValueError(f"need level > 0 and fraction in (0, 1], found {level}, {fraction}")
        self.P, self.bound = P, float(level) * float(fraction)
        self._P_pos = P[0:3, 0:3].copy()
        self._rest: Callable[[], np.ndarray] | None = None

    @property
    def lifted(self) -> bool:
        """V is a function of more than the state deviation (a schema-2 certificate's P)."""
        return self.P.shape[0] > N_STATE

    def bind_rest(self, rest: Callable[[], np.ndarray]) -> None:
        """Where the lifted state's part after s comes from (n - 12,), read at every advance."""
        self._rest = rest

    def _x(self, s: np.ndarray) -> np.ndarray:
        if not self.lifted:
            return s
        if self._rest is None:
            raise RuntimeError("a governor on a lifted P needs bind_rest (the loop's delay line and thrusts)")
        return np.concatenate([s, self._rest()])

    def V(self, estimate: np.ndarray, ref_state: np.ndarray) -> float:
        x = self._x(deviation(estimate, ref_state))
        return float(x @ self.P @ x)

    def advance(self, lam: float, lam_next: float, path: "PathReference", estimate: np.ndarray) -> float:
        """Largest lam' in [lam, lam_next] before the first point where V(estimate - r(lam')) exceeds
        the bound, to (lam_next - lam) / 1024 (two grids of _GRID points); lam when V(r(lam)) already
        exceeds it (the reference waits)."""
        r0 = path.state_at(lam)
        base = self._x(deviation(estimate, r0))
        Pb = self.P @ base
        V0 = float(base @ Pb)
        if V0 > self.bound:
            return lam
        p0, R = r0[0:3], heading_rotation(r0[5])
        # r(l) moves only the position (its yaw is the path's): s(l) = base - E R (p(l) - p0) in the
        # heading axes of controller.deviation, so V is a quadratic in p(l) - p0

        def V_at(lams: np.ndarray) -> np.ndarray:
            d = (path.positions_at(lams) - p0) @ R.T
            return V0 - 2.0 * (d @ Pb[0:3]) + ((d @ self._P_pos) * d).sum(axis=1)

        lo, hi = lam, lam_next
        for _ in range(2):
            grid = np.linspace(lo, hi, _GRID + 1)[1:]
            over = np.nonzero(V_at(grid) > self.bound)[0]
            if over.size == 0:  # (the first grid) the whole step stays inside
                return float(hi)
            k = int(over[0])
            lo, hi = (lo if k == 0 else float(grid[k - 1])), float(grid[k])
        return lo


class PathReference:
    """Reference r(lam) with lam advancing at ``rate`` per second (optionally governed).

    Parameters
    ----------
    position_at : lam -> (3,) position [m], paper frame.
    lam_end : end of the path (lam is clamped to it).
    rate : lam per second when ungoverned (1 for a trajectory's time, a speed [m/s] for a line).
    yaw_rad : reference yaw [rad].
    governor : optional :class:`Governor`.
    positions_at : (k,) lams -> (k, 3) positions, the same path vectorised (for the governor);
        None: position_at at each lam.
    """

    def __init__(self, position_at: Callable[[float], np.ndarray], lam_end: float, rate: float,
                 yaw_rad: float = 0.0, governor: Governor | None = None,
                 positions_at: Callable[[np.ndarray], np.ndarray] | None = None):
        if not lam_end >= 0 or not rate > 0:
            raise ValueError(f"need lam_end >= 0 and rate > 0, found {lam_end}, {rate}")
        self._pos, self.lam_end, self.rate, self.governor = position_at, float(lam_end), float(rate), governor
        self._pos_many = positions_at
        self.yaw_rad = float(yaw_rad)
        self.lam = 0.0
        self._t_prev: float | None = None

    def state_at(self, lam: float) -> np.ndarray:
        s = np.zeros(N_STATE)
        s[0:3] = self._pos(min(max(lam, 0.0), self.lam_end))
        s[5] = self.yaw_rad
        return s

    def positions_at(self, lams: np.ndarray) -> np.ndarray:
        """(k, 3) positions [m] at the path parameters lams (k,), clamped to [0, lam_end]."""
        lams = np.clip(np.asarray(lams, dtype=float), 0.0, self.lam_end)
        if self._pos_many is None:
            return np.array([self._pos(float(x)) for x in lams]).reshape(-1, 3)
        return self._pos_many(lams)

    def sample(self, t_s: float, estimate: np.ndarray | None = None) -> ReferenceSample:
        """Reference at time t_s [s]; the governor (if any) needs the state estimate (12,)."""
        dt = 0.0 if self._t_prev is None else max(0.0, t_s - self._t_prev)
        self._t_prev = t_s
        nxt = min(self.lam + self.rate * dt, self.lam_end)
        if self.governor is not None and estimate is not None and np.all(np.isfinite(estimate)):
            self.lam = self.governor.advance(self.lam, nxt, self, estimate)
        elif self.governor is None:
            self.lam = nxt
        return ReferenceSample(t_s=float(t_s), state=self.state_at(self.lam), lam=self.lam,
                               done=self.lam >= self.lam_end)

    def sample_for(self, t_s: float, est) -> ReferenceSample:
        """What the control loop calls with its Estimate (the governor sees only a healthy state)."""
        return self.sample(t_s, est.state if est.healthy else None)


@dataclass(frozen=True)
class ReferenceSpec:
    """What to fly, as a command line says it; each factory of REFERENCES reads the fields it needs."""

    target_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # setpoint / line end, paper frame [m]
    yaw_rad: float = 0.0  # [rad]
    speed_m_s: float = 1.0  # along a line [m/s]
    lookahead_s: float = 0.004  # a trajectory's target lead: one control period [s]
    altitude_m: float = 0.0  # a named path flown this much higher [m]
    governor: Governor | None = None


def make_reference(kind: str, spec: ReferenceSpec) -> PathReference:
    """The reference ``kind`` (a key of :data:`REFERENCES`) for ``spec``; ValueError naming the
    choices for another kind."""
    try:
        factory = REFERENCES[kind]
    except KeyError:
        raise ValueError(f"reference must be one of {', '.join(map(repr, REFERENCES))}, found {kind!r}") from None
    return factory(spec)


def setpoint(position_m, yaw_rad: float = 0.0) -> PathReference:
    """Fixed position [m] (3,) and yaw [rad]."""
    p = _vec3(position_m, "setpoint position")
    return PathReference(lambda lam: p, lam_end=0.0, rate=1.0, yaw_rad=yaw_rad)


def line(start_m, target_m, speed_m_s: float, yaw_rad: float = 0.0,
         governor: Governor | None = None) -> PathReference:
    """From start_m to target_m (3,) [m] along the straight line at speed_m_s [m/s].
    start_m None: from the position of the first finite estimate (the reference holds the
    target until then)."""
    b = _vec3(target_m, "line target")
    if start_m is None:
        return _LineFromHere(b, speed_m_s, yaw_rad, governor)
    a = _vec3(start_m, "line start")
    length = float(np.linalg.norm(b - a))
    u = (b - a) / length if length > 0 else np.zeros(3)
    one, many = _straight(a, u)
    return PathReference(one, lam_end=length, rate=speed_m_s, yaw_rad=yaw_rad, governor=governor, positions_at=many)


def _straight(a: np.ndarray, u: np.ndarray):
    """(lam -> a + lam u, lams (k,) -> the same (k, 3)): a straight path, one point and many."""
    return (lambda lam: a + lam * u), (lambda lams: a + lams[:, None] * u)


class _LineFromHere(PathReference):
    def __init__(self, target: np.ndarray, speed_m_s: float, yaw_rad: float, governor: Governor | None):
        super().__init__(lambda lam: target, lam_end=0.0, rate=speed_m_s, yaw_rad=yaw_rad, governor=governor)
        self._target, self._started = target, False

    def sample(self, t_s: float, estimate: np.ndarray | None = None) -> ReferenceSample:
        if not self._started and estimate is not None and np.all(np.isfinite(estimate[0:3])):
            self._started = True
            a, b = np.array(estimate[0:3], dtype=float), self._target
            self.lam_end = float(np.linalg.norm(b - a))
            u = (b - a) / self.lam_end if self.lam_end > 0 else np.zeros(3)
            self._pos, self._pos_many = _straight(a, u)
            self.lam, self._t_prev = 0.0, t_s
        return super().sample(t_s, estimate)


def trajectory(traj: Trajectory, lookahead_s: float, yaw_rad: float = 0.0,
               governor: Governor | None = None, offset_m=(0.0, 0.0, 0.0)) -> PathReference:
    """Along ``traj`` moved by offset_m (3,) [m], targeting its position lookahead_s [s] ahead (one
    control period: paper §V-B)."""
    t0, T = float(traj.times_s[0]), traj.duration_s
    off = _vec3(offset_m, "trajectory offset")
    return PathReference(lambda lam: traj.derivative(t0 + lam + lookahead_s, 0) + off, lam_end=T, rate=1.0,
                         yaw_rad=yaw_rad, governor=governor,
                         positions_at=lambda lams: traj.positions(t0 + lams + lookahead_s) + off)


def table6(lookahead_s: float, governor: Governor | None = None, altitude_m: float = 0.0) -> PathReference:
    """The paper's S-trajectory (Table 6 waypoints through min-snap, all at z = 0), yaw 0, flown
    altitude_m [m] higher (a vehicle that starts on the ground needs one)."""
    return trajectory(min_snap(TABLE6_WAYPOINTS_M, TABLE6_TIMES_S), lookahead_s, governor=governor,
                      offset_m=(0.0, 0.0, altitude_m))


# kind -> factory of a ReferenceSpec: hold a point (ungoverned), fly to it from the first estimate
# (governed or not), or a named path
REFERENCES: dict[str, Callable[[ReferenceSpec], PathReference]] = {
    "setpoint": lambda spec: setpoint(spec.target_m, spec.yaw_rad),
    "line": lambda spec: line(None, spec.target_m, spec.speed_m_s, spec.yaw_rad, governor=spec.governor),
    "table6": lambda spec: table6(spec.lookahead_s, governor=spec.governor, altitude_m=spec.altitude_m),
}
PATHS = ("table6",)  # the REFERENCES that are a whole path of their own (no target)


def _vec3(x, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be 3 finite numbers [m], found {x!r}")
    return a
