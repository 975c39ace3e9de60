"""ArduPilot's JSON SITL interface both ways, over real UDP: the built-in plant as a JSON physics
backend (sim.ardupilot_json) and the service-side link (rossgc_mav.links.ardupilot), alone, as a
loopback pair, with a raw-socket stand-in for ArduPilot or for a backend, and with the flight
service flying the backend on the state-message estimator."""
import json
import math
import socket
import struct
import subprocess
import sys

import numpy as np
import pytest

from rossgc_mav.apps import cli
from rossgc_mav.flight import reference as refmod
from rossgc_mav.links.ardupilot import ArduPilotJsonLink, parse_sim
from rossgc_mav.links.ardupilot_wire import pack_servo, pwm_from_controls, unpack_servo
from rossgc_mav.core.actuators import command_from_thrust
from rossgc_mav.flight.estimation.state_kf import StateKf
from rossgc_mav.core.paths import DEFAULT_VEHICLE, VEHICLES
from rossgc_mav.artifacts.flight_setup import load_setup
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.core.vehicle import load_vehicle
from sim.ardupilot_json import ArduPilotJsonSim
from rossgc_mav.links.ardupilot_wire import encode_reply
from sim.plant import AlphaSpec

G = 9.807
DT = 1.0 / 250  # the link's default frame rate


def _state(z_m=10.0):
    s = np.zeros(12)
    s[2] = z_m  # paper frame: z up
    return s


@pytest.fixture
def backend(vehicle, model):
    """A JSON backend in the air at 10 m, motors at hover thrust, no alpha, in its own thread."""
    sim = ArduPilotJsonSim(vehicle, ("127.0.0.1", 0), seed=1, initial_state=_state(),
                           initial_thrusts_N=model.hover_thrust)
    sim.start_thread()
    yield sim
    sim.close()


class ArduPilot:
    """Raw-socket stand-in for ArduPilot SITL: sends servo packets, returns the reply bytes."""

    def __init__(self, sim):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.dst = sim.address

    def frame(self, count, pwm=(1000,) * 16, rate=250) -> bytes:
        self.sock.sendto(struct.pack("<HHI16H", 18458, rate, count, *pwm), self.dst)
        return self.sock.recv(65536)

    def close(self):
        self.sock.close()


def _reply(raw: bytes) -> dict:
    return json.loads(raw)


def _hover_controls(vehicle, model):
    c = np.zeros(16)
    c[[m.output for m in vehicle.motors]] = command_from_thrust(vehicle, model.hover_thrust)
    return c


def _exchange(link, t_s, controls):
    """One lockstep frame through the link: send, then poll until the reply's imu sample."""
    link.send_actuators(t_s, controls)
    return _until(link, "imu")


def _until(link, kind, tries=40):
    got = []
    for _ in range(tries):
        got += link.poll(0.05)
        if any(r.kind == kind for r in got):
            return got
    raise AssertionError(f"no {kind}: {got}, drops {link.decoder.drops}")


# --- the servo packet -------------------------------------------------------------------------------
def test_servo_packet_round_trip_and_rejections():
    p = unpack_servo(pack_servo(1200, 7, [1000 + i for i in range(16)]))
    assert (p.frame_rate_hz, p.frame_count, p.pwm_us[:3]) == (1200, 7, (1000, 1001, 1002))
    assert len(pack_servo(400, 1, [1500] * 16)) == 40
    p32 = unpack_servo(pack_servo(400, 3, [1500] * 32))
    assert len(p32.pwm_us) == 32
    assert pwm_from_controls([0.0, 0.5, 1.0, 1.5, -1.0, math.nan]) == [1000, 1500, 2000, 2000, 1000, 1000]
    for bad, why in [(b"", "bytes"), (struct.pack("<HHI16H", 1234, 400, 1, *[0] * 16), "magic"),
                     (pack_servo(400, 1, [1500] * 16)[:-2], "needs 40"), (pack_servo(0, 1, [1500] * 16), "frame_rate")]:
        with pytest.raises(ValueError, match=why):
            unpack_servo(bad)


def test_sim_spec_for_serve():
    assert parse_sim("ardupilot-json:127.0.0.1:9012") == ("127.0.0.1", 9012)
    assert parse_sim("ardupilot-json") == ("127.0.0.1", 9002)
    assert parse_sim("udpout:127.0.0.1:14560") is None
    for bad in ("ardupilot-json:127.0.0.1:x", "ardupilot-json:127.0.0.1:70000"):
        with pytest.raises(ValueError, match="ardupilot-json"):
            parse_sim(bad)


# --- the backend, driven by a raw ArduPilot stand-in -------------------------------------------------
def test_reply_is_compact_json_that_ardupilots_reader_parses(backend, vehicle, model):
    ap = ArduPilot(backend)
    try:
        raw = ap.frame(1, pwm_from_controls(_hover_controls(vehicle, model)))
    finally:
        ap.close()
    assert raw.startswith(b"\n{") and raw.endswith(b"}\n") and raw.count(b"\n") == 2
    assert b": " not in raw and b", " not in raw and b" " not in raw
    line = raw.decode("ascii").strip("\n")
    got = {k: _ardupilot_read(line, sec, k, n) for sec, k, n in _KEYTABLE}
    assert got["timestamp"] == pytest.approx(DT)
    assert got["position"][2] == pytest.approx(-10.0, abs=1e-3)  # NED: 10 m up is down = -10
    assert got["accel_body"][2] == pytest.approx(-G, abs=0.05)  # FRD specific force at hover
    np.testing.assert_allclose(got["quaternion"], [1, 0, 0, 0], atol=1e-9)
    # the reader is strict: Python's default spacing defeats it (the failure seen with real ArduPilot)
    spaced = json.dumps(json.loads(line))
    with pytest.raises(AssertionError, match="Failed to parse"):
        _ardupilot_read(spaced, "imu", "gyro", 3)


# (section, key, numbers) as ArduPilot's SIM_JSON keytable lists the mandatory fields
_KEYTABLE = [("", "timestamp", 1), ("imu", "gyro", 3), ("imu", "accel_body", 3), ("", "position", 3),
             ("", "velocity", 3), ("", "quaternion", 4), ("", "attitude", 3)]


def _ardupilot_read(line, section, key, n):
    """ArduPilot's SIM_JSON::parse_sensors: strstr the section, strstr the key, skip `key":`,
    then the value must start right there (older builds: sscanf "[%f, %f, %f]")."""
    p = line.find(section)
    assert p >= 0, f"Failed to find {section}"
    p = line.find(key, p + len(section) + 1)
    assert p >= 0, f"Failed to find key {section}/{key}"
    rest = line[p + len(key) + 2:]
    if n == 1:
        return float(rest[:min(i for i in (rest.find(","), rest.find("}")) if i >= 0)])
    assert rest.startswith("["), f"Failed to parse Vector for {section}/{key}: {rest[:12]!r}"
    vals = rest[1:rest.index("]")].split(",")
    assert len(vals) == n, f"Failed to parse Vector for {section}/{key}"
    return [float(v) for v in vals]


def test_lockstep_resend_and_reset(backend):
    ap = ArduPilot(backend)
    try:
        t = [_reply(ap.frame(c))["timestamp"] for c in (1, 2, 3)]
        np.testing.assert_allclose(t, [DT, 2 * DT, 3 * DT])  # one frame of physics per new frame_count
        again = ap.frame(3)  # a resend (ArduPilot lost our reply): the same answer, no step
        st = backend.stats()
        assert _reply(again)["timestamp"] == t[-1] and st.frames == 3 and st.resends == 1
        assert _reply(ap.frame(5))["timestamp"] == pytest.approx(4 * DT)  # a lost frame: still one step
        assert backend.stats().missed_frames == 1
        fell = _reply(ap.frame(6))["position"][2]
        assert fell > -10.0  # motors at 1000 us: falling (NED down grows)
        r = _reply(ap.frame(0))  # ArduPilot restarted: physics back to the start
        assert r["timestamp"] == pytest.approx(DT) and r["position"][2] < fell
        assert r["position"][2] == pytest.approx(-10.0, abs=1e-3)
        assert backend.stats().resets == 1
        t1200 = _reply(ap.frame(1, rate=1200))["timestamp"]  # a new frame rate: 1/1200 s per frame
        assert t1200 == pytest.approx(DT + 1 / 1200) and backend.stats().physics_rate_hz == 1200
        assert _reply(ap.frame(2, rate=400))["timestamp"] == pytest.approx(DT + 1 / 1200 + 1 / 400)
        assert backend.stats().physics_rate_hz == 1200  # 400 Hz x 3 >= the 1000 Hz minimum
    finally:
        ap.close()


def test_malformed_packets_are_counted_and_dropped(backend):
    ap = ArduPilot(backend)
    try:
        for junk in (b"garbage", struct.pack("<HHI16H", 1234, 250, 1, *[1500] * 16),
                     pack_servo(250, 1, [1500] * 16) + b"x", pack_servo(0, 1, [1500] * 16)):
            ap.sock.sendto(junk, backend.address)
        assert _reply(ap.frame(1))["timestamp"] == pytest.approx(DT)  # the first reply is to the good one
        st = backend.stats()
        assert st.malformed == 4 and st.frames == 1 and st.replies == 1
    finally:
        ap.close()


def test_motor_channels_follow_the_vehicle_file_in_ardupilot_order(model):
    """vehicles/iris-ardupilot.toml: motor n on pwm[n-1] as ArduCopter's quad X; the body rates
    come back in FRD with ArduPilot's signs."""
    vehicle = load_vehicle(VEHICLES / "iris-ardupilot.toml")
    hover = 1000 + 1000 * float(command_from_thrust(vehicle, model.hover_thrust[0]))
    cases = {"yaw right (CCW motors 1, 2 faster)": ((0, 1), 2, +1),
             "roll left (right motors 1, 4 faster)": ((0, 3), 0, -1),
             "pitch up (front motors 1, 3 faster)": ((0, 2), 1, +1)}
    for name, (fast, axis, sign) in cases.items():
        with ArduPilotJsonSim(vehicle, ("127.0.0.1", 0), initial_state=_state(),
                              initial_thrusts_N=model.hover_thrust) as sim:
            ap = ArduPilot(sim)
            try:
                pwm = [round(hover + (40 if i in fast else -40)) if i < 4 else 0 for i in range(16)]
                for c in range(1, 26):
                    ap.sock.sendto(pack_servo(250, c, pwm), sim.address)
                    sim.pump(1.0)
                    r = _reply(ap.sock.recv(65536))
            finally:
                ap.close()
        gyro = r["imu"]["gyro"]
        assert sign * gyro[axis] > 0.05, (name, gyro)
        assert abs(gyro[axis]) > 5 * max(abs(g) for i, g in enumerate(gyro) if i != axis), (name, gyro)


# --- the pair: our link flying our backend -------------------------------------------------------------
def test_pair_motors_off_is_free_fall(backend):
    link = ArduPilotJsonLink(backend.address)
    try:
        got = _until(link, "imu")  # the first poll sends frame 0, motors off: the backend answers
        assert [r.kind for r in got] == ["state", "imu"]
        n = 125
        for i in range(n):
            got = _exchange(link, 0.0, np.zeros(16))
        state, imu = got
        t = imu.data.t_s
        assert t == pytest.approx((n + 1) * DT)
        assert isinstance(state.data.values, np.ndarray) and list(state.data.index) == list(range(12))
        z, vz = state.data.values[2], state.data.values[8]  # paper frame, z up
        # thrust decays with the 20 ms motor lag, drag is 0.25 N s/m: close to g t^2 / 2
        assert 10.0 - z == pytest.approx(0.5 * G * t * t, rel=0.1) and vz == pytest.approx(-G * t, rel=0.1)
        assert np.linalg.norm(imu.data.specific_force_m_s2) < 1.0  # weightless, but for drag
        assert backend.stats().frames == n + 1 and not link.decoder.drops
    finally:
        link.close()


def test_pair_hover_pwm_holds(backend, vehicle, model):
    link = ArduPilotJsonLink(backend.address)
    link.armed = True
    hover = _hover_controls(vehicle, model)
    try:
        for _ in range(250):  # 1 s; the first packet is ours, no motors-off kick
            state, imu = _exchange(link, 0.0, hover)
        assert imu.data.t_s == pytest.approx(1.0)
        assert state.data.values[2] == pytest.approx(10.0, abs=0.02)  # PWM is 1 us resolution
        np.testing.assert_allclose(imu.data.specific_force_m_s2, [0, 0, G], atol=0.05)  # FLU, level
        np.testing.assert_allclose(state.data.values[3:6], 0.0, atol=1e-9)
        link.armed = False  # disarmed: all channels 1000 us, motors off
        for _ in range(25):
            state, _ = _exchange(link, 0.0, hover)
        assert state.data.values[8] < -0.2
    finally:
        link.close()


def test_pair_resend_gives_a_duplicate_and_a_new_link_resets(backend, vehicle, model):
    link = ArduPilotJsonLink(backend.address, resend_s=10.0)
    link.armed = True
    try:
        _exchange(link, 0.0, _hover_controls(vehicle, model))
        _exchange(link, 0.0, _hover_controls(vehicle, model))
        link.resend_s = 0.0
        link.resend_actuators()  # as after a lost reply: same frame_count, the backend answers again
        link.resend_s = 10.0
        assert [r.kind for r in _until(link, "duplicate_imu")] == ["duplicate_imu"]
        assert backend.stats().frames == 2 and backend.stats().resends == 1
    finally:
        link.close()
    second = ArduPilotJsonLink(backend.address)  # a restarted autopilot: frame_count from 0 again
    try:
        got = _until(second, "imu")
        assert got[-1].data.t_s == pytest.approx(DT) and backend.stats().resets == 1
    finally:
        second.close()


# --- the link against a raw stand-in backend ------------------------------------------------------------
class Backend:
    """Raw-socket stand-in for a JSON backend: records servo packets, replies what it is told."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.src = None

    @property
    def addr(self):
        return self.sock.getsockname()

    def recv(self):
        data, self.src = self.sock.recvfrom(65536)
        return unpack_servo(data)

    def send(self, payload: bytes):
        self.sock.sendto(payload, self.src)


def _fields(t, **over):
    f = {"timestamp": t, "imu": {"gyro": [0.1, 0.2, 0.3], "accel_body": [0.5, 0.2, -9.8]},
         "position": [1.0, 2.0, -3.0], "velocity": [0.1, -0.2, 0.3], "quaternion": [1.0, 0.0, 0.0, 0.0]}
    f.update(over)
    return f


def test_link_decodes_frames_and_drops_bad_replies():
    be = Backend()
    link = ArduPilotJsonLink(be.addr)
    try:
        assert link.poll(0.0) == []
        first = be.recv()
        assert first.frame_count == 0 and set(first.pwm_us) == {1000} and first.frame_rate_hz == 250
        bad = [b"\nnot json\n", b'\n{"timestamp":NaN}\n', b"\n[1,2]\n", b"\n\n",
               encode_reply({k: v for k, v in _fields(0.01).items() if k != "quaternion"}),
               encode_reply(_fields(0.01, velocity=[0.1, "x", 0.3])),
               encode_reply(_fields(0.01, imu={"gyro": [0, 100.0, 0], "accel_body": [0, 0, -9.8]})),
               encode_reply(_fields(0.01, position=[10 ** 400, 0, 0]))]
        for payload in bad:
            be.send(payload)
        be.send(encode_reply(_fields(0.01, quaternion=[0.5, 0, 0, 0])))  # the state is bad, the IMU is not
        assert [r.kind for r in _until(link, "imu")] == ["dropped_imu", "imu"]  # 100 rad/s: still answered
        be.send(encode_reply(_fields(0.02)))
        got = _until(link, "imu")
        assert [r.kind for r in got] == ["state", "imu"]
        drops = link.decoder.drops
        for why in ("malformed", "timestamp", "not a JSON object", "empty", "quaternion not unit",
                    "neither 'quaternion' nor 'attitude'", "'velocity' is not 3 numbers", "IMU out of range",
                    "number out of range"):
            assert any(why in k for k in drops), (why, drops)
        assert sum(drops.values()) == len(bad) + 1
        state, imu = got
        np.testing.assert_allclose(imu.data.gyro_rad_s, [0.1, -0.2, -0.3])  # FRD -> FLU
        np.testing.assert_allclose(imu.data.specific_force_m_s2, [0.5, -0.2, 9.8])
        np.testing.assert_allclose(state.data.values[[0, 1, 2, 6, 7, 8]], [1, -2, 3, 0.1, 0.2, -0.3])  # NED -> NWU
        assert imu.msg.get_type() == "ARDUPILOT_JSON" and imu.msg.to_dict()["timestamp"] == 0.02
        be.send(encode_reply(_fields(0.01)))  # older than the last: dropped
        be.send(encode_reply({k: v for k, v in _fields(0.03, attitude=[0.1, -0.2, 0.3]).items()
                              if k != "quaternion"}))  # Euler attitude instead of a quaternion
        got = _until(link, "imu")
        assert any("time backwards" in k for k in link.decoder.drops) and got[0].kind == "dropped_imu"
        np.testing.assert_allclose(got[1].data.values[3:6], [0.1, 0.2, -0.3], atol=1e-12)  # FRD -> FLU Euler
        link.armed = True
        controls = np.zeros(16)
        controls[[0, 1, 2, 3]] = [0.1, 0.2, 0.3, 0.4]
        link.send_actuators(0.03, controls)
        p = be.recv()
        assert p.frame_count == 1 and p.pwm_us[:5] == (1100, 1200, 1300, 1400, 1000)
    finally:
        link.close()
        be.sock.close()


def test_link_resends_about_once_a_second_when_the_backend_is_silent():
    be = Backend()
    link = ArduPilotJsonLink(be.addr, resend_s=0.2)
    try:
        link.armed = True
        link.send_actuators(0.0, np.full(16, 0.5))
        for _ in range(14):  # 0.7 s of polling
            assert link.poll(0.05) == []
        be.sock.settimeout(0.0)
        packets = []
        while True:
            try:
                packets.append(be.recv())
            except BlockingIOError:
                break
        assert len(packets) >= 3 and {p.frame_count for p in packets} == {1}  # the same frame again
        assert link.resends == len(packets) - 1
        be.sock.close()  # nobody there at all: polls stay empty, errors are counted, no exception
        for _ in range(10):
            assert link.poll(0.05) == []
        assert all(k.startswith(("receive", "send")) for k in link.decoder.drops)
    finally:
        link.close()


# --- the flight service flying the backend ------------------------------------------------------------
def test_service_holds_hover_on_the_json_backend_with_the_state_estimator(model):
    setup = load_setup(DEFAULT_VEHICLE, None, None)  # PD only, as `rossgc serve` without files
    sim = ArduPilotJsonSim(setup.vehicle, ("127.0.0.1", 0), seed=3, alpha=AlphaSpec("random"),
                           initial_state=_state(5.0), initial_thrusts_N=setup.model.hover_thrust)
    sim.start_thread()
    link = ArduPilotJsonLink(sim.address)
    stack = build_stack(setup, link, refmod.setpoint([0, 0, 5]), source="state", truth=lambda: sim.truth.state,
                        keep_history=True, announce=link.send_statustext)
    loop, estimator = stack.loop, stack.estimator
    try:
        summary = stack.service.run(3.0, wall_timeout_s=60)
    finally:
        sim.close()
        link.close()
    assert isinstance(estimator, StateKf)
    assert summary.stopped_by == "duration" and summary.steps == 751 and not summary.link_drops
    st = sim.stats()
    assert st.frames == summary.steps + 1 and st.resends == 0  # the motors-off first frame, then one per step
    assert estimator.counters.state == summary.steps  # every reply answered was measured first
    truth = np.array([r.truth for r in loop.history])
    assert np.abs(truth[:, 0:3] - [0, 0, 5]).max() < 0.1 and np.abs(truth[:, 3:6]).max() < 0.05
    assert all(r.estimate.healthy for r in loop.history[10:])
    est = np.array([r.estimate.state for r in loop.history[10:]])
    assert np.abs(est[:, 0:3] - truth[10:, 0:3]).max() < 0.02  # the KF tracks the plant through the link


# --- rossgc sitl --ardupilot-json ------------------------------------------------------------------------
def test_sitl_cli_runs_the_json_backend(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "rossgc_mav.apps.cli", "sitl", "--ardupilot-json", f"127.0.0.1:{port}",
                             "--duration", "0.5", "--alpha", "off"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.settimeout(0.2)
    times, count = [], 1
    try:
        while proc.poll() is None:
            ap.sendto(pack_servo(1200, count, [1500] * 4 + [0] * 12), ("127.0.0.1", port))
            try:
                times.append(json.loads(ap.recv(65536))["timestamp"])
                count += 1
            except (socket.timeout, ConnectionRefusedError):
                pass  # not bound yet (resent with the same frame_count, as ArduPilot does)
        out = proc.communicate(timeout=10)[0]
    finally:
        proc.kill()
        ap.close()
    assert proc.returncode == 0, out
    assert times[0] == pytest.approx(1 / 1200) and max(times) >= 0.5 - 1e-6
    assert f"ArduPilot JSON backend on udp 127.0.0.1:{port}" in out
    assert any(ln.startswith("t=") and "at 1200 Hz" in ln for ln in out.splitlines()), out
    assert cli.main(["sitl", "--ardupilot-json", f"127.0.0.1:{port}", "--realtime"]) == 2


def test_shipped_parameter_files_read_as_ardupilot_reads_them():
    """ArduPilot reads a parameter file in 100-byte chunks; a longer line's tail becomes a bogus
    parameter name. Every shipped .parm line must be shorter, and every non-comment line one
    NAME VALUE pair with an ArduPilot-style name (upper case, at most 16 characters)."""
    import re
    files = sorted(VEHICLES.glob("*.parm"))
    assert files, "no .parm files shipped"
    for f in files:
        for n, line in enumerate(f.read_bytes().splitlines(), 1):
            assert len(line) < 100, f"{f.name}:{n} is {len(line)} bytes"
            text = line.decode("ascii").split("#", 1)[0].split()
            if text:
                assert len(text) == 2 and re.fullmatch(r"[A-Z][A-Z0-9_]{0,15}", text[0]), f"{f.name}:{n}: {line!r}"
                float(text[1])
    hover = [line.split()[1] for line in (VEHICLES / "iris-ardupilot.parm").read_text().splitlines()
             if line.startswith("MOT_THST_HOVER")]
    assert len(hover) == 1 and 0.2 < float(hover[0]) < 0.8
