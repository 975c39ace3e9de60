"""``rossgc fly``: the built-in SITL and the flight service on loopback, flying the paper's two
evaluations (§V-A, §V-B) PD-only and PD+NN with the shipped certificate and policy, then a table.

Profiles (--profile, sim/profile.py):
    realistic  (default) the SITL as unkind as real simulators (two control periods of actuation
               delay, 200 ms old GPS stamped at send time and told to the estimator, the first fix
               after 2 s, a 2 m/s wind with gusts, sensor biases, a compliant ground) and the files
               certified for that loop: certificates/iris-sampled.json (schema 2: 4 ms ZOH, the delay,
               the motor lag, integral action), its vehicle vehicles/iris-lqi.toml and
               policies/iris-lqi.npz. Each scenario is a whole flight from the ground
               (rossgc_mav/flight/scripted.py): disarmed until the estimate has converged, arm, take
               off to 2 m, hover 3 s, the scenario 2 m up, land, the land detector's disarm.
    ideal      the paper's runs: from a hover at the reference altitude (state 0, no ground plane),
               the ideal plant, certificates/iris.json (schema 1) and policies/iris.npz.

Scenarios (each its own simulator on a free 127.0.0.1 port, lockstep, physics 500 Hz, alpha
drawn uniformly in the vehicle's box every physics step as in the paper):
    step     (up to 40 s, --step-s) to [1.4, 0, 0] m from the hover point. PD-only takes the step
             (ideal: raw, the paper's nominal run; realistic: as an offboard setpoint, through the
             commander's setpoint shaper as every client setpoint); PD+NN moves the setpoint along the line through the
             reference governor (V <= 0.5 c, --governor-fraction) so that the NN stays inside the
             certified set (--no-governor gives it the raw step: the monitor then flies PD
             until V <= 0.8 c).
    s-traj   (up to 25 s, --s-traj-s) the Table 6 waypoints through the min-snap trajectory, the target
             being the next sample's position; governed the same way for PD+NN.
A scenario ends at its duration or once the path's end is reached and the vehicle has stayed within
the settling band of it (below 0.1 m/s) for 3 s. Table (over the scenario only, from the ground too):
settling time (position error stays within 2 % of the 1.4 m step to the end: rossgc_mav.apps.experiments,
shared with tools/evaluate_policy.py), RMS / max / final position error (SITL truth against the final
target for the step, against the commanded reference for the trajectory), NN fallbacks, % of steps
with V <= c, when the path's end was reached and how far along the path (lam / lam_end) the
reference got by the end; from the ground also the altitude estimate's error at touchdown and the
time from touchdown to the disarm. The governed references wait while V > 0.5 c: in the realistic
profile's steady wind the integrators and the tilt that hold the wind already put V above c (the
certificate's model has no wind), so the governed rows stay at their start (``--wind 0`` flies them).
Writes runs/<UTC time>/<scenario>.mcap, summary.json and the report PNGs (rossgc_mav.apps.report).

Scenarios run two at a time in forked worker processes (the machine's two cores).
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from rossgc_mav.apps.experiments import (SETTLING_BAND, STEP_SIZE_M, STEP_TARGET_M, position_error_m, rms,
                                         s_trajectory, settling_time_s)
from rossgc_mav.core import paths
from rossgc_mav.flight.estimation.estimators import ESTIMATORS

__all__ = ["Scenario", "add_arguments", "fly_scenario", "run", "scenarios"]

GOVERNOR_FRACTION = 0.5
PHYSICS_RATE_HZ = 500.0  # RK4 at 2 ms: ample for the 0.02 s motor lag, and half the cost of 1 kHz
FLY_ALTITUDE_M = 2.0  # from the ground: takeoff altitude, where the scenarios are flown [m]
HOVER_S = 3.0  # held after the takeoff before the scenario starts [s]
LIFECYCLE_S = 40.0  # sim time allowed on top of a scenario for arming, takeoff, hover and landing [s]
TOUCHDOWN_Z_M = 0.02  # touchdown: the first step of the landing with the SITL's z at most this [m]
# the files each profile flies by default: the sampled-data certificate for the loop with its delay
PROFILE_FILES = {"realistic": ("iris-sampled.json", "iris-lqi.npz"), "ideal": ("iris.json", "iris.npz")}


@dataclass(frozen=True)
class Scenario:
    name: str  # file stem
    kind: str  # "step" | "s-traj"
    nn: bool
    governed: bool
    duration_s: float


STEP_S, TRAJ_S, SHORT_S = 40.0, 25.0, 3.0  # the longest each scenario flies [s of simulated time]


def scenarios(short: bool, governor: bool, with_nn: bool, step_s: float = STEP_S,
              traj_s: float = TRAJ_S) -> list[Scenario]:
    if short:
        step_s = traj_s = SHORT_S
    out = []
    for kind, dur in (("step", step_s), ("s-traj", traj_s)):
        out.append(Scenario(f"{kind}_pd", kind, False, False, dur))
        if with_nn:
            out.append(Scenario(f"{kind}_pdnn", kind, True, governor, dur))
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=None,
                   help="vehicle TOML (default: the one the certificate names, else vehicles/iris.toml)")
    p.add_argument("--profile", choices=tuple(PROFILE_FILES), default="realistic",
                   help="SITL profile (sim/profile.py; default %(default)s): realistic flies from the ground (arm, "
                        "take off, the scenario, land, disarm) with delay, GPS delay, wind and biases; ideal is "
                        "the paper's in-air runs on the ideal plant")
    p.add_argument("--wind", type=float, default=None, metavar="M_S",
                   help="mean wind speed [m/s] (gusts as the profile's; 0: still air); default the profile's")
    p.add_argument("--certificate", default=None,
                   help="default certificates/" + " or ".join(f"{c} ({k})" for k, (c, _) in PROFILE_FILES.items()))
    p.add_argument("--policy", default=None,
                   help="default policies/" + " or ".join(f"{pol} ({k})" for k, (_, pol) in PROFILE_FILES.items()))
    p.add_argument("--out", default=None, help="output directory (default runs/<UTC time>)")
    p.add_argument("--short", action="store_true", help="3 s per scenario (smoke test)")
    p.add_argument("--step-s", type=_positive, default=STEP_S,
                   help="longest step run [s simulated] (default %(default)s; it ends once settled)")
    p.add_argument("--s-traj-s", type=_positive, default=TRAJ_S,
                   help="longest S-trajectory run [s simulated] (default %(default)s; the governed PD+NN "
                        "run needs about 125 to finish the path)")
    p.add_argument("--no-governor", action="store_true", help="PD+NN takes the raw step / timed trajectory")
    p.add_argument("--governor-fraction", type=float, default=GOVERNOR_FRACTION,
                   help="the governor keeps V <= FRACTION * c (default %(default)s; the monitor re-engages at 0.8)")
    p.add_argument("--alpha", default="random", help="random | off | fixed:a,b,c,d (plant variation)")
    p.add_argument("--source", choices=tuple(ESTIMATORS), default="sensors")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mass-scale", type=_positive_scale, default=1.0,
                   help="the simulated plant's mass / the vehicle file's (default 1; e.g. 1.1: 10 %% heavier than "
                        "the controller and the certificate assume)")
    p.add_argument("--no-report", action="store_true", help="skip the PNGs")
    p.add_argument("--jobs", type=int, default=2, help="scenarios flown at once (default 2)")


def _positive_scale(text: str) -> float:
    x = float(text)
    if not 0.5 <= x <= 2.0:
        raise argparse.ArgumentTypeError(f"must be a mass ratio in [0.5, 2], found {text!r}")
    return x


def _positive(text: str) -> float:
    x = float(text)
    if not x > 0 or not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, found {text!r}")
    return x


def run(args: argparse.Namespace) -> int:
    from rossgc_mav.artifacts.flight_setup import StartupError, default_vehicle, load_setup

    t_wall = time.monotonic()
    cert_default, policy_default = PROFILE_FILES[args.profile]
    args.certificate = args.certificate or str(paths.CERTIFICATES / cert_default)
    args.policy = args.policy or str(paths.POLICIES / policy_default)
    vehicle_path = args.vehicle or default_vehicle(args.certificate)
    cert_path = args.certificate if Path(args.certificate).exists() else None
    policy_path = args.policy if (cert_path and Path(args.policy).exists()) else None
    try:
        setup = load_setup(vehicle_path, cert_path, policy_path)  # checked once; the workers fly this copy
    except StartupError as e:
        print(f"rossgc fly: refusing to fly: {e}", file=sys.stderr)
        return 2
    if cert_path is None:
        print(f"rossgc fly: {args.certificate} not found: PD only, V not monitored", file=sys.stderr)
    elif policy_path is None:
        print(f"rossgc fly: {args.policy} not found: PD only", file=sys.stderr)
    out = Path(args.out) if args.out else paths.RUNS / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    out.mkdir(parents=True, exist_ok=True)
    todo = scenarios(args.short, governor=not args.no_governor, with_nn=policy_path is not None,
                     step_s=args.step_s, traj_s=args.s_traj_s)
    profile = profile_named(args.profile, args.wind)
    jobs = [(sc, setup, out, args.alpha, args.source, args.seed, not args.no_report, args.governor_fraction,
             profile, args.mass_scale) for sc in todo]
    _preload(setup.vehicle)
    if args.jobs > 1 and len(jobs) > 1:
        with mp.get_context("fork").Pool(min(args.jobs, len(jobs))) as pool:
            results = pool.starmap(fly_scenario, jobs)
    else:
        results = [fly_scenario(*j) for j in jobs]
    (out / "summary.json").write_text(json.dumps(results, indent=1) + "\n")
    wind = profile.wind
    print(f"profile {args.profile} (wind {'none' if wind is None else f'{wind.mean_m_s:g} m/s'}); vehicle {setup.vehicle.source}; certificate {cert_path or '-'}; "
          f"policy {policy_path or '-'}" + (f"; plant mass x{args.mass_scale:g}" if args.mass_scale != 1.0 else ""))
    print(_table(results))
    pngs = sum(r["plots"] for r in results)
    print(f"rossgc fly: {len(todo)} logs, {pngs} plots, summary.json in {out} ({time.monotonic() - t_wall:.1f} s)")
    return 0 if all(r["completed"] for r in results) else 1


def profile_named(name: str, wind_m_s: float | None):
    """The SITL profile ``name`` (sim/profile.py), its mean wind replaced by wind_m_s [m/s] when given."""
    from sim.profile import PROFILES
    from sim.wind import WindSpec

    p = PROFILES[name]
    if wind_m_s is None:
        return p
    return replace(p, wind=replace(p.wind or WindSpec(), mean_m_s=wind_m_s) if wind_m_s else None)


def _preload(vehicle) -> None:
    """Import the heavy modules (filterpy pulls in scipy.stats) and load the compiled kernels
    (compiled once on a fresh machine) before the workers fork, so that they inherit them."""
    import importlib

    from sim.plant import Plant

    from rossgc_mav.flight.estimation.estimators import make_estimator

    for heavy in ("rossgc_mav.apps.report", "rossgc_mav.flight.log.flightlog"):  # imported for their import time
        importlib.import_module(heavy)
    Plant(vehicle).truth()
    make_estimator("sensors", gravity_m_s2=vehicle.gravity_m_s2)


def fly_scenario(sc: Scenario, setup, out: Path, alpha: str, source: str, seed: int, plots: bool = True,
                 governor_fraction: float = GOVERNOR_FRACTION, profile=None, mass_scale: float = 1.0) -> dict:
    """Fly one scenario with the checked ``setup`` (artifacts.flight_setup.FlightSetup) against its own SITL in this
    process, on the SITL ``profile`` (a sim.profile.SimProfile; None: ideal, the paper's in-air runs;
    any other flies from the ground), the plant mass_scale times as heavy as the vehicle file says; log
    it to <out>/<name>.mcap, plot it to <out>/<name>-report/, return its metrics."""
    from sim.plant import AlphaSpec
    from sim.profile import IDEAL
    from sim.px4_sim import Px4Sim

    from rossgc_mav.flight import reference as refmod
    from rossgc_mav.flight.log.flightlog import FlightLog
    from rossgc_mav.flight.stack import build_stack
    from rossgc_mav.links.px4 import Px4Link

    cert = setup.certificate
    gov = refmod.Governor(cert.P, cert.level, governor_fraction) if (sc.governed and cert is not None) else None
    flown = setup if sc.nn else replace(setup, policy=None)
    sim_profile = profile or IDEAL
    ground = sim_profile.name != "ideal"
    plant = replace(setup.vehicle, mass_kg=setup.vehicle.mass_kg * mass_scale)  # the controller keeps the file's
    if ground:  # from the ground: ground level 0, the vehicle resting on it, disarmed
        sim = Px4Sim.for_vehicle(plant, ("127.0.0.1", 0), lockstep=True, seed=seed,
                                 alpha=AlphaSpec.parse(alpha), physics_rate_hz=PHYSICS_RATE_HZ, profile=sim_profile)
    else:  # the paper's runs: from a hover at the reference altitude, no ground plane
        sim = Px4Sim.for_vehicle(plant, ("127.0.0.1", 0), lockstep=True, seed=seed,
                                 alpha=AlphaSpec.parse(alpha), ground_z_m=None,
                                 initial_thrusts_N=setup.model.hover_thrust, physics_rate_hz=PHYSICS_RATE_HZ)
    n, e, _ = sim.sensors.earth_field_ned
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", home=sim.sensors.home)
    log_path = Path(out) / f"{sc.name}.mcap"
    log = FlightLog(log_path)
    common = dict(source=source, mag_declination_rad=math.atan2(e, n), log=log, truth=lambda: sim.truth.state,
                  keep_history=True)
    path = _path(sc, gov, FLY_ALTITUDE_M if ground else 0.0)
    if ground:
        from rossgc_mav.flight.failsafe.policy import FailsafeConfig
        from rossgc_mav.flight.scripted import FlightPlan, ScriptedFlight

        may_arm = cert is not None or flown.policy is None  # PD alone needs no certificate
        made = []
        stack = build_stack(flown, link, gcs=lambda arming: made.append(ScriptedFlight(
            arming, path, FlightPlan(FLY_ALTITUDE_M, HOVER_S), certificate_ok=may_arm)) or made[0],
            failsafe=FailsafeConfig(), gps_delay_s=sim_profile.gps_delay_s, **common)
        flight, until, duration = made[0], _Landed(made[0], sc.duration_s), sc.duration_s + LIFECYCLE_S
    else:
        stack = build_stack(flown, link, path, **common)
        flight, until, duration = None, _Settled(), sc.duration_s
    sim.start_thread()
    try:
        summary = stack.service.run(duration, wall_timeout_s=300.0, until=until)
    finally:
        sim.stop()
        sim.close()
        log.close()
        link.close()
    return {**_metrics(sc, stack.loop, summary, flight), "profile": sim_profile.name,
            "plots": _report(log_path) if plots else 0}


def _path(sc: Scenario, gov, altitude_m: float):
    """The scenario's reference, flown altitude_m [m] up: the step (raw for PD, along the line
    through the governor for PD+NN) or the S-trajectory."""
    from rossgc_mav.flight import reference as refmod
    from rossgc_mav.apps.serve import SENSOR_PERIOD_S

    up = np.array([0.0, 0.0, altitude_m])
    if sc.kind == "step":
        target = np.asarray(STEP_TARGET_M) + up
        if gov is None:
            return refmod.setpoint(target)
        return refmod.line(up if altitude_m == 0 else None, target, 2.0, governor=gov)
    return refmod.trajectory(s_trajectory(), SENSOR_PERIOD_S, governor=gov, offset_m=up)


class _Landed:
    """Stop condition of a flight from the ground: the path ends once settled (:class:`_Settled`) or
    after its duration, the scripted flight lands, and the run ends GROUND_S after the disarm
    (or at an abort)."""

    GROUND_S = 1.0

    def __init__(self, flight, path_s: float):
        self.flight, self.path_s, self.settled = flight, path_s, _Settled()

    def __call__(self, rec) -> bool:
        f = self.flight
        if f.phase == "path" and (self.settled(rec) or rec.t_s - f.times["path"] >= self.path_s):
            f.finish()
        return f.done and rec.t_s - f.times[f.phase] >= self.GROUND_S


class _Settled:
    """Stop condition: the path's end reached and the vehicle (SITL truth) within the settling band
    of it, below 0.1 m/s, for HOLD_S: the rest of a long run would add nothing to the table."""

    HOLD_S = 3.0

    def __init__(self):
        self.band = SETTLING_BAND * STEP_SIZE_M
        self.since = None

    def __call__(self, rec) -> bool:
        ok = rec.reference.done and rec.truth is not None and \
            float(np.linalg.norm(rec.truth[0:3] - rec.reference.state[0:3])) < self.band and \
            float(np.linalg.norm(rec.truth[6:9])) < 0.1
        self.since = (self.since if self.since is not None else rec.t_s) if ok else None
        return self.since is not None and rec.t_s - self.since >= self.HOLD_S


def _metrics(sc: Scenario, loop, summary, flight=None) -> dict:
    """The table's numbers; with a scripted flight (from the ground) over its path phase, plus the
    touchdown: estimate altitude error then and the time from it to the disarm."""
    h = loop.history
    td_err = disarm_s = math.nan
    if flight is not None:
        t_path, t_land = flight.times.get("path", math.inf), flight.times.get("landing", math.inf)
        after = [r for r in h if r.t_s >= t_land]
        h = [r for r in h if t_path <= r.t_s < t_land] or h[-1:]
        touch = next((r for r in after if r.truth[2] <= TOUCHDOWN_Z_M), None)
        if touch is not None:
            td_err = abs(float(touch.estimate.state[2] - touch.truth[2]))
            disarm_s = flight.times.get("landed", math.nan) - touch.t_s
    t = np.array([r.t_s for r in h])
    t = t - t[0]
    pos = np.array([r.truth[0:3] for r in h])
    if sc.kind == "step":
        err = position_error_m(pos, np.asarray(STEP_TARGET_M) + _flown_offset(flight))
        settle = settling_time_s(t, err, STEP_SIZE_M)
    else:
        err = position_error_m(pos, np.array([r.reference.state[0:3] for r in h]))
        settle = math.nan
    done = next((float(ti) for ti, r in zip(t, h) if r.reference.done), math.nan)
    ref = loop.reference if flight is None else flight.path
    lam_end = ref.lam_end
    path_pct = 100.0 if lam_end == 0 else 100.0 * h[-1].reference.lam / lam_end
    level = loop.monitor.level
    certified = math.nan if loop.P is None else 100.0 * float(np.mean([r.V <= level for r in h]))
    completed = summary.stopped_by in ("duration", "condition") and (flight is None or flight.phase == "landed")
    return {"scenario": sc.name, "kind": sc.kind, "controller": "PD+NN" if sc.nn else "PD", "governed": sc.governed,
            "duration_s": float(t[-1]), "settling_s": settle, "rms_error_m": rms(err),
            "max_error_m": float(err.max()), "final_error_m": float(err[-1]), "fallbacks": summary.fallbacks,
            "certified_pct": certified, "path_done_s": done,
            "path_pct": path_pct, "steps": summary.steps, "sim_s": summary.sim_time_s,
            "wall_s": summary.wall_time_s, "completed": completed,
            "mode_end": summary.final_mode, "link_drops": summary.link_drops,
            "phase_end": None if flight is None else flight.phase,
            "touchdown_error_m": td_err, "disarm_after_touchdown_s": disarm_s}


def _flown_offset(flight) -> np.ndarray:
    return np.array([0.0, 0.0, 0.0 if flight is None else FLY_ALTITUDE_M])


def _fmt(x, spec: str) -> str:
    """format(x, spec), or "-" right-aligned to the same width when x is missing."""
    missing = x is None or (isinstance(x, float) and math.isnan(x))
    return format("-", ">" + spec.split(".")[0]) if missing else format(x, spec)


def _table(rows: list[dict]) -> str:
    head = (f"{'scenario':<12} {'controller':<10} {'gov':<4} {'settle s':>8} {'rms m':>7} {'max m':>7} "
            f"{'final m':>7} {'fallbk':>6} {'V<=c %':>7} {'path done s':>11} {'path %':>6} {'td err m':>8} "
            f"{'disarm s':>8} {'sim/wall':>8}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['kind']:<12} {r['controller']:<10} {'yes' if r['governed'] else 'no':<4} "
                     f"{_fmt(r['settling_s'], '8.2f')} {r['rms_error_m']:7.3f} {r['max_error_m']:7.3f} "
                     f"{r['final_error_m']:7.3f} {r['fallbacks']:6d} {_fmt(r['certified_pct'], '7.1f')} "
                     f"{_fmt(r['path_done_s'], '11.2f')} {r['path_pct']:6.1f} {_fmt(r['touchdown_error_m'], '8.3f')} "
                     f"{_fmt(r['disarm_after_touchdown_s'], '8.2f')} {r['sim_s'] / r['wall_s']:7.1f}x")
    lines.append(f"settle: position error stays below {SETTLING_BAND:.0%} of the step; errors are SITL truth vs the "
                 "final target (step) or the commanded reference (s-traj)")
    if any(r["phase_end"] is not None for r in rows):
        lines.append("from the ground: the columns cover the scenario (after arming, takeoff and a hover); td err: the "
                     "altitude estimate's error at touchdown; disarm: touchdown to the land detector's disarm")
    return "\n".join(lines)


def _report(log_path: Path) -> int:
    """PNGs of one log (rossgc_mav.apps.report) in <log stem>-report/ next to it; returns their number."""
    from rossgc_mav.flight.log.flightlog import read_log
    from rossgc_mav.apps.report import make_figures

    d = log_path.with_name(log_path.stem + "-report")
    d.mkdir(exist_ok=True)
    figures = make_figures(read_log(log_path))
    for name, fig in figures.items():
        fig.savefig(d / f"{name}.png", dpi=100)
    return len(figures)
