"""How the service flies against each SITL imperfection: a hover at 1 m with the shipped
certificate and policy (PD+NN under the monitor), lockstep, in this process, one row per profile
variant: the ideal plant, each realistic effect alone, the whole realistic profile, and the same
with the estimator told the GPS delay.

    python tools/bench_profiles.py [--seconds 20] [--seeds 0 1] [--only NAME ...]
        [--vehicle V.toml --certificate C.json --policy P.npz|none] [--altitude 1.0] [--mass-scale 1.0]

--mass-scale flies a plant heavier (or lighter) than the vehicle file says (the controller keeps the
file's hover thrust): a steady altitude offset shows what integral action removes. The NN %
column is 0 when no policy flies (PD only; V is still monitored).

Columns (after a 2 s settle, SITL truth): RMS and max position error [m] against the setpoint,
max tilt [deg], steps with V <= c [%], steps with the NN engaged [%], steps with a motor at a
thrust limit [%], GPS fixes rejected, GPS resets. The numbers depend on the seed (wind, biases,
noise), not on the machine.
"""
from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from rossgc_mav.artifacts.flight_setup import default_vehicle, load_setup
from rossgc_mav.core.paths import CERTIFICATES, POLICIES
from rossgc_mav.flight import reference as refmod
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.links.px4 import Px4Link
from sim.plant import AlphaSpec
from sim.profile import IDEAL, REALISTIC
from sim.px4_sim import Px4Sim

SETTLE_S = 2.0


def variants() -> dict[str, tuple]:
    """name: (SITL profile, GPS delay the estimator is told [s])."""
    r = dataclasses.replace(REALISTIC, gps_first_fix_s=0.0)  # the hover starts in the air: a fix from the start
    one = {
        "actuation delay only": dataclasses.replace(IDEAL, actuation_delay_periods=r.actuation_delay_periods),
        "GPS delay only": dataclasses.replace(IDEAL, gps_delay_s=r.gps_delay_s),
        "wind only": dataclasses.replace(IDEAL, wind=r.wind),
        "mag offset only": dataclasses.replace(IDEAL, mag_offset_deg=r.mag_offset_deg),
        "sensor biases only": dataclasses.replace(IDEAL, sensor_errors=r.sensor_errors),
        "compliant ground only": dataclasses.replace(IDEAL, ground_contact=r.ground_contact),
    }
    out = {"ideal": (IDEAL, 0.0)}
    out.update({k: (p, 0.0) for k, p in one.items()})
    out["GPS delay only, told"] = (one["GPS delay only"], r.gps_delay_s)
    out["realistic"] = (r, 0.0)
    out["realistic, GPS delay told"] = (r, r.gps_delay_s)
    return out


def hover(setup, profile, gps_delay_s: float, seconds: float, seed: int, altitude_m: float = 1.0,
          mass_scale: float = 1.0) -> dict:
    """Fly the hover once; the row's numbers."""
    setpoint = (0.0, 0.0, altitude_m)
    state0 = np.zeros(12)
    state0[2] = altitude_m
    plant = dataclasses.replace(setup.vehicle, mass_kg=setup.vehicle.mass_kg * mass_scale)
    sim = Px4Sim.for_vehicle(plant, ("127.0.0.1", 0), lockstep=True, seed=seed, alpha=AlphaSpec.parse("random"),
                             ground_z_m=0.0, initial_state=state0, initial_thrusts_N=setup.model.hover_thrust,
                             profile=profile)
    n, e, _ = sim.sensors.earth_field_ned  # the field's declination: what --mag-declination-deg would say
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", home=sim.sensors.home)
    stack = build_stack(setup, link, refmod.setpoint(list(setpoint)), mag_declination_rad=math.atan2(e, n),
                        truth=lambda: sim.truth.state, keep_history=True, gps_delay_s=gps_delay_s)
    sim.start_thread()
    try:
        summary = stack.service.run(seconds, wall_timeout_s=600.0)
    finally:
        sim.stop()
        sim.close()
        link.close()
    h = [r for r in stack.loop.history if r.t_s - stack.loop.history[0].t_s >= SETTLE_S]
    truth = np.array([r.truth for r in h])
    err = np.linalg.norm(truth[:, 0:3] - np.array(setpoint), axis=1)
    last = truth[-max(1, len(truth) // 4):]  # the last quarter: the steady offset
    tilt = np.degrees(np.arccos(np.clip(np.cos(truth[:, 3]) * np.cos(truth[:, 4]), -1, 1)))
    level = setup.certificate.level
    counters = stack.estimator.counters
    return {"rms_m": float(np.sqrt(np.mean(err ** 2))), "max_m": float(err.max()), "tilt_deg": float(tilt.max()),
            "v_ok": 100.0 * float(np.mean([r.V <= level for r in h])),
            "nn": 100.0 * float(np.mean([r.decision.use_nn for r in h])),
            "sat": 100.0 * float(np.mean([r.control.saturated for r in h])),
            "rejected": int(counters.rejected), "resets": int(getattr(counters, "gps_resets", 0)),
            "z_offset_m": float(np.mean(last[:, 2]) - altitude_m),
            "steps": summary.steps}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python tools/bench_profiles.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=20.0, help="sensor time per flight [s]")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--only", nargs="+", default=None, help="variant names to fly (default: all)")
    p.add_argument("--certificate", default=str(CERTIFICATES / "iris.json"))
    p.add_argument("--vehicle", default=None, help="default: the one the certificate names")
    p.add_argument("--policy", default=str(POLICIES / "iris.npz"), help="'none': PD only (V still monitored)")
    p.add_argument("--altitude", type=float, default=1.0, help="hover altitude [m]")
    p.add_argument("--mass-scale", type=float, default=1.0, help="plant mass / vehicle-file mass")
    args = p.parse_args(argv)
    cert = args.certificate
    setup = load_setup(args.vehicle or default_vehicle(cert), cert, None if args.policy == "none" else args.policy)
    print(f"hover at {args.altitude:g} m, {args.seconds:g} s, seeds {args.seeds}; certificate {cert}, vehicle "
          f"{setup.vehicle.source}, policy {args.policy}, plant mass x{args.mass_scale:g}")
    print(f"{'variant':30s} {'seed':>4s} {'rms m':>7s} {'max m':>7s} {'tilt':>6s} {'V<=c %':>7s} {'NN %':>6s} "
          f"{'sat %':>6s} {'rej':>5s} {'reset':>5s} {'z off m':>8s}")
    for name, (profile, told) in variants().items():
        if args.only and name not in args.only:
            continue
        for seed in args.seeds:
            m = hover(setup, profile, told, args.seconds, seed, args.altitude, args.mass_scale)
            print(f"{name:30s} {seed:4d} {m['rms_m']:7.3f} {m['max_m']:7.3f} {m['tilt_deg']:6.1f} {m['v_ok']:7.1f} "
                  f"{m['nn']:6.1f} {m['sat']:6.1f} {m['rejected']:5d} {m['resets']:5d} {m['z_offset_m']:8.3f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
