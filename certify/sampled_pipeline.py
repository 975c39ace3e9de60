"""Sampled-data certification (schema ``rossgc-certificate/2``): lifted loop -> sound bounds ->
one-period LMI -> largest L by bisection -> invariant level set -> certificate -> independent check.
"""
from __future__ import annotations

import datetime as _dt

from dataclasses import dataclass, field

import numpy as np

from rossgc_mav.core.model import QuadModel
from rossgc_mav.core.vehicle import N_INPUT, N_STATE, Vehicle

from .bounds import SectorBounds
from .sampled import Lifted, lift, spectral_radius, timing_of
from .sampled_bounds import centres, jacobian_bounds
from .sampled_lmi import (SampledResult, build_problem, max_state_norm, region_functionals, region_matrix,
                          sampled_level, solve_margin, solve_sampled)

__all__ = ["Region", "SampledOutcome", "certify_sampled", "drift_bound", "motor_margin", "torque_functionals", "z_scale"]

N, NU = N_STATE, N_INPUT
SHAPE_WEIGHTS = np.r_[[10.0] * 3, [1.0] * 3, [10.0] * 3, [1.0] * 3]  # position and velocity first
DRIFT_ROOM = 0.9  # the SDP shapes the set inside 90 % of the angle/rate box: room for one period's drift


@dataclass(frozen=True)
class Region:
    """Where the sector bounds hold: |phi|, |theta| <= angle_rad, |psi| <= yaw_rad, |p|, |q|, |r| <=
    rate_rad_s, |sum of rotor thrust deviations| <= thrust_dev_N (for T and every queued command)."""

    angle_rad: float
    yaw_rad: float
    rate_rad_s: float
    thrust_dev_N: float

    def as_dict(self) -> dict:
        return {"angle_rad": self.angle_rad, "yaw_rad": self.yaw_rad, "rate_rad_s": self.rate_rad_s,
                "thrust_dev_N": self.thrust_dev_N}


def motor_margin(model: QuadModel) -> np.ndarray:
    """(4,) per motor: the thrust deviation from hover [N] that keeps it inside its limits both ways."""
    v = model.vehicle
    return np.minimum(v.max_thrust_N - model.hover_thrust, model.hover_thrust - v.min_thrust_N)


def torque_functionals(model: QuadModel, lif: Lifted, region: Region, rate_room: float):
    """(a (6, nz), b (6,)): what the level set must keep to leave (1 - rate_room) of the rate bound for
    one period's drift (:func:`drift_bound`): the torque M_k T of the rotor thrusts and M_k of the held
    command, k = roll, pitch, yaw, within (1 - rate_room) R - h gyro_k over h (1 + alpha) / I_k. For the
    shaping step only (the level set is then sized by :func:`certify.sampled_lmi.sampled_level` with the
    full drift bound)."""
    v = model.vehicle
    h, R = lif.timing.period_s, region.rate_rad_s
    I = v.inertia
    amax = 1.0 + max(abs(a) for a in (*v.alpha_lower, *v.alpha_upper))
    gyro = np.array([abs(I[1] - I[2]) / I[0], abs(I[2] - I[0]) / I[1], abs(I[0] - I[1]) / I[2]]) * R * R
    held = lif.V[:, :lif.nz]
    A, b = [], []
    for k in (1, 2, 3):
        room = max((1.0 - rate_room) * R - h * gyro[k - 1], 1e-3 * R) * I[k - 1] / (h * amax)
        aT = np.zeros(lif.nz)
        aT[lif.sl("T")] = model.M[k]
        A += [aT, model.M[k] @ held]
        b += [room, room]
    return np.array(A), np.array(b)


def drift_bound(model: QuadModel, lif: Lifted, P: np.ndarray, region: Region, L: float,
                state_scale: np.ndarray | None = None):
    """drift(c) -> (k,): how far one period can move each region functional from its value at
    the sample (only the angles and rates drift; thrusts and commands are bounded directly).

    Angles: the kinematics on the region box. Rates: gyroscopic terms plus the largest torque
    (1 + alpha) M_k T(t), T(t) between T(0) and the held command, over the level set."""
    v = model.vehicle
    h, d = lif.timing.period_s, lif.timing.delay_periods
    A, R = region.angle_rad, region.rate_rad_s
    I = v.inertia
    amax = 1.0 + max(abs(a) for a in (*v.alpha_lower, *v.alpha_upper))
    Pinv = np.linalg.inv(P)
    M = model.M
    held = lif.V[:, :lif.nz]  # held command as a map of z (+ u_NN when d = 0)
    nn = L * max_state_norm(Pinv, state_scale) if d == 0 else 0.0  # max |u_NN| over the set
    reach = []
    for k in (1, 2, 3):
        aT = np.zeros(lif.nz)
        aT[lif.sl("T")] = M[k]
        av = M[k] @ held
        reach.append(max(np.sqrt(aT @ Pinv @ aT), np.sqrt(av @ Pinv @ av) + np.linalg.norm(M[k]) * nn))
    gyro = np.array([abs(I[1] - I[2]) / I[0], abs(I[2] - I[0]) / I[1], abs(I[0] - I[1]) / I[2]]) * R * R
    ang = h * np.array([R * (1 + 2 * np.tan(A)), 2 * R, 2 * R / np.cos(A)])

    def drift(c: float) -> np.ndarray:
        out = np.zeros(6 + 5 * (d + 1))
        out[:3] = ang
        out[3:6] = h * (gyro + amax * np.sqrt(c) * np.array(reach) / I)
        return out
    return drift


@dataclass
class SampledOutcome:
    lifted: Lifted | None
    result: SampledResult | None
    L: float
    level: float
    level_info: dict
    region: Region
    bounds: SectorBounds | None
    history: list = field(default_factory=list)  # {"L", "step", "feasible", "solve_s"} per solve
    refused: str | None = None  # why nothing was certified
    spectral_radius: float = float("nan")
    L_margin: float = 0.0  # largest L whose decrease LMI alone is feasible (the shaped set may use less)
    state_scale: np.ndarray | None = None  # the weighted state norm L is measured in (None: SI)


def z_scale(lif: Lifted, region: Region, model: QuadModel) -> np.ndarray:
    """(nz,) typical size of each lifted coordinate [SI]: what the SDP is conditioned on."""
    s = np.r_[[0.2] * 3, [region.angle_rad, region.angle_rad, region.yaw_rad], [0.3] * 3, [region.rate_rad_s] * 3]
    m = 0.5 * float(np.min(motor_margin(model)))
    return np.r_[s, [m] * (NU * (lif.timing.delay_periods + 1)), [0.2] * lif.n_int]


def certify_sampled(vehicle: Vehicle, K: np.ndarray, Ki: np.ndarray | None, region: Region, L_max: float = 2.0,
                    L_min: float = 0.01, iters: int = 6, progress=None, remainder_norm: str = "si",
                    rate_room: float | None = None, state_scale: np.ndarray | None = None) -> SampledOutcome:
    """The largest L whose one-period decrease LMI is feasible (bisection in log L on [L_min, L_max],
    :func:`certify.sampled_lmi.solve_margin`), then the level set: shaped for size at that L (or at
    0.7, 0.5, 0.35 of it when the shaped solve fails), else the margin solve's own P. remainder_norm:
    the norm of the Groenwall remainder (:func:`certify.sampled_lmi.build_problem`). rate_room: None shapes
    the set inside DRIFT_ROOM of the angle and rate bounds; a number in (0, 1) shapes it inside that
    share of the rate bound and keeps the torques of the rotor thrusts and held commands small enough
    for one period's drift to fit the rest (:func:`torque_functionals`; a vehicle with a large angular
    authority per newton needs it). Either way the level set is then sized with the full drift bound.
    state_scale: L from ||s / state_scale||_2 (:func:`certify.sampled.state_scale_from_groups`), None: SI."""
    model = QuadModel.from_vehicle(vehicle)
    timing = timing_of(vehicle)
    say = progress or (lambda m: None)
    out = SampledOutcome(None, None, 0.0, 0.0, {}, region, None,
                         spectral_radius=spectral_radius(model, K, Ki, timing),
                         state_scale=None if state_scale is None else np.asarray(state_scale, float))
    if timing.delay_periods == 0:  # u_NN(s_k) would act within the period of s_k: not the lifted form here
        out.refused = ("actuation_delay_periods = 0: the schema-2 certificate (and its checker's closed-form "
                       "worst u_NN) covers loops whose command acts at least one period after its state")
        return out
    if out.spectral_radius >= 1.0:
        out.refused = (f"the linear loop is unstable with the vehicle's timing (period {timing.period_s:g} s, delay "
                       f"{timing.delay_periods} periods, motor lag {timing.motor_tau_s:g} s): spectral radius "
                       f"{out.spectral_radius:.5f} >= 1")
        return out
    b = jacobian_bounds(model, region.angle_rad, region.yaw_rad, region.rate_rad_s, region.thrust_dev_N,
                        vehicle.alpha_lower, vehicle.alpha_upper)
    lif = lift(model, K, Ki, timing, centres(b))
    zs = z_scale(lif, region, model)
    A_reg, b_reg, names = region_functionals(lif, region.angle_rad, region.yaw_rad, region.rate_rad_s,
                                             region.thrust_dev_N, model)
    mm = motor_margin(model)

    def problem(L):
        return build_problem(lif, b, L, zs, remainder_norm=remainder_norm, state_scale=state_scale)

    def record(step, L, res):
        out.history.append({"step": step, "L": float(L), "feasible": res.feasible, "solve_s": res.solve_s})
        say(f"L={L:.4g} {step}: {'feasible' if res.feasible else 'infeasible'} ({res.solve_s:.1f} s)")
        return res

    margin_res = record("decrease", L_min, solve_margin(problem(L_min), zs))
    if not margin_res.feasible:
        what = ("is infeasible" if margin_res.status in ("optimal", "optimal_inaccurate", "infeasible")
                else f"could not be solved (Clarabel: {margin_res.status}, every setting tried)")
        out.refused = f"the one-period decrease LMI {what} at L = {L_min:g} on the region {region.as_dict()}"
        return out
    lo, hi = L_min, L_max
    for _ in range(iters):
        mid = float(np.sqrt(lo * hi))
        r = record("decrease", mid, solve_margin(problem(mid), zs))
        if r.feasible:
            lo, margin_res = mid, r
        else:
            hi = mid
    out.L_margin = lo
    shrink = np.ones(len(b_reg))
    shrink[:6] = DRIFT_ROOM
    A_shape = A_reg
    if rate_room is not None:
        if not 0.0 < rate_room < 1.0:
            raise ValueError(f"rate_room must be in (0, 1), found {rate_room!r}")
        shrink[3:6] = rate_room
        A_t, b_t = torque_functionals(model, lif, region, rate_room)
        A_shape = np.r_[A_reg, A_t]
    candidates = []
    for k in (1.0, 0.7, 0.5, 0.35):
        L = lo * k
        b_shape = b_reg * shrink if rate_room is None else np.r_[b_reg * shrink, b_t]
        r = record("shaped", L, solve_sampled(problem(L),
                                              region_matrix(lif, A_shape, b_shape, mm, L, state_scale=state_scale), zs,
                                              weights=SHAPE_WEIGHTS))
        if r.feasible:
            candidates.append((L, r, "shaped"))
            break
    candidates.append((lo, margin_res, "decrease margin"))
    L, res, how = candidates[0]
    c, info = sampled_level(lif, res.P, L, A_reg, b_reg, names, mm,
                            drift_bound(model, lif, res.P, region, L, state_scale), state_scale)
    out.lifted, out.result, out.L, out.level, out.bounds = lif, res, L, c, b
    out.level_info = {**info, "P_from": how}
    return out


def norm_text(state_scale: np.ndarray | None) -> str:
    """What L is measured in, in words."""
    if state_scale is None:
        return "the l2 norm of s in SI units (m, rad, m/s, rad/s)"
    g = np.asarray(state_scale)[::3]
    return (f"||s / state_scale||_2 with state_scale {g[0]:g} m, {g[1]:g} rad, {g[2]:g} m/s, {g[3]:g} rad/s "
            "(position, attitude, velocity, rate; L: N per unit of that norm, the same in any units)")


def assumptions(vehicle: Vehicle, timing, integral: bool, state_scale: np.ndarray | None = None) -> str:
    return (
        f"Loop as it runs: one control step every {timing.period_s:g} s on the sampled state (exact, no estimator), "
        f"the command held (zero-order hold) from {timing.delay_periods} periods after the state it answers, each "
        f"rotor thrust following it with a first-order lag of {timing.motor_tau_s:g} s (thrust linear in that state; "
        "the thrust curve is inverted exactly). Plant: paper eq. (10), standard ZYX kinematics, no motor saturation "
        "(the level set keeps every command and thrust inside the limits). alpha: the 'thrust_deviation' reading "
        "(alpha scales the wrench deviation from hover), alpha(t) arbitrary in time within the box; a constant "
        "literal (total-thrust) alpha is the same loop about its shifted equilibrium when integral action is on, "
        "with the motor margins reduced accordingly (not part of this claim). "
        f"Control law u = hover + M^-1 (K s + K_i iota) + pi_NN(s), iota_(k+1) = iota_k + h (x, y, z, psi) error"
        f"{'' if integral else ' (no integrators here)'}; pi_NN(0) = 0, Lipschitz L from {norm_text(state_scale)} "
        "to the l2 norm of the rotor thrust [N]. Route: V(z_(k+1)) <= (1 - kappa) V(z_k) on the lifted state by an S-procedure with "
        "sound interval secant bounds of the nonlinearity over the region (structured: alpha and the thrust tilt "
        "as scalar channels), T(t) an exact convex combination of T(0) and the held command, and a Groenwall "
        "bound of the rest of the period's flow (eps_s, eps_T)."
    )


def certificate_from_outcome(vehicle: Vehicle, K, Ki, out: SampledOutcome):
    """The schema-2 certificate of a successful :func:`certify_sampled` (verified False until checked)."""
    from rossgc_mav.artifacts.sampled_certificate import SampledCertificate

    t = out.lifted.timing
    r, prob = out.result, out.result.problem
    extra = {
        "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "norm": f"L is measured from {norm_text(out.state_scale)} to the l2 norm of the rotor-thrust deviation [N]",
        "alpha_model": "thrust_deviation (alpha(t) arbitrary in the box)",
        "sector_lower": out.bounds.lo.tolist(), "sector_upper": out.bounds.hi.tolist(),
        "channels": [{"kind": ch.kind, "row": ch.row, "c": ch.c.tolist(), "lo": ch.lo, "hi": ch.hi}
                     for ch in out.bounds.channels],
        "multipliers": {"lambda": r.lam.tolist(), "gamma": r.gamma},
        "remainder": {"eps_s": prob.eps_s, "eps_T": prob.eps_T,
                      "norm": "si" if prob.r_weight is None else "z_scale"}, "kappa": prob.kappa,
        "z_scale": z_scale(out.lifted, out.region, QuadModel.from_vehicle(vehicle)).tolist(),
        "lmi_max_eig_scaled": r.max_eig, "lmi_margin_scaled": r.margin,
        "level_info": out.level_info, "L_decrease_feasible": out.L_margin,
        "spectral_radius_nominal": out.spectral_radius,
        "search_history": out.history,
    }
    return SampledCertificate(vehicle=vehicle.to_dict(), timing={"period_s": t.period_s, "delay_periods":
                              t.delay_periods, "motor_tau_s": t.motor_tau_s}, nominal_gain=np.asarray(K, float),
                              integral_gain=None if Ki is None else np.asarray(Ki, float), lipschitz_bound=out.L,
                              P=out.result.P, level=out.level, region=out.region.as_dict(),
                              assumptions=assumptions(vehicle, t, Ki is not None, out.state_scale), verified=False,
                              extra=extra, state_scale=out.state_scale)
