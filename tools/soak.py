"""Soak: a long lockstep flight of the service through waypoints against the built-in SITL, with
the fault proxy (sim/fault_proxy.py) between them cycling faults, then a summary.

    python tools/soak.py --minutes 10 [--seed 0] [--no-policy] [--alpha random]

    service (Px4Link) <-> FaultProxy <-> Px4Sim (lockstep, alpha drawn per physics step)

Fault cycle, driven by simulated time (one phase after another, repeated): clean, loss 5 %,
duplicates 20 %, reordering 10 %, delay 2 ms + jitter 2 ms, a stall of each direction
(0.2-2 s of wall time), a 5 s GPS dropout (HIL_GPS dropped). Lossy phases are short: in
lockstep each lost message costs the simulator's 0.5 s resend timeout of wall time.

Reference: a square of 2 m sides with 0.5 m altitude changes, 6 s per leg, through the
min-snap trajectory (reference governor at V <= 0.5 c with a policy).

The failsafe acts (rossgc_mav.flight.failsafe.supervisor, as `rossgc serve` flies it): stale data or an
unhealthy estimate switches the NN off and holds; longer, it hovers and then lands; good data for
0.5 s resumes. In lockstep a stall or a loss does not age the data on the sensor clock (the
simulator waits), so here the GPS dropout is what triggers it.

Printed: faults injected (per kind), NN fallbacks, failsafe transitions, max V/c,
max position error (SITL truth vs the reference), messages rejected (link drops + estimator
rejections), crashes (exceptions in simulator / proxy / service, non-finite motor commands):
must be 0. Exit status 0 iff there were none and the flight lasted the requested time.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

__all__ = ["Phase", "PHASES", "main", "waypoint_reference"]

LEG_S = 6.0
SQUARE_M = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.5], [2.0, 2.0, 0.0], [0.0, 2.0, 0.5]])
STALL_RANGE_S = (0.2, 2.0)


@dataclass(frozen=True)
class Phase:
    name: str
    duration_s: float  # simulated [s]
    faults: dict  # FaultConfig keyword arguments (both directions), or {}
    stall: bool = False  # stall one direction once at the start
    gps_dropout: bool = False


PHASES = (
    Phase("clean", 20.0, {}),
    Phase("loss 5%", 1.0, {"loss": 0.05}),
    Phase("clean", 5.0, {}),
    Phase("duplicates 20%", 10.0, {"duplicate": 0.2}),
    Phase("reorder 10%", 2.0, {"reorder": 0.1}),
    Phase("delay 2+2 ms", 5.0, {"delay_s": 0.002, "jitter_s": 0.002}),
    Phase("stall", 5.0, {}, stall=True),
    Phase("gps dropout 5 s", 5.0, {}, gps_dropout=True),
)


def waypoint_reference(duration_s: float, lookahead_s: float, governor=None):
    """Square loops of SQUARE_M (LEG_S per leg), enough to last duration_s [s], back at the start."""
    from rossgc_mav.flight import reference as refmod
    from rossgc_mav.core.trajectory import min_snap

    legs = int(math.ceil(duration_s / LEG_S)) + 1
    pts = np.array([SQUARE_M[i % len(SQUARE_M)] for i in range(legs + 1)])
    pts[-1] = SQUARE_M[0]
    return refmod.trajectory(min_snap(pts, LEG_S * np.arange(legs + 1)), lookahead_s, governor=governor)


class _Schedule:
    """Applies PHASES to the proxy as simulated time passes; called from the control loop."""

    def __init__(self, proxy, rng: np.random.Generator):
        from sim.fault_proxy import DIRECTIONS, FaultConfig

        self.proxy, self.rng, self._dirs, self._cfg = proxy, rng, DIRECTIONS, FaultConfig
        self.i, self.until = -1, -math.inf
        self.log: list[tuple[float, str]] = []
        self.stalls_s: list[float] = []
        self.gps_dropouts = 0

    def __call__(self, t_s: float) -> None:
        if t_s < self.until:
            return
        from pymavlink.dialects.v20 import common as mav

        self.i = (self.i + 1) % len(PHASES)
        ph = PHASES[self.i]
        self.until = t_s + ph.duration_s
        self.log.append((t_s, ph.name))
        for d in self._dirs:
            self.proxy.clear(d)
            self.proxy.set_faults(d, self._cfg(**ph.faults))
        if ph.stall:
            dur = float(self.rng.uniform(*STALL_RANGE_S))
            self.proxy.stall(self._dirs[len(self.stalls_s) % 2], dur)
            self.stalls_s.append(dur)
        if ph.gps_dropout:  # ended by the clear() of the next phase, i.e. after 5 s of simulated time
            self.proxy.drop_type("to_client", mav.MAVLINK_MSG_ID_HIL_GPS, 1e9)
            self.gps_dropouts += 1


class _Watch:
    """The per-step callback: metrics and the fault schedule."""

    SETTLE_S = 2.0  # metrics from here on (the estimator converges first)

    def __init__(self, schedule: _Schedule, level: float, end_s: float):
        self.schedule, self.level, self.end_s = schedule, level, end_s
        self.t0: float | None = None
        self.max_v_over_c = 0.0
        self.max_v_over_c_nn = 0.0  # on steps flown with the NN engaged
        self.max_pos_err = 0.0
        self.nonfinite = 0

    def __call__(self, rec) -> bool:
        if self.t0 is None:
            self.t0 = rec.t_s
        t = rec.t_s - self.t0
        self.schedule(t)
        if t > self.SETTLE_S and math.isfinite(rec.V):
            self.max_v_over_c = max(self.max_v_over_c, rec.V / self.level)
            if rec.decision.use_nn:
                self.max_v_over_c_nn = max(self.max_v_over_c_nn, rec.V / self.level)
        if rec.truth is not None and t > self.SETTLE_S:
            self.max_pos_err = max(self.max_pos_err, float(np.linalg.norm(rec.truth[0:3] - rec.reference.state[0:3])))
        c = rec.control.controls
        if not (np.all(np.isfinite(c)) and c.min() >= 0.0 and c.max() <= 1.0):
            self.nonfinite += 1
        return t >= self.end_s - 1e-9


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python tools/soak.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="simulated minutes to fly (default 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--alpha", default="random", help="plant variation: random | off | fixed:a,b,c,d")
    p.add_argument("--no-policy", action="store_true", help="fly PD only")
    p.add_argument("--json", default=None, help="also write the summary here")
    args = p.parse_args(argv)

    from rossgc_mav.flight import reference as refmod
    from rossgc_mav.flight.failsafe.policy import FailsafeConfig
    from rossgc_mav.flight.stack import build_stack
    from rossgc_mav.apps.fly import PHYSICS_RATE_HZ
    from rossgc_mav.links.px4 import Px4Link
    from rossgc_mav.apps.serve import DEFAULT_CERTIFICATE, DEFAULT_POLICY, SENSOR_PERIOD_S
    from rossgc_mav.artifacts.flight_setup import StartupError, default_vehicle, load_setup
    from sim.plant import AlphaSpec
    from sim.px4_sim import Px4Sim
    from sim.fault_proxy import FaultProxy

    try:
        setup = load_setup(default_vehicle(str(DEFAULT_CERTIFICATE)), DEFAULT_CERTIFICATE,
                           None if args.no_policy else DEFAULT_POLICY)
    except StartupError as e:
        print(f"soak: refusing to fly: {e}", file=sys.stderr)
        return 2
    duration_s = 60.0 * args.minutes
    cert = setup.certificate
    gov = refmod.Governor(cert.P, cert.level, 0.5) if setup.policy is not None else None
    ref = waypoint_reference(duration_s, SENSOR_PERIOD_S, gov)
    sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", 0), lockstep=True, seed=args.seed,
                             alpha=AlphaSpec.parse(args.alpha), ground_z_m=None,
                             initial_thrusts_N=setup.model.hover_thrust, physics_rate_hz=PHYSICS_RATE_HZ, history_s=1.0)
    proxy = FaultProxy(sim.address, seed=args.seed, max_duration_s=duration_s * 20 + 600)
    link = Px4Link(f"udpout:127.0.0.1:{proxy.address[1]}", home=sim.sensors.home)
    n, e, _ = sim.sensors.earth_field_ned
    stack = build_stack(setup, link, ref, mag_declination_rad=math.atan2(e, n), failsafe=FailsafeConfig(),
                        truth=lambda: sim.truth.state, link_timeout_s=10.0)
    loop = stack.loop
    schedule = _Schedule(proxy, np.random.default_rng(args.seed))
    watch = _Watch(schedule, cert.level, duration_s)
    crashes: list[str] = []
    wall0 = time.monotonic()
    proxy.start()
    sim.start_thread()
    summary = None
    try:
        summary = stack.service.run(wall_timeout_s=duration_s * 20 + 300, until=watch)
    except Exception as ex:  # noqa: BLE001 - a crash is what the soak counts
        crashes.append(f"service: {ex!r}")
    finally:
        sim.stop()
        proxy.stop()
        for name, obj in (("simulator", sim), ("proxy", proxy)):
            if obj.error is not None:
                crashes.append(f"{name}: {obj.error!r}")
        sim.close()
        proxy.close()
        link.close()
    if watch.nonfinite:
        crashes.append(f"{watch.nonfinite} control steps with non-finite or out-of-range motor commands")
    flown = 0.0 if summary is None else summary.sim_time_s
    if summary is not None and summary.stopped_by != "condition":
        crashes.append(f"flight ended early: {summary.stopped_by} after {flown:.1f} s")
    faults = {}
    for d, counters in proxy.stats().items():
        for k in ("lost", "duplicated", "reordered", "delayed", "stalls", "stalled", "filtered_datagrams"):
            if counters.get(k):
                faults[f"{d}.{k}"] = counters[k]
    drops = {} if summary is None else summary.link_drops
    result = {
        "minutes_simulated": flown / 60.0, "wall_s": time.monotonic() - wall0,
        "controller": "PD" if setup.policy is None else "PD+NN (governed 0.5 c)",
        "phases_run": len(schedule.log), "stalls_s": [round(s, 2) for s in schedule.stalls_s],
        "gps_dropouts": schedule.gps_dropouts, "faults_injected": faults,
        "fallbacks": None if summary is None else summary.fallbacks,
        "engagements": None if summary is None else summary.engagements,
        "certified_pct": None if summary is None else 100.0 * summary.certified_fraction,
        "failsafe": loop.failsafe.failsafe.counts,
        "failsafe_events": [f"{t - (watch.t0 or 0.0):.1f} s {x}" for t, x, _ in loop.events
                            if "failsafe" in x.lower() or "resum" in x.lower() or "stale" in x.lower()][:40],
        "max_V_over_c": watch.max_v_over_c, "max_V_over_c_nn_engaged": watch.max_v_over_c_nn,
        "max_position_error_m": watch.max_pos_err,
        "messages_rejected": sum(drops.values()) + (0 if summary is None else summary.estimator_rejections),
        "link_drops": drops, "estimator_rejections": None if summary is None else summary.estimator_rejections,
        "resent_actuators": None if summary is None else summary.resent_actuators,
        "crashes": len(crashes), "crash_reasons": crashes,
    }
    text = json.dumps(result, indent=1, default=float)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    return 0 if not crashes else 1


if __name__ == "__main__":
    sys.exit(main())
