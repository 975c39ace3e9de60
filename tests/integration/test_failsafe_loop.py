"""The failsafe in the running service: a GPS dropout between the real SITL and the real service
(through the fault proxy) switches the NN off, announces the failsafe, keeps the vehicle in its
safety box with finite, bounded motor commands, and resumes when GPS returns."""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from rossgc_mav.core import paths
from rossgc_mav.flight import reference as refmod
from rossgc_mav.artifacts.flight_setup import default_vehicle, load_setup
from rossgc_mav.flight.failsafe.policy import FailsafeConfig
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.links.px4 import Px4Link
from sim.px4_sim import Px4Sim
from sim.fault_proxy import FaultProxy
from pymavlink.dialects.v20 import common as mav


def test_gps_dropout_triggers_failsafe_and_the_vehicle_stays_safe():
    cert = str(paths.CERTIFICATES / "iris.json")
    setup = load_setup(default_vehicle(cert), cert, str(paths.POLICIES / "iris.npz"))
    sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", 0), lockstep=True, seed=1, ground_z_m=None,
                             initial_thrusts_N=setup.model.hover_thrust, physics_rate_hz=500.0)
    proxy = FaultProxy(sim.address).start()
    n, e, _ = sim.sensors.earth_field_ned
    link = Px4Link(f"udpout:127.0.0.1:{proxy.address[1]}", home=sim.sensors.home)
    stack = build_stack(setup, link, refmod.setpoint([0, 0, 0]), mag_declination_rad=math.atan2(e, n),
                        failsafe=FailsafeConfig(), truth=lambda: sim.truth.state, keep_history=True)
    loop = stack.loop
    sim.start_thread()
    stop = threading.Event()
    th = threading.Thread(target=lambda: stack.service.run(wall_timeout_s=60, stop=stop), daemon=True)
    th.start()

    def sensor_time_s():
        return loop.history[-1].t_s if loop.history else 0.0

    def fly_until(done, what):
        """Wait on the simulator's clock (the service's sensor time); wall clock only guards a hang."""
        hang_guard = time.monotonic() + 60
        while not done():
            assert th.is_alive() and time.monotonic() < hang_guard, f"{what}: at t={sensor_time_s():.2f} s"
            time.sleep(0.01)

    try:
        fly_until(lambda: sensor_time_s() >= 3.0, "service did not fly 3 s")
        # 1.5 s of sensor time without GPS: past the estimator's 0.5 s GPS limit and shorter than
        # the 5 s failsafe hover
        t_drop = sensor_time_s()
        proxy.drop_type("to_client", mav.MAVLINK_MSG_ID_HIL_GPS, 3600.0)
        fly_until(lambda: sensor_time_s() >= t_drop + 1.5, "GPS dropout")
        proxy.clear("to_client")
        t_back = sensor_time_s()
        fly_until(lambda: any("resum" in t.lower() for _, t, _ in loop.events) or sensor_time_s() >= t_back + 3.0,
                  "after GPS returned")
    finally:
        stop.set()
        th.join(10)
        proxy.close()
        link.close()
        sim.close()
    texts = [t for _, t, _ in loop.events]
    assert any("nn off" in t.lower() or "failsafe" in t.lower() for t in texts), texts
    assert any("resum" in t.lower() for t in texts), texts
    assert not any("landing" in t.lower() for t in texts), texts
    modes = [r.decision.mode for r in loop.history]
    assert any(m.startswith("failsafe") for m in modes)
    assert not any(r.decision.use_nn for r in loop.history if r.decision.mode.startswith("failsafe"))
    cmds = np.array([r.control.motor_cmd for r in loop.history])
    assert np.all(np.isfinite(cmds)) and cmds.min() >= 0 and cmds.max() <= 1
    truth = np.array([r.truth for r in loop.history])
    assert np.all(np.abs(truth[:, 0:3]) < 2.0) and np.all(np.abs(truth[:, 3:5]) < 0.5)  # safety box
