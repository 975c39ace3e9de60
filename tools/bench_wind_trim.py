"""Where V sits in a hover on the realistic SITL, block by block: the sampled-data certificate's
V = z^T P z over the lifted state during a scripted hover at 2 m (iris-lqi, PD only, GPS delay told),
with the realistic profile's wind and without it. Shows which part of z (position, attitude,
velocity, rates, rotor thrusts, delay line, integrators) carries V above c in wind.

    python tools/bench_wind_trim.py [--seconds 15] [--seed 0]
"""
from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from rossgc_mav.artifacts.flight_setup import load_setup
from rossgc_mav.core import paths
from rossgc_mav.flight.controller import deviation
from rossgc_mav.flight.failsafe.policy import FailsafeConfig
from rossgc_mav.flight.scripted import FlightPlan, ScriptedFlight
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.links.px4 import Px4Link
from sim.profile import REALISTIC
from sim.px4_sim import Px4Sim

BLOCKS = {"pos": slice(0, 3), "att": slice(3, 6), "vel": slice(6, 9), "rate": slice(9, 12), "T": slice(12, 16),
          "q": slice(16, 24), "iota": slice(24, 28)}


def hover(profile, seconds: float, seed: int):
    """(lifted states z (N, n) of a hover after 4 s of settling, the certificate)."""
    setup = load_setup(str(paths.VEHICLES / "iris-lqi.toml"), str(paths.CERTIFICATES / "iris-sampled.json"), None)
    sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", 0), lockstep=True, seed=seed, profile=profile,
                             physics_rate_hz=500.0)
    n, e, _ = sim.sensors.earth_field_ned
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", home=sim.sensors.home)
    made = []
    stack = build_stack(setup, link, gcs=lambda arming: made.append(ScriptedFlight(
        arming, None, FlightPlan(2.0, 3.0), certificate_ok=True)) or made[0], mag_declination_rad=math.atan2(e, n),
        failsafe=FailsafeConfig(), gps_delay_s=profile.gps_delay_s)
    flight, loop, Z = made[0], stack.loop, []

    def until(rec):
        if flight.phase == "hover":
            s = deviation(rec.estimate.state, rec.reference.state)
            Z.append(np.concatenate([s, loop.lifted.rest(loop.controller.iota)]))
        return flight.phase == "hover" and rec.t_s - flight.times["hover"] > seconds + 4.0

    sim.start_thread()
    try:
        stack.service.run(seconds + 60.0, wall_timeout_s=600.0, until=until)
    finally:
        sim.stop()
        sim.close()
        link.close()
    return np.array(Z)[1000:], setup.certificate


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python tools/bench_wind_trim.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=15.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    for name, profile in (("realistic", REALISTIC), ("realistic, no wind", dataclasses.replace(REALISTIC, wind=None))):
        Z, cert = hover(profile, args.seconds, args.seed)
        V = np.einsum("ij,jk,ik->i", Z, cert.P, Z) / cert.level
        print(f"{name}: V/c median {np.median(V):.3f}, max {V.max():.3f}, steps with V <= c {100 * np.mean(V <= 1):.1f} %")
        for k, sl in BLOCKS.items():
            Zk = np.zeros_like(Z)
            Zk[:, sl] = Z[:, sl]
            print(f"  {k:5s} alone: median V/c {np.median(np.einsum('ij,jk,ik->i', Zk, cert.P, Zk) / cert.level):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
