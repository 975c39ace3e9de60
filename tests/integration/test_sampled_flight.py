"""The LQI gains of the shipped schema-2 certificates (the Iris, jMAVSim's default quad) flown by the
service with their policies through the built-in SITL with the vehicle's actuation delay (2 periods)
and motor lag, lockstep (sensor time, not wall time): hover holds, no motor at a limit, V of the
lifted state stays under the level with PD+NN engaged, and integral action removes the altitude
offset of a plant 10 % heavier than the vehicle file."""
import dataclasses
import math

import numpy as np
import pytest

from rossgc_mav.artifacts.flight_setup import load_setup
from rossgc_mav.core.paths import DATA_ROOT
from rossgc_mav.flight import reference as refmod
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.links.px4 import Px4Link
from sim.plant import AlphaSpec
from sim.profile import IDEAL
from sim.px4_sim import Px4Sim

# (vehicle, schema-2 certificate, policy scaled into its L)
SHIPPED = {
    "iris": ("iris-lqi.toml", "iris-sampled.json", "iris-lqi.npz"),
    "jmavsim-quad": ("jmavsim-quad-lqi.toml", "jmavsim-quad-sampled.json", "jmavsim-quad-lqi.npz"),
}
DELAYED = dataclasses.replace(IDEAL, actuation_delay_periods=None)  # the vehicle file's 2 periods


def _hover(setup, seconds, mass_scale=1.0, altitude=2.0):
    state0 = np.zeros(12)
    state0[2] = altitude
    plant = dataclasses.replace(setup.vehicle, mass_kg=setup.vehicle.mass_kg * mass_scale)
    sim = Px4Sim.for_vehicle(plant, ("127.0.0.1", 0), lockstep=True, seed=0, alpha=AlphaSpec.parse("random"),
                             ground_z_m=0.0, initial_state=state0, initial_thrusts_N=setup.model.hover_thrust,
                             profile=DELAYED)
    assert sim.actuation_delay_periods == 2
    n, e, _ = sim.sensors.earth_field_ned
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", home=sim.sensors.home)
    stack = build_stack(setup, link, refmod.setpoint([0.0, 0.0, altitude]), mag_declination_rad=math.atan2(e, n),
                        truth=lambda: sim.truth.state, keep_history=True)
    sim.start_thread()
    try:
        stack.service.run(seconds, wall_timeout_s=600.0)
    finally:
        sim.stop()
        sim.close()
        link.close()
    h = [r for r in stack.loop.history if r.t_s - stack.loop.history[0].t_s >= 2.0]
    return h, np.array([r.truth for r in h]), stack.loop.monitor.level


@pytest.fixture(scope="module", params=sorted(SHIPPED))
def setup(request):
    veh, cert, policy = SHIPPED[request.param]
    return load_setup(DATA_ROOT / "vehicles" / veh, DATA_ROOT / "certificates" / cert, DATA_ROOT / "policies" / policy)


def test_lqi_hovers_with_two_periods_of_delay(setup):
    h, truth, level = _hover(setup, 12.0)
    err = np.linalg.norm(truth[:, :3] - [0, 0, 2.0], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.05
    assert not any(r.control.saturated for r in h)
    assert np.mean([r.decision.use_nn for r in h]) >= 0.99  # PD+NN engaged
    assert np.mean([r.V <= level for r in h]) >= 0.99  # V of the lifted state (delay line, thrusts, iota)


def test_integral_action_removes_the_offset_of_a_heavier_plant(setup):
    h, truth, _ = _hover(setup, 25.0, mass_scale=1.1)
    last = truth[-len(truth) // 4:]
    assert abs(np.mean(last[:, 2]) - 2.0) < 0.02
    assert not any(r.control.saturated for r in h)
