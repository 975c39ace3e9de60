"""The failsafe in the running service: a GPS dropout between the real SITL and the real service
(through the fault proxy) switches the NN off, announces the failsafe, keeps the vehicle in its
safety box with finite, bounded motor commands, and resumes when GPS returns; a longer one ends in
the failsafe landing, which the land detector finishes with a disarm on the ground; a flip cuts the
motors. Waits run on the SITL's clock (the service's sensor time); the wall clock only guards a hang."""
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


class _Flight:
    """The SITL (through the fault proxy) and the service (no GCS: armed from its start) in a thread."""

    def __init__(self, failsafe: FailsafeConfig, **sim_options):
        cert = str(paths.CERTIFICATES / "iris.json")
        setup = load_setup(default_vehicle(cert), cert, str(paths.POLICIES / "iris.npz"))
        self.sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", 0), lockstep=True, seed=1,
                                      initial_thrusts_N=setup.model.hover_thrust, physics_rate_hz=500.0, **sim_options)
        self.proxy = FaultProxy(self.sim.address).start()
        n, e, _ = self.sim.sensors.earth_field_ned
        self.link = Px4Link(f"udpout:127.0.0.1:{self.proxy.address[1]}", home=self.sim.sensors.home)
        start = self.sim.truth.state
        self.stack = build_stack(setup, self.link, refmod.setpoint(start[0:3]), mag_declination_rad=math.atan2(e, n),
                                 failsafe=failsafe, truth=lambda: self.sim.truth.state, keep_history=True)
        self.sim.start_thread()
        self._stop = threading.Event()
        self._th = threading.Thread(target=lambda: self.stack.service.run(wall_timeout_s=90, stop=self._stop),
                                    daemon=True)
        self._th.start()

    @property
    def history(self):
        return self.stack.loop.history

    def texts(self) -> list[str]:
        return [t for _, t, _ in self.stack.loop.events]

    def sensor_time_s(self) -> float:
        return self.history[-1].t_s if self.history else 0.0

    def fly_until(self, done, what: str, sim_s: float):
        """Wait until done() for at most sim_s [s] of sensor time; the wall clock only guards a hang."""
        t_end, hang_guard = self.sensor_time_s() + sim_s, time.monotonic() + 90
        while not done():
            t = self.sensor_time_s()
            assert self._th.is_alive() and t < t_end and time.monotonic() < hang_guard, f"{what}: at t={t:.2f} s"
            time.sleep(0.01)

    def close(self):
        self._stop.set()
        self._th.join(10)
        self.proxy.close()
        self.link.close()
        self.sim.close()


def test_a_long_gps_loss_lands_and_the_land_detector_disarms_on_the_ground():
    hover_2m = np.zeros(12)
    hover_2m[2] = 2.0
    f = _Flight(FailsafeConfig(hold_s=1.0), initial_state=hover_2m)
    try:
        f.fly_until(lambda: f.sensor_time_s() >= 3.0, "fly 3 s", 10)
        f.proxy.drop_type("to_client", mav.MAVLINK_MSG_ID_HIL_GPS, 3600.0)
        f.fly_until(lambda: any("landing" in t for t in f.texts()), "failsafe landing", 10)
        f.proxy.clear("to_client")  # GPS back: the landing is committed
        f.fly_until(lambda: not f.link.armed, "disarmed on the ground", 20)
        t_off = f.sensor_time_s()
        f.fly_until(lambda: f.sensor_time_s() >= t_off + 1.0, "a second on the ground", 5)
    finally:
        f.close()
    texts = f.texts()
    assert any("on ground, disarming" in t for t in texts), texts
    assert not any("resum" in t for t in texts), texts
    truth = np.array([r.truth for r in f.history])
    assert abs(truth[-1, 2]) < 0.02 and np.abs(truth[:, 3:5]).max() < 0.5
    assert all(np.all(r.control.controls == 0) for r in f.history if r.t_s > t_off)  # disarmed: motors at zero


def test_a_flip_cuts_the_motors_within_half_a_second_of_sensor_time():
    hover_3m = np.zeros(12)
    hover_3m[2] = 3.0
    f = _Flight(FailsafeConfig(), initial_state=hover_3m)
    try:
        f.fly_until(lambda: f.sensor_time_s() >= 3.0, "fly 3 s", 10)
        t_flip = f.sensor_time_s()
        # the test's hand on the plant: a kick of 30 rad/s in roll flips it over (the gyro sees it; a
        # roll set without a rate would be a jump that no inertial estimator follows)
        f.sim.plant._s[9] = 30.0
        f.fly_until(lambda: f.sensor_time_s() >= t_flip + 1.0, "a second after the flip", 5)
    finally:
        f.close()
    cut = next(r.t_s for r in f.history if r.t_s > t_flip and np.all(r.control.controls == 0))
    assert cut - t_flip <= 0.5, cut - t_flip
    assert all(np.all(r.control.controls == 0) for r in f.history if r.t_s >= cut) and not f.link.armed
    crashes = [(t, sev) for _, t, sev in f.stack.loop.events if t.startswith("crash detected")]
    assert len(crashes) == 1 and "roll" in crashes[0][0] and crashes[0][1] == 2, crashes  # once, CRITICAL
