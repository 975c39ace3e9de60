"""The service loop: the link's decoder on bad input, the link against a minimal pymavlink peer
on real UDP, and the whole service against the built-in SITL (sim.px4_sim) in lockstep."""
import json
import math
import socket
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.apps import cli
from rossgc_mav.core import geomag
from rossgc_mav.flight import reference as refmod
from rossgc_mav.artifacts.certificate import load_certificate
from rossgc_mav.artifacts.flight_setup import FlightSetup
from rossgc_mav.flight.log.flightlog import FlightLog, read_log
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.flight.monitor import Mode
from rossgc_mav.artifacts.policy import load_policy
from rossgc_mav.links.px4 import Decoder, Px4Link
from rossgc_mav.flight.stack import build_stack
from sim.px4_sim import Px4Sim
from rossgc_mav.artifacts.standins import standin_certificate, standin_policy

MAV = mavlink2.MAVLink(None)


def make_certificate(vehicle, model, path, **kw):
    return standin_certificate(vehicle, path, **kw)


def make_policy(path, certificate_path, **kw):
    return standin_policy(path, certificate_path, hidden=16, **kw)


# --- decoder: bad input is counted and dropped ---------------------------------------------------
def _sensor(t_us, acc=(0.0, 0.0, -9.8), gyro=(0.0, 0.0, 0.0), fields=0x1FFF):
    return MAV.hil_sensor_encode(t_us, *acc, *gyro, 0.2, 0.0, 0.4, 1000.0, 0.0, 488.0, 15.0, fields, 0)


def _gps(t_us, lat=473977420, lon=85455940, alt=488000, fix=3, vel=(0, 0, 0)):
    return MAV.hil_gps_encode(t_us, fix, lat, lon, alt, 30, 40, 0, *vel, 0, 10, 0, 0)


def test_decoder_converts_frames():
    d = Decoder(PX4_SITL_ORIGIN)
    imu = d.decode(_sensor(1000, acc=(0.5, 0.2, -9.8), gyro=(0.1, 0.2, 0.3))).data
    np.testing.assert_allclose(imu.specific_force_m_s2, [0.5, -0.2, 9.8], rtol=1e-6)  # FRD -> FLU
    np.testing.assert_allclose(imu.gyro_rad_s, [0.1, -0.2, -0.3], rtol=1e-6)
    assert imu.t_s == pytest.approx(0.001) and imu.baro_alt_m == pytest.approx(488.0)
    g = d.decode(_gps(1000, lat=473977420 + 900, alt=490000, vel=(100, 200, -50))).data
    assert g.pos_m[0] == pytest.approx(10.0, rel=0.01) and g.pos_m[2] == pytest.approx(2.0)  # 0.00009 deg north, 2 m up
    np.testing.assert_allclose(g.vel_m_s, [1.0, -2.0, 0.5])  # NED cm/s -> NWU m/s


@pytest.mark.parametrize("msg,why", [
    (_sensor(2000, acc=(math.nan, 0.0, -9.8)), "IMU out of range"),
    (_sensor(2000, gyro=(0.0, 100.0, 0.0)), "IMU out of range"),
    (_sensor(500), "time backwards"),
    (_gps(2000, fix=1), "no 3D fix"),
    (_gps(2000, lat=950000000), "position out of range"),
    (_gps(2000, vel=(30000, 0, 0)), "velocity out of range"),
    (MAV.hil_state_quaternion_encode(2000, [0.5, 0.0, 0.0, 0.0], 0, 0, 0, 473977420, 85455940, 488000,
                                     0, 0, 0, 0, 0, 0, 0, 0), "quaternion not unit"),
])
def test_decoder_drops_and_counts_bad_messages(msg, why):
    d = Decoder(PX4_SITL_ORIGIN)
    assert d.decode(_sensor(1000)).kind == "imu"
    d.decode(_gps(1000))
    # a dropped HIL_SENSOR is handed on: a lockstep simulator still waits for its answer
    assert d.decode(msg).kind == ("dropped_imu" if msg.get_type() == "HIL_SENSOR" else "dropped")
    assert any(why in k for k in d.drops), d.drops
    assert sum(d.drops.values()) == 1


def test_decoder_flags_a_resent_sensor_and_passes_unknown_messages():
    d = Decoder()
    assert d.decode(_sensor(1000)).kind == "imu"
    assert d.decode(_sensor(1000)).kind == "duplicate_imu"
    assert d.decode(MAV.ping_encode(0, 0, 0, 0)).kind == "other"
    assert not d.drops
    g = d.decode(_gps(1000, lat=10000000, lon=20000000, alt=5000))
    np.testing.assert_allclose(g.data.pos_m, 0.0)  # without a home, the first fix is the origin


# --- link against a minimal pymavlink peer on UDP --------------------------------------------------
class Peer:
    """Simulator-side socket: binds, records what the autopilot sends, replies to it."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.mav = mavlink2.MAVLink(None)
        self.addr = None

    @property
    def url(self):
        return f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"

    def recv(self, kind, n=50):
        for _ in range(n):
            data, self.addr = self.sock.recvfrom(65536)
            for m in self.mav.parse_buffer(data) or []:
                if m.get_type() == kind:
                    return m
        raise AssertionError(f"no {kind}")

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.addr)


def test_link_speaks_the_simulator_protocol():
    peer = Peer()
    link = Px4Link(peer.url, lockstep=True)
    try:
        link.armed = True
        link.send_heartbeat()
        hb = peer.recv("HEARTBEAT")
        assert hb.base_mode & 128
        controls = np.zeros(16)
        controls[[0, 1, 2, 3]] = [0.1, 0.2, 0.3, 0.4]
        link.send_actuators(0.012, controls)
        act = peer.recv("HIL_ACTUATOR_CONTROLS")
        assert act.time_usec == 12000 and act.mode & 128 and act.flags & 1
        np.testing.assert_allclose(act.controls[:4], [0.1, 0.2, 0.3, 0.4], rtol=1e-6)
        link.request_state_stream(50.0)
        cmd = peer.recv("COMMAND_LONG")
        assert cmd.command == 511 and cmd.param1 == 115 and cmd.param2 == pytest.approx(20000)
        link.send_statustext("NN disengaged", 4)
        assert peer.recv("STATUSTEXT").text == "NN disengaged"
        peer.send(_sensor(4000))
        peer.sock.sendto(b"\xfd\x09garbage-not-mavlink", peer.addr)
        peer.send(_sensor(8000, acc=(math.inf, 0.0, 0.0)))
        got = []
        for _ in range(20):
            got += link.poll(0.1)
            if sum(link.decoder.drops.values()) >= 1 and got:
                break
        assert [r.kind for r in got] == ["imu", "dropped_imu"] and got[0].data.t_s == pytest.approx(0.004)
        assert got[1].sample_t_s == pytest.approx(0.008)
        assert any("IMU out of range" in k for k in link.decoder.drops)
    finally:
        link.close()
        peer.sock.close()


# --- the service against the built-in SITL ---------------------------------------------------------
def _sitl(vehicle, model, **kw):
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), lockstep=True, seed=1, ground_z_m=None,
                             initial_thrusts_N=model.hover_thrust, physics_rate_hz=500.0, **kw)
    sim.start_thread()
    return sim


def _declination(sim):
    n, e, _ = sim.sensors.earth_field_ned
    return math.atan2(e, n)


def _service(vehicle, model, sim, reference, *, source="sensors", cert=None, policy=None, log=None, announce=None):
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", home=PX4_SITL_ORIGIN)
    stack = build_stack(FlightSetup(vehicle, model, nominal_gain(vehicle), cert, policy), link, reference,
                        source=source, mag_declination_rad=_declination(sim), log=log, truth=lambda: sim.truth.state,
                        keep_history=True, announce=announce)
    return link, stack.loop, stack.service


@pytest.mark.parametrize("source", ["sensors", "state"])
def test_service_holds_hover_in_lockstep_and_logs_every_step(vehicle, model, tmp_path, source):
    sim = _sitl(vehicle, model)
    log = FlightLog(tmp_path / "hover.mcap")
    link, loop, svc = _service(vehicle, model, sim, refmod.setpoint([0, 0, 0]), source=source, log=log)
    link.send_heartbeat()  # binds the link's port: queue a garbage datagram for it
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
        junk.sendto(b"\xfe\x03not mavlink", link.conn.port.getsockname())
    try:
        summary = svc.run(3.0, wall_timeout_s=60)
    finally:
        sim.stop()
        log.close()
        link.close()
    st = sim.stats()
    assert summary.stopped_by == "duration" and summary.steps == 751
    assert st.lockstep_steps >= summary.steps - 1 and st.peer_lockstep  # one physics period per answer
    assert (st.state_sent > 0) == (source == "state")
    truth = np.array([r.truth for r in loop.history])
    assert np.abs(truth[:, 0:3]).max() < 0.1 and np.abs(truth[:, 3:6]).max() < 0.05
    assert all(r.estimate.healthy for r in loop.history[100:])
    logged = read_log(tmp_path / "hover.mcap")
    assert len(logged["/control"]) == len(logged["/estimate"]) == len(logged["/truth"]) == summary.steps
    assert logged["/control"][-1][1]["mode"] == Mode.PD_ONLY
    assert any("service started" in m["text"] for _, m in logged["/event"])
    assert summary.link_drops == {"malformed datagram": 1}
    assert any(m["text"] == "dropping malformed datagram" for _, m in logged["/event"])


def test_a_slow_step_is_counted_late(vehicle, model):
    """ServiceSummary.late_steps / step_max_us: a step longer than the sensor period is counted."""
    import time

    class Slow(refmod.PathReference):
        n = 0

        def sample_for(self, t_s, est):
            Slow.n += 1
            if Slow.n == 50:
                time.sleep(0.02)  # five sensor periods
            return super().sample_for(t_s, est)

    sim = _sitl(vehicle, model)
    link, loop, svc = _service(vehicle, model, sim, Slow(lambda lam: np.zeros(3), 0.0, 1.0))
    try:
        summary = svc.run(1.0, wall_timeout_s=60)
    finally:
        sim.stop()
        link.close()
    assert summary.steps == 251 and summary.late_steps >= 1 and summary.step_max_us >= 20_000
    assert 0 < summary.stepping_wall_s <= summary.wall_time_s


def test_governed_step_keeps_the_nn_engaged(vehicle, model, tmp_path):
    cert_path = make_certificate(vehicle, model, tmp_path / "cert.json")
    cert = load_certificate(cert_path)
    policy = load_policy(make_policy(tmp_path / "pol.npz", cert_path))
    sim = _sitl(vehicle, model)
    said = []
    gov = refmod.Governor(cert.P, cert.level, 0.5)
    link, loop, svc = _service(vehicle, model, sim, refmod.line([0, 0, 0], [1.4, 0, 0], 1.0, governor=gov),
                               cert=cert, policy=policy, announce=lambda text, sev: said.append(text))
    try:
        summary = svc.run(6.0, wall_timeout_s=90)
    finally:
        sim.stop()
        link.close()
    assert summary.engagements == 1 and summary.fallbacks == 0 and summary.final_mode == Mode.NN
    assert max(r.V for r in loop.history[50:]) <= cert.level
    assert np.abs([r.control.u_nn_N for r in loop.history[50:]]).max() > 0  # the NN did act
    assert loop.history[-1].reference.lam > 0.3  # the reference moved towards the target
    assert any("NN engaged" in t for t in said)


def test_ungoverned_step_falls_back_and_reengages(vehicle, model, tmp_path):
    cert_path = make_certificate(vehicle, model, tmp_path / "cert.json", level_pos_m=0.5)
    cert = load_certificate(cert_path)
    policy = load_policy(make_policy(tmp_path / "pol.npz", cert_path))
    sim = _sitl(vehicle, model)
    link, loop, svc = _service(vehicle, model, sim, refmod.setpoint([0, 0, 0]), cert=cert, policy=policy)
    try:
        svc.run(1.0, wall_timeout_s=60)  # engaged at hover
        loop.reference = refmod.setpoint([1.0, 0, 0])  # a step twice the level's radius
        summary = svc.run(1.0, wall_timeout_s=60)
    finally:
        sim.stop()
        link.close()
    assert summary.fallbacks >= 1
    first_out = next(r for r in loop.history if r.V > cert.level)
    assert not first_out.decision.use_nn and "outside" in first_out.decision.event
    np.testing.assert_allclose(first_out.control.u_nn_N, 0.0)


# --- rossgc serve: refusals and a short run --------------------------------------------------------
def _serve(argv):
    return cli.main(["serve", *argv])


def test_serve_refuses_mismatched_or_unverified_files(vehicle, model, tmp_path, capsys):
    veh = ["--vehicle", vehicle.source]
    other = make_certificate(vehicle, model, tmp_path / "other.json", sha="0" * 64)
    assert _serve([*veh, "--certificate", str(other)]) == 2
    assert "another vehicle file" in capsys.readouterr().err
    unver = make_certificate(vehicle, model, tmp_path / "unverified.json", verified=False)
    assert _serve([*veh, "--certificate", str(unver)]) == 2
    assert "verified is false" in capsys.readouterr().err
    good = make_certificate(vehicle, model, tmp_path / "good.json", L=0.1)
    too_big = make_policy(tmp_path / "big.npz", good, gain=0.3)
    assert _serve([*veh, "--certificate", str(good), "--policy", str(too_big)]) == 2
    assert "exceeds the certified bound" in capsys.readouterr().err
    good2 = make_certificate(vehicle, model, tmp_path / "good2.json", L=1.0)
    assert _serve([*veh, "--certificate", str(good2), "--policy", str(too_big)]) == 2
    assert "does not match" in capsys.readouterr().err
    assert _serve([*veh, "--certificate", str(good2), "--setpoint", "1,2"]) == 2
    assert "x,y,z,yaw" in capsys.readouterr().err
    assert _serve([*veh, "--certificate", str(good2), "--governor", "1.5"]) == 2
    assert "--governor must lie in (0, 1]" in capsys.readouterr().err
    assert _serve([*veh, "--certificate", str(good2), "--sim", "ardupilot-json:127.0.0.1:notaport"]) == 2
    assert "--sim" in capsys.readouterr().err
    doc = json.loads(good2.read_text())
    doc["nominal_gain"][0][2] *= 2.0  # same vehicle file, other gains
    (tmp_path / "gains.json").write_text(json.dumps(doc))
    assert _serve([*veh, "--certificate", str(tmp_path / "gains.json")]) == 2
    assert "nominal_gain differs" in capsys.readouterr().err


def test_serve_flies_the_sitl_and_writes_the_log(vehicle, model, tmp_path, capsys):
    cert = make_certificate(vehicle, model, tmp_path / "cert.json")
    pol = make_policy(tmp_path / "pol.npz", cert)
    sim = _sitl(vehicle, model)
    try:
        # the simulator is a thread of this process: no busy-polling (it would hold the GIL the simulator needs)
        rc = _serve(["--sim", f"udpout:127.0.0.1:{sim.address[1]}", "--vehicle", vehicle.source,
                     "--certificate", str(cert), "--policy", str(pol), "--log", str(tmp_path / "run" / "x.mcap"),
                     "--setpoint", "0,0,0,0", "--in-air", "--duration", "1.0", "--wall-timeout", "60", "--spin-us", "0"])
    finally:
        sim.stop()
    assert rc == 0
    out = capsys.readouterr().out
    assert "stopped by duration" in out
    # no --mag-declination-deg: the World Magnetic Model at the first fix, as the SITL's field
    assert f"mag declination {math.degrees(geomag.declination_rad(PX4_SITL_ORIGIN)):+.2f} deg (WMM2025)" in out
    logged = read_log(tmp_path / "run" / "x.mcap")
    assert len(logged["/control"]) == 251
    assert logged["/control"][-1][1]["mode"] == Mode.NN


@pytest.mark.parametrize("spin_us", ["2000", "0"])
def test_serve_and_sitl_as_processes_in_lockstep(vehicle, model, tmp_path, spin_us):
    """The two CLIs as separate processes (as a user runs them), busy-polling or sleeping: every
    sensor period is answered, the log has every step, the vehicle hovers."""
    cert = make_certificate(vehicle, model, tmp_path / "cert.json")
    pol = make_policy(tmp_path / "pol.npz", cert)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sitl = subprocess.Popen([sys.executable, "-m", "rossgc_mav.apps.cli", "sitl", "--vehicle", vehicle.source, "--udp",
                             f"127.0.0.1:{port}", "--alpha", "off", "--seed", "4", "--spin-us", spin_us,
                             "--profile", "ideal"],  # the protocol and the hover, not the realistic effects
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        serve = subprocess.run([sys.executable, "-m", "rossgc_mav.apps.cli", "serve", "--sim", f"udpout:127.0.0.1:{port}",
                                "--vehicle", vehicle.source, "--certificate", str(cert), "--policy", str(pol),
                                "--log", str(tmp_path / "p.mcap"),  # declination: WMM on both sides
                                "--duration", "3.0", "--wall-timeout", "120", "--spin-us", spin_us],
                               capture_output=True, text=True, timeout=180)
    finally:
        sitl.terminate()
        sitl_out = sitl.communicate(timeout=30)[0]
    assert serve.returncode == 0, serve.stdout + serve.stderr
    assert "stopped by duration" in serve.stdout
    assert "lockstep" in sitl_out
    logged = read_log(tmp_path / "p.mcap")
    assert len(logged["/control"]) == 751
    est = np.array([m[1]["state"] for m in logged["/estimate"]])
    assert np.abs(est[-250:, 0:3]).max() < 0.2  # hovering at the origin setpoint


def test_serve_stops_cleanly_on_sigint_and_fails_without_a_simulator(vehicle, model, tmp_path):
    """Ctrl-C ends the run between steps: summary printed, log complete, exit 0. With no simulator
    there it says so and exits 1."""
    cert = make_certificate(vehicle, model, tmp_path / "cert.json")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    base = [sys.executable, "-m", "rossgc_mav.apps.cli", "serve", "--sim", f"udpout:127.0.0.1:{port}",
            "--vehicle", vehicle.source, "--certificate", str(cert)]
    alone = subprocess.run([*base, "--wall-timeout", "1"], capture_output=True, text=True, timeout=120)
    assert alone.returncode == 1 and "no sensor data from the simulator" in alone.stderr
    sitl = subprocess.Popen([sys.executable, "-m", "rossgc_mav.apps.cli", "sitl", "--vehicle", vehicle.source, "--udp",
                             f"127.0.0.1:{port}", "--realtime"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # as a terminal's foreground job: SIGINT at its default even when this suite runs as a shell's
    # background job (which ignores SIGINT, and rossgc serve rightly keeps an ignored SIGINT ignored)
    serve = subprocess.Popen([*base, "--realtime", "--log", str(tmp_path / "i.mcap")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while "mag declination" not in (line := serve.stdout.readline()) and time.monotonic() < deadline:
            assert line, "rossgc serve ended early"
        time.sleep(1.0)  # flying
        serve.send_signal(signal.SIGINT)
        try:
            out, err = serve.communicate(timeout=60)  # a hang guard
        except subprocess.TimeoutExpired as e:
            raise AssertionError(f"rossgc serve did not stop within 60 s of SIGINT; stderr so far: {e.stderr!r}")
    finally:
        serve.kill()
        sitl.terminate()
        sitl.wait(timeout=30)
    assert serve.returncode == 0, err
    assert "stopped by signal" in out and "Traceback" not in err
    assert len(read_log(tmp_path / "i.mcap")["/control"]) > 100  # the log was closed properly


def test_service_keeps_hover_against_a_real_time_simulator(vehicle, model):
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), lockstep=False, seed=2, ground_z_m=None,
                             initial_thrusts_N=model.hover_thrust, physics_rate_hz=500.0)
    sim.start_thread()
    link, loop, svc = _service(vehicle, model, sim, refmod.setpoint([0, 0, 0]))
    link.lockstep = False
    try:
        summary = svc.run(2.0, wall_timeout_s=30)
    finally:
        sim.stop()
        link.close()
    assert summary.stopped_by == "duration" and summary.steps > 100
    st = sim.stats()
    assert not st.peer_lockstep and st.lockstep_steps == 0
    # every sample was either answered or, queued behind a slow step, only fed to the estimator
    assert summary.steps + summary.overruns >= 0.95 * 2.0 * 250
    truth = np.array([r.truth for r in loop.history])
    assert np.abs(truth[:, 0:3]).max() < 0.15


def test_service_over_tcp_in_the_4560_layout(vehicle, model):
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), transport="tcp", lockstep=True, seed=3, ground_z_m=None,
                             initial_thrusts_N=model.hover_thrust, physics_rate_hz=500.0)
    sim.start_thread()
    link = Px4Link(f"tcp:127.0.0.1:{sim.address[1]}", home=PX4_SITL_ORIGIN)
    stack = build_stack(FlightSetup(vehicle, model, nominal_gain(vehicle), None, None), link, refmod.setpoint([0, 0, 0]),
                        mag_declination_rad=_declination(sim), truth=lambda: sim.truth.state, keep_history=True)
    loop = stack.loop
    try:
        summary = stack.service.run(1.0, wall_timeout_s=30)
    finally:
        sim.stop()
        link.close()
    assert summary.stopped_by == "duration" and summary.steps == 251
    assert sim.stats().lockstep_steps >= 250
    assert loop.history[-1].estimate.healthy


def test_decoder_time_guards_forged_jumps_and_follows_a_restart():
    d = Decoder(PX4_SITL_ORIGIN)
    kinds = [d.decode(_sensor(1_000_000 + 4000 * k)).kind for k in range(3)]
    assert d.decode(_sensor(2 ** 64 - 1)).kind == "dropped_imu"  # beyond 2^53 us: not a time
    assert d.decode(_sensor(1_000_000_000_000)).kind == "dropped_imu"  # 11.6 days ahead, unconfirmed
    kinds += [d.decode(_sensor(1_012_000 + 4000 * k)).kind for k in range(3)]
    assert kinds == ["imu"] * 6  # the genuine stream goes on
    # the simulator restarts at t = 0: followed after TIME_RESYNC_N consecutive samples
    restart = [d.decode(_sensor(4000 * (k + 1))).kind for k in range(12)]
    assert restart == ["dropped_imu"] * 9 + ["imu"] * 3
    assert d.drops["HIL_SENSOR: time out of range"] == 1 and d.drops["HIL_SENSOR: time jump ahead"] == 1
    assert any("time reset" in k for k in d.drops)
