"""rossgc serve without a ground station, as a user runs it against a simulator that starts on the
ground (the realistic built-in SITL, lockstep, in this process): motors off until the estimate has
converged (never before the first GPS fix), then arm, take off to the setpoint's height and fly to
it; the shipped sampled-data certificate, its vehicle and policy. Waits on the SITL's clock."""
import numpy as np
import pytest

from rossgc_mav.apps import cli
from rossgc_mav.core import paths
from rossgc_mav.core.vehicle import load_vehicle
from rossgc_mav.flight.log.flightlog import read_log
from sim.profile import REALISTIC
from sim.px4_sim import Px4Sim

SETPOINT = (0.5, -0.3, 1.5)


@pytest.mark.parametrize("seed", [0, 3])
def test_serve_waits_for_a_converged_estimate_then_takes_off_and_flies_the_setpoint(tmp_path, capsys, seed):
    vehicle = load_vehicle(paths.VEHICLES / "iris-lqi.toml")
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), lockstep=True, seed=seed, profile=REALISTIC,
                             physics_rate_hz=500.0)
    sim.start_thread()
    truth = []
    try:
        rc = cli.main(["serve", "--sim", f"udpout:127.0.0.1:{sim.address[1]}", "--vehicle", vehicle.source,
                       "--certificate", str(paths.CERTIFICATES / "iris-sampled.json"),
                       "--policy", str(paths.POLICIES / "iris-lqi.npz"), "--gps-delay-ms", "200",
                       "--setpoint", ",".join(map(str, SETPOINT)) + ",0", "--duration", "20", "--wall-timeout", "240",
                       "--spin-us", "0", "--log", str(tmp_path / "g.mcap")])
        truth = sim.truth.state.copy()
    finally:
        sim.stop()
        sim.close()
    out = capsys.readouterr().out
    assert rc == 0 and "stopped by duration" in out
    log = read_log(tmp_path / "g.mcap")
    est = log["/estimate"]
    control = log["/control"]
    assert len(est) == len(control)
    healthy_at = next(i for i, (_, m) in enumerate(est) if m["healthy"])
    assert healthy_at > 0  # the SITL's first fix comes late: unhealthy before it
    motors_on = next(i for i, (_, m) in enumerate(control) if sum(m["thrust_N"]) > 0)
    # disarmed until the commander's convergence check (1 s healthy at 250 Hz): zero thrust until then
    assert motors_on >= healthy_at + 240
    events = [(t, m["text"]) for t, m in log["/event"]]
    t_armed = next(t for t, text in events if text == "armed")
    lifecycle = ("armed", "scripted flight: takeoff", "takeoff complete", "scripted flight: hover",
                 "scripted flight: path")
    assert [text for t, text in events if text in lifecycle] == list(lifecycle)
    assert control[motors_on][0] >= t_armed  # no thrust before the arming event
    np.testing.assert_allclose(truth[0:3], SETPOINT, atol=0.15)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_whole_flight_hovers_in_gusts_steps_lands_disarms_and_keeps_its_height_estimate_on_the_ground(seed):
    """#13's lifecycle on the realistic SITL through the service (GPS 200 ms late, told): take off to
    2 m, hover 10 s in the 2 m/s wind with gusts, the raw 1.4 m step, land; then 60 s on the ground."""
    import math

    from rossgc_mav.artifacts.flight_setup import load_setup
    from rossgc_mav.flight import reference as refmod
    from rossgc_mav.flight.failsafe.policy import FailsafeConfig
    from rossgc_mav.flight.scripted import FlightPlan, ScriptedFlight
    from rossgc_mav.flight.stack import build_stack
    from rossgc_mav.links.px4 import Px4Link

    cert = str(paths.CERTIFICATES / "iris-sampled.json")
    setup = load_setup(str(paths.VEHICLES / "iris-lqi.toml"), cert, str(paths.POLICIES / "iris-lqi.npz"))
    sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", 0), lockstep=True, seed=seed, profile=REALISTIC,
                             physics_rate_hz=500.0)
    n, e, _ = sim.sensors.earth_field_ned
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", home=sim.sensors.home)
    made = []
    stack = build_stack(setup, link, gcs=lambda arming: made.append(ScriptedFlight(
        arming, refmod.setpoint([1.4, 0.0, 2.0]), FlightPlan(2.0, hover_s=10.0), certificate_ok=True)) or made[0],
        mag_declination_rad=math.atan2(e, n), failsafe=FailsafeConfig(), gps_delay_s=REALISTIC.gps_delay_s,
        keep_history=True, truth=lambda: sim.truth.state)
    flight = made[0]

    def until(rec):
        if flight.phase == "path" and rec.t_s - flight.times["path"] >= 10.0:
            flight.finish()
        return flight.done and rec.t_s - flight.times[flight.phase] >= 60.0

    sim.start_thread()
    try:
        summary = stack.service.run(150.0, wall_timeout_s=600.0, until=until)
    finally:
        sim.stop()
        sim.close()
        link.close()
    assert summary.stopped_by == "condition" and flight.phase == "landed"
    h = stack.loop.history
    hover = np.array([r.truth[0:3] for r in h if flight.times["hover"] + 2.0 <= r.t_s < flight.times["path"]])
    err = np.linalg.norm(hover - [0.0, 0.0, 2.0], axis=1)  # the takeoff point: above home
    assert len(hover) > 1500 and math.sqrt(np.mean(err ** 2)) < 0.1
    assert stack.estimator.counters.rejected == 0  # the delayed fixes fused at their measurement time
    step_end = [r.truth[0:3] for r in h if r.t_s < flight.times["landing"]][-1]
    np.testing.assert_allclose(step_end, [1.4, 0.0, 2.0], atol=0.15)
    touchdown = next(r.t_s for r in h if r.t_s >= flight.times["landing"] and r.truth[2] <= 0.02)
    assert flight.times["landed"] - touchdown < 3.3  # LNDMC_TRIG_TIME 1 s + COM_DISARM_LAND 2 s
    ground = [r for r in h if r.t_s >= flight.times["landed"]]
    assert ground[-1].t_s - ground[0].t_s >= 59.9
    assert max(abs(r.estimate.state[2] - r.truth[2]) for r in ground) < 0.1
    assert all(r.control.thrust_N.sum() == 0 for r in ground)


def test_a_ground_station_sees_the_scripted_flight_and_its_land_takes_over(tmp_path, capsys):
    """The face is on by default: a pymavlink ground station gets the scripted flight's telemetry,
    and its LAND (accepted) hands the flight over: the vehicle lands and disarms instead of flying on."""
    import socket
    import threading
    import time

    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mav

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        gcs_port = s.getsockname()[1]
    vehicle = load_vehicle(paths.VEHICLES / "iris-lqi.toml")
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), lockstep=True, seed=2, profile=REALISTIC,
                             physics_rate_hz=500.0)
    sim.start_thread()
    seen = {}

    def ground_station():
        gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
        deadline = time.monotonic() + 200  # a hang guard: the waits below are on the SITL's flight
        try:
            while time.monotonic() < deadline:
                m = gcs.recv_match(type=["LOCAL_POSITION_NED", "COMMAND_ACK"], blocking=True, timeout=1)
                if m is None:
                    continue
                if m.get_type() == "COMMAND_ACK" and m.command == mav.MAV_CMD_NAV_LAND:
                    seen["ack"] = m.result
                    return
                if m.get_type() == "LOCAL_POSITION_NED" and -m.z > 1.2 and "land_sent_at_z" not in seen:
                    seen["land_sent_at_z"] = -m.z  # up the scripted takeoff: land it from here
                    gcs.mav.command_long_send(1, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, float("nan"), 0, 0, 0)
        finally:
            gcs.close()

    station = threading.Thread(target=ground_station, daemon=True)
    station.start()
    try:
        rc = cli.main(["serve", "--sim", f"udpout:127.0.0.1:{sim.address[1]}", "--vehicle", vehicle.source,
                       "--certificate", str(paths.CERTIFICATES / "iris-sampled.json"), "--gps-delay-ms", "200",
                       "--setpoint", "0,0,3,0", "--gcs-targets", f"127.0.0.1:{gcs_port}", "--duration", "25",
                       "--wall-timeout", "240", "--spin-us", "0", "--log", str(tmp_path / "t.mcap")])
        truth = sim.truth.state.copy()
    finally:
        sim.stop()
        sim.close()
    station.join(10)
    assert rc == 0, capsys.readouterr().err
    assert seen.get("ack") == mav.MAV_RESULT_ACCEPTED and seen["land_sent_at_z"] < 3.0
    texts = [m["text"] for _, m in read_log(tmp_path / "t.mcap")["/event"]]
    assert "scripted flight handed over: ground station Land" in texts
    assert "landed, disarmed" in texts and "scripted flight: path" not in texts[texts.index("landed, disarmed"):]
    assert truth[2] == pytest.approx(0.0, abs=0.05)  # on the ground, not at the 3 m setpoint
