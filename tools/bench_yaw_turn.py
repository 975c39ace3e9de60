"""A move with a heading change from the ground on the realistic SITL (scripted flight: take off to 2 m,
then the offboard setpoint (3, 2, 2) m with the given yaw, through the commander's setpoint shaper and
yaw slew): the largest tilt [deg] on the way and where it ends (SITL truth).

    python tools/bench_yaw_turn.py [--yaw-deg 180] [--seed 0]
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from rossgc_mav.artifacts.flight_setup import load_setup
from rossgc_mav.core import paths
from rossgc_mav.flight import reference as refmod
from rossgc_mav.flight.failsafe.policy import FailsafeConfig
from rossgc_mav.flight.scripted import FlightPlan, ScriptedFlight
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.links.px4 import Px4Link
from sim.profile import REALISTIC
from sim.px4_sim import Px4Sim


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python tools/bench_yaw_turn.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--yaw-deg", type=float, default=180.0, help="heading of the setpoint (paper frame, from north)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    setup = load_setup(str(paths.VEHICLES / "iris-lqi.toml"), str(paths.CERTIFICATES / "iris-sampled.json"), None)
    sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", 0), lockstep=True, seed=args.seed, profile=REALISTIC,
                             physics_rate_hz=500.0)
    n, e, _ = sim.sensors.earth_field_ned
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", home=sim.sensors.home)
    made = []
    target = refmod.setpoint([3.0, 2.0, 2.0], math.radians(args.yaw_deg))
    stack = build_stack(setup, link, gcs=lambda arming: made.append(ScriptedFlight(
        arming, target, FlightPlan(2.0, 1.0), certificate_ok=True)) or made[0], mag_declination_rad=math.atan2(e, n),
        failsafe=FailsafeConfig(), gps_delay_s=REALISTIC.gps_delay_s, keep_history=True, truth=lambda: sim.truth.state)
    flight = made[0]
    sim.start_thread()
    try:
        stack.service.run(30.0, wall_timeout_s=300.0)
    finally:
        sim.stop()
        sim.close()
        link.close()
    truth = np.array([r.truth for r in stack.loop.history if r.t_s >= flight.times.get("path", math.inf)])
    tilt = np.degrees(np.arccos(np.clip(np.cos(truth[:, 3]) * np.cos(truth[:, 4]), -1.0, 1.0)))
    print(f"yaw {args.yaw_deg:g} deg with a 3.6 m move: phase {flight.phase}, max tilt {tilt.max():.1f} deg, "
          f"end {np.round(truth[-1, 0:3], 3)} m, yaw {math.degrees(truth[-1, 5]):.1f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
