"""The service's simulator link when the simulator misbehaves: a TCP simulator closing mid-flight,
implausible sensor samples in lockstep (answered all the same), HIL_STATE_QUATERNION altitude
conventions, loopback-only sockets, and the ArduPilot JSON backend's estimator source."""
import dataclasses
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.apps import cli
from rossgc_mav.artifacts.flight_setup import FlightSetup
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN, GeoOrigin
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.flight import reference as refmod
from rossgc_mav.flight.log.flightlog import read_log
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.links.ardupilot import ArduPilotJsonLink, JsonDecoder
from rossgc_mav.links.px4 import Decoder, Px4Link
from sim.ardupilot_json import ArduPilotJsonSim
from sim.px4_sim import Px4Sim

MAV = mavlink2.MAVLink(None)
HOME_ALT_MM = round(PX4_SITL_ORIGIN.alt_m * 1e3)


def _sitl(vehicle, model, **kw):
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), lockstep=True, seed=5, ground_z_m=None,
                             initial_thrusts_N=model.hover_thrust, physics_rate_hz=500.0, **kw)
    sim.start_thread()
    return sim


def _serve(argv, capsys):
    rc = cli.main(["serve", *argv])
    return rc, capsys.readouterr()


# --- 1. the simulator closes the TCP link mid-flight ----------------------------------------------------
def test_serve_stops_cleanly_when_a_tcp_simulator_closes_mid_flight(vehicle, model, capsys):
    sim = _sitl(vehicle, model, transport="tcp")

    def close_after_300_steps():
        while sim.stats().lockstep_steps < 300:
            time.sleep(0.01)
        sim.close()

    closer = threading.Thread(target=close_after_300_steps, daemon=True)
    closer.start()
    try:
        rc, out = _serve(["--sim", f"tcp:127.0.0.1:{sim.address[1]}", "--vehicle", vehicle.source, "--in-air",
                          "--certificate", "none", "--wall-timeout", "60", "--spin-us", "0"], capsys)
    finally:
        closer.join(timeout=10)
        sim.close()
    assert rc == 1, out.err  # as for a silent simulator
    assert "stopped by link closed" in out.out and "Traceback" not in out.err
    assert "EOF on TCP socket" not in out.out and "reconnect" not in out.out  # no pymavlink reconnect loop


# --- 5. lockstep: an implausible sample still gets its answer --------------------------------------------
def test_lockstep_answers_implausible_samples_and_the_simulator_clock_goes_on(vehicle, model):
    sim = _sitl(vehicle, model)
    imu, n = sim.sensors.imu, [0]

    def flipped_gyro(truth):  # samples 100..159: a gyro beyond any plausible rate (after a flip)
        s = imu(truth)
        n[0] += 1
        return dataclasses.replace(s, gyro_frd_rad_s=np.array([50.0, 0.0, 0.0])) if 100 < n[0] <= 160 else s

    sim.sensors.imu = flipped_gyro
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", home=PX4_SITL_ORIGIN)
    texts = []
    stack = build_stack(FlightSetup(vehicle, model, nominal_gain(vehicle), None, None), link,
                        refmod.setpoint([0, 0, 0]), announce=lambda text, severity: texts.append(text))
    try:
        summary = stack.service.run(2.0, wall_timeout_s=60)
    finally:
        sim.stop()
        link.close()
    st = sim.stats()
    assert summary.stopped_by == "duration"
    assert summary.answered_drops == 60 and summary.link_drops["HIL_SENSOR: IMU out of range"] == 60
    # the simulator's own count: one physics period per answer, the 60 dropped samples included
    assert st.lockstep_steps >= summary.steps + 60 - 1
    assert st.time_s == pytest.approx(st.lockstep_steps * sim.sensor_period_s)
    assert any("answering dropped sensor samples" in t for t in texts)


def test_json_decoder_hands_on_an_implausible_reply_to_be_answered():
    line = (b'{"timestamp":0.004,"imu":{"gyro":[90,0,0],"accel_body":[0,0,-9.8]},"position":[0,0,-5],'
            b'"velocity":[0,0,0],"attitude":[0,0,0]}')
    (r,) = JsonDecoder().decode_line(line)
    assert r.kind == "dropped_imu" and r.sample_t_s == pytest.approx(0.004)


# --- 4. HIL_STATE_QUATERNION.alt: AMSL or jMAVSim's local NED z -----------------------------------------
def _state(t_us, alt_mm):
    return MAV.hil_state_quaternion_encode(t_us, [1.0, 0.0, 0.0, 0.0], 0, 0, 0, 473977420, 85455940, alt_mm,
                                           0, 0, 0, 0, 0, 0, 0, 0)


def _gps(t_us, alt_mm):
    return MAV.hil_gps_encode(t_us, 3, 473977420, 85455940, alt_mm, 30, 40, 0, 0, 0, 0, 0, 10, 0, 0)


def test_state_alt_auto_reads_jmavsims_ned_z_against_the_gps():
    d = Decoder()
    assert d.decode(_state(1000, -20)).kind == "dropped"  # no fix, no home: undecided
    assert any("alt convention undecided" in k for k in d.drops)
    d.decode(_gps(2000, HOME_ALT_MM))
    assert d.decode(_state(3000, -20)).data.values[2] == pytest.approx(0.02)  # near 0 while GPS says 488 m
    assert d.state_alt == "ned-z-mm"
    assert d.decode(_state(4000, -96_000)).data.values[2] == pytest.approx(96.0)  # 96 m up, not -95 m


@pytest.mark.parametrize("home,first_mm,mode,up_m", [
    (PX4_SITL_ORIGIN, HOME_ALT_MM + 300, "amsl", 0.3),  # our SITL, --home given: AMSL
    (PX4_SITL_ORIGIN, 300, "ned-z-mm", -0.3),  # alt 0.3 m vs a home at 488 m: NED z (down)
    (GeoOrigin(47.397742, 8.545594, 3.0), 2_000, "auto", None),  # 3 m AMSL on the ground: cannot tell
])
def test_state_alt_auto_against_the_home(home, first_mm, mode, up_m):
    d = Decoder(home)
    r = d.decode(_state(1000, first_mm))
    assert d.state_alt == mode
    assert (r.kind == "dropped") if up_m is None else r.data.values[2] == pytest.approx(up_m)


def test_state_alt_given_explicitly_waits_for_a_home_in_ned_mode():
    d = Decoder(state_alt="ned-z-mm")
    assert d.decode(_state(1000, -5_000)).kind == "dropped"
    d.decode(_gps(2000, HOME_ALT_MM))
    assert d.decode(_state(3000, -5_000)).data.values[2] == pytest.approx(5.0)
    up = Decoder(PX4_SITL_ORIGIN, "amsl").decode(_state(1000, -5_000)).data.values[2]
    assert up == pytest.approx(-5.0 - PX4_SITL_ORIGIN.alt_m)  # read as told: 493 m below the home
    with pytest.raises(ValueError, match="state_alt"):
        Decoder(state_alt="agl")


# --- 2. loopback unless told ----------------------------------------------------------------------------
def test_links_bind_loopback_unless_told():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer:
        peer.bind(("127.0.0.1", 0))
        links = [Px4Link(f"udpout:127.0.0.1:{peer.getsockname()[1]}"), ArduPilotJsonLink(peer.getsockname()),
                 Px4Link(f"udpout:127.0.0.1:{peer.getsockname()[1]}", bind="0.0.0.0")]
        try:
            assert links[0].conn.port.getsockname()[0] == "127.0.0.1"
            assert links[1].local_address[0] == "127.0.0.1"
            assert links[2].conn.port.getsockname()[0] == "0.0.0.0"
        finally:
            for link in links:
                link.close()


@pytest.mark.parametrize("argv,why", [
    (["--sim", "udpout:192.0.2.1:14560"], "give --sim-bind"),
    (["--sim", "ardupilot-json:192.0.2.1:9002"], "give --sim-bind"),
    (["--sim", "tcp:127.0.0.1:4560", "--sim-bind", "0.0.0.0"], "--sim-bind applies to udpout"),
    (["--gcs", "--gcs-targets", "192.0.2.7:14550"], "give --gcs-bind"),
    # 3. ArduPilot's JSON backend has no sensor stream for the INS
    (["--sim", "ardupilot-json:127.0.0.1:9002", "--source", "sensors"], "--source state"),
])
def test_serve_refuses(vehicle, capsys, argv, why):
    rc, out = _serve([*argv, "--vehicle", vehicle.source, "--certificate", "none"], capsys)
    assert rc == 2 and why in out.err


def test_serve_flies_the_json_backend_on_the_state_estimator_by_default(vehicle, model, tmp_path, capsys):
    sim = ArduPilotJsonSim(vehicle, ("127.0.0.1", 0), seed=3, initial_state=[0, 0, 5.0] + [0] * 9,
                           initial_thrusts_N=model.hover_thrust)
    sim.start_thread()
    try:
        rc, out = _serve(["--sim", f"ardupilot-json:127.0.0.1:{sim.address[1]}", "--vehicle", vehicle.source,
                          "--certificate", "none", "--setpoint", "0,0,5,0", "--in-air", "--duration", "1", "--wall-timeout",
                          "60", "--log", str(tmp_path / "j.mcap")], capsys)
    finally:
        sim.close()
    assert rc == 0, out.err
    assert "stopped by duration" in out.out
    logged = read_log(tmp_path / "j.mcap")
    assert any("source state" in m["text"] for _, m in logged["/event"])
    assert all(m["healthy"] for _, m in logged["/estimate"][10:])
