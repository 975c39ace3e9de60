"""Benchmark: lockstep speed of the built-in SITL against a trivial pymavlink autopilot loop.

    python -m sim.bench_lockstep [--steps 2500] [--physics-rate 1000] [--profile ideal|realistic]

The simulator runs in a thread (as ``rossgc fly`` runs it), the autopilot in the main thread
answers every HIL_SENSOR with a hover HIL_ACTUATOR_CONTROLS. Prints sensor periods (lockstep
steps) per wall second, the real-time factor, and process CPU time per step (less sensitive to
other load on the machine than wall time). A script, not a test: timings vary by machine.
"""
from __future__ import annotations

import argparse
import time

from pymavlink import mavutil

from rossgc_mav.core.actuators import command_from_thrust
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import load_vehicle

from .plant import AlphaSpec
from .profile import PROFILES
from .px4_sim import Px4Sim


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=2500)
    p.add_argument("--physics-rate", type=float, default=1000.0)
    p.add_argument("--profile", choices=sorted(PROFILES), default="ideal", help="sim/profile.py (default: ideal)")
    args = p.parse_args()
    v = load_vehicle(DEFAULT_VEHICLE)
    sim = Px4Sim.for_vehicle(v, ("127.0.0.1", 0), physics_rate_hz=args.physics_rate, alpha=AlphaSpec("random"), seed=0,
                             initial_state=[0, 0, 10.0] + [0] * 9, initial_thrusts_N=[v.hover_thrust_N] * 4,
                             profile=PROFILES[args.profile])
    sim.start_thread()
    ap = mavutil.mavlink_connection(f"udpout:{sim.address[0]}:{sim.address[1]}", source_system=1)
    controls = [float(command_from_thrust(v, v.hover_thrust_N))] * 4 + [0.0] * 12
    ap.mav.heartbeat_send(2, 12, 128, 0, 4)
    t0 = None
    for i in range(args.steps):
        m = ap.recv_match(type="HIL_SENSOR", blocking=True, timeout=2.0)
        if m is None:
            raise SystemExit("no HIL_SENSOR within 2 s")
        if t0 is None:
            t0, c0 = time.perf_counter(), time.process_time()
        if i % 250 == 0:
            ap.mav.heartbeat_send(2, 12, 128, 0, 4)
        ap.mav.hil_actuator_controls_send(m.time_usec, controls, 128, 1)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    sim.close()
    steps = args.steps - 1
    print(f"{steps} lockstep steps in {wall:.2f} s wall: {steps / wall:.0f} steps/s "
          f"({steps / wall * sim.steps_per_sensor:.0f} physics steps/s at {args.physics_rate:.0f} Hz), "
          f"real-time factor {steps * sim.sensor_period_s / wall:.2f}; process CPU {cpu / steps * 1e3:.2f} ms/step "
          f"(simulator + autopilot, so <= {steps / cpu:.0f} steps/s on an idle core); z = {sim.truth.state[2]:.4f} m, "
          f"profile {args.profile}")


if __name__ == "__main__":
    main()
