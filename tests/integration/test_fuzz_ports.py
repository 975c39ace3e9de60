"""Hostile input on every MAVLink port: the built-in SITL (sim.px4_sim.Px4Sim), the GCS face
(GcsFace + Commander) and the service's simulator link (FlightService + Px4Link), each on a free
loopback port, get tens of thousands of datagrams from a seeded generator: random bytes,
truncated / bit-flipped / concatenated MAVLink v1 and v2 frames, valid frames of the messages
the port handles with NaN, inf and out-of-range fields, wrong target system/component, time
going backwards, duplicated and replayed frames (>= 1e5 datagrams in all).

Each receiver must keep running (and answer a valid message afterwards), count what it
rejected, let no exception escape, and never pass a NaN/inf to a motor command or the plant."""
from __future__ import annotations

import math
import random
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import Commander, CommanderInputs, Verdict
from rossgc_mav.flight.land_detector import LandDetection
from rossgc_mav.artifacts.flight_setup import FlightSetup
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.telemetry import Telemetry
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.flight import reference as refmod
from rossgc_mav.links.px4 import Px4Link
from rossgc_mav.flight.stack import build_stack
from sim.px4_sim import Px4Sim

N_SITL, N_GCS, N_SERVICE = 45_000, 40_000, 20_000  # >= 1e5 in all
BATCH = 64

WEIRD_FLOATS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, 0.0, -0.0, 1.0, -1.0, 1e9, 21196.0)
_INT_RANGES = {f"{s}int{b}_t": ((0, 2 ** b - 1) if s == "u" else (-2 ** (b - 1), 2 ** (b - 1) - 1))
               for s in ("", "u") for b in (8, 16, 32, 64)}


class Fuzzer:
    """Seeded datagram generator over a set of message types (pymavlink classes)."""

    def __init__(self, seed: int, types: list[str], target=(1, 1)):
        self.r = random.Random(seed)
        self.classes = [getattr(mav, f"MAVLink_{t.lower()}_message") for t in types]
        self.target = target
        self.enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
        self.sent: list[bytes] = []  # recent valid frames, for replays
        self.now_us: int | None = None  # set: time fields stay within 2 s behind / 0.5 s ahead of it

    def scalar(self, ftype: str):
        r = self.r
        if ftype in ("float", "double"):
            return r.choice(WEIRD_FLOATS) if r.random() < 0.4 else r.uniform(-1e4, 1e4) * r.choice((1e-3, 1, 1e3))
        lo, hi = _INT_RANGES[ftype]
        k = r.random()
        return lo if k < 0.1 else hi if k < 0.2 else r.randint(max(lo, -300), min(hi, 70000)) if k < 0.8 \
            else r.randint(lo, hi)

    def message(self, cls=None, **fixed):
        """A valid frame of a random (or given) type with hostile field values."""
        r = self.r
        cls = cls or r.choice(self.classes)
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        args = []
        for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
            n = lengths[name]
            if name in fixed:
                v = fixed[name]
            elif ftype == "char":
                v = r.randbytes(r.randint(0, max(n, 1)))
            elif self.now_us is not None and name in ("time_usec", "time_boot_ms"):
                k = r.random()  # backwards, a duplicate of now, or a little ahead
                t = self.now_us - r.randint(0, 2_000_000) if k < 0.5 else self.now_us if k < 0.7 \
                    else self.now_us + r.randint(1, 500_000)
                v = max(0, t if name == "time_usec" else t // 1000)
            elif name in ("target_system", "target_component") and r.random() < 0.7:
                v = self.target[name == "target_component"] if r.random() < 0.8 else 0
            elif n:
                v = [self.scalar(ftype) for _ in range(n)]
            else:
                v = self.scalar(ftype)
            args.append(v)
        m = cls(*args)
        self.enc.srcSystem = 255 if r.random() < 0.9 else r.randint(0, 255)
        return m.pack(self.enc, force_mavlink1=r.random() < 0.15 and cls.id < 256)

    def datagram(self) -> bytes:
        r = self.r
        k = r.random()
        if k < 0.1:
            return r.randbytes(r.randint(0, 300))
        if k < 0.15 and self.sent:  # replay an earlier frame (duplicate / old time)
            return r.choice(self.sent)
        frame = self.message()
        if len(self.sent) < 512:
            self.sent.append(frame)
        else:
            self.sent[r.randrange(512)] = frame
        if k < 0.55:
            return frame
        if k < 0.7:
            return frame[:r.randrange(len(frame))]  # truncated
        if k < 0.85:
            b = bytearray(frame)
            for _ in range(r.randint(1, 6)):
                b[r.randrange(len(b))] ^= 1 << r.randrange(8)
            return bytes(b)
        if k < 0.93:
            return frame + self.message()  # two frames in one datagram
        return r.randbytes(r.randint(1, 8)) + frame  # garbage before a frame


def _finite(a) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, dtype=float))))


# --- the built-in SITL ---------------------------------------------------------------------------
SITL_TYPES = ["HEARTBEAT", "HIL_ACTUATOR_CONTROLS", "COMMAND_LONG", "HIL_SENSOR", "PARAM_SET", "SET_MODE"]


def test_sitl_survives_hostile_datagrams(vehicle, model):
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), lockstep=True, seed=1, physics_rate_hz=500.0)
    fz = Fuzzer(1, SITL_TYPES)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim.start_thread()
    try:
        sock.sendto(fz.message(mav.MAVLink_heartbeat_message, base_mode=128), sim.address)  # become the peer
        time.sleep(0.05)
        t0 = time.monotonic()
        for i in range(N_SITL):
            (other if i % 50 == 0 else sock).sendto(fz.datagram(), sim.address)
            if i % BATCH == BATCH - 1:
                tr = sim.truth
                assert _finite(tr.state) and _finite(tr.thrusts_N), f"non-finite plant after {i} datagrams"
                assert tr.thrusts_N.min() >= 0 and tr.thrusts_N.max() <= vehicle.max_thrust_N + 1e-9
                assert _finite(sim.plant._target)
                time.sleep(0.0005)  # let the simulator thread read (the kernel drops what overflows)
        rate = N_SITL / (time.monotonic() - t0)
        # still alive: a valid command gets its COMMAND_ACK, sensors still stream
        sock.settimeout(0.2)
        enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        acks, sensors = 0, 0
        for _ in range(20):
            sock.sendto(enc.heartbeat_encode(2, 0, 128, 0, 4).pack(enc), sim.address)
            sock.sendto(enc.command_long_encode(1, 51, 511, 0, 115, 20000, 0, 0, 0, 0, 0).pack(enc), sim.address)
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                try:
                    data = sock.recv(65535)
                except (socket.timeout, OSError):
                    break
                for m in mav.MAVLink(None).parse_buffer(data) or []:
                    acks += m.get_type() == "COMMAND_ACK" and m.command == 511
                    sensors += m.get_type() == "HIL_SENSOR"
            if acks and sensors:
                break
        st = sim.stats()
        assert sim.error is None and sim._thread is not None and sim._thread.is_alive()
    finally:
        sim.close()
        sock.close()
        other.close()
    log = sim.truth_log()
    assert _finite(log.state) and _finite(log.thrusts_N)
    assert acks >= 1 and sensors >= 1
    assert st.malformed > 1000 and st.foreign > 100
    print(f"\nSITL: {N_SITL} datagrams at {rate:.0f}/s; malformed {st.malformed}, foreign {st.foreign}, "
          f"actuator msgs {st.actuator_received}, heartbeats {st.heartbeats}")


# --- the GCS face ------------------------------------------------------------------------------
GCS_TYPES = ["HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "PARAM_SET",
             "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM",
             "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL", "MISSION_ACK", "SET_MODE", "PING",
             "TIMESYNC", "FILE_TRANSFER_PROTOCOL", "HIL_SENSOR"]
_COMMANDS = (400, 22, 21, 20, 300, 176, 192, 512, 511, 520, 410, 0, 65535)


def test_gcs_face_survives_hostile_datagrams(caplog):
    face = GcsFace(targets=())
    commander = Commander()
    fz = Fuzzer(2, GCS_TYPES)
    state = np.zeros(12)
    t = 0.0
    handler_errors = 0
    caplog.set_level("WARNING", logger="rossgc_mav.gcs.face")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)
            t0 = time.monotonic()
            for i in range(N_GCS):
                if fz.r.random() < 0.3:  # commands the face decodes, with hostile parameters
                    cls = fz.r.choice((mav.MAVLink_command_long_message, mav.MAVLink_command_int_message))
                    data = fz.message(cls, command=fz.r.choice(_COMMANDS))
                else:
                    data = fz.datagram()
                sock.sendto(data, face.address)
                if i % BATCH == BATCH - 1:
                    cmds = face.poll()
                    out = commander.update(t, CommanderInputs(state, True, True, cmds,
                                                              landing=LandDetection.on_ground(t)))
                    face.answer(out.verdicts)
                    assert _finite(out.reference), f"non-finite reference after {i} datagrams: {cmds}"
                    face.publish(Telemetry.from_commander(out, state, True, True))
                    t += 0.01
                    handler_errors += sum("dropped" in r.getMessage() for r in caplog.records)
                    caplog.clear()
            rate = N_GCS / (time.monotonic() - t0)
            for _ in range(50):  # what is still queued
                face.answer([Verdict(False, "fuzz")] * len(face.poll()))
            while True:  # drain the replies to the fuzz
                try:
                    sock.settimeout(0.01)
                    sock.recv(65535)
                except (socket.timeout, OSError):
                    break
            enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
            # still alive: a PING gets its reply
            sock.sendto(enc.ping_encode(12345, 7, 0, 0).pack(enc), face.address)
            time.sleep(0.05)
            assert face.poll() == ()
            sock.settimeout(0.5)
            reply = [m for m in mav.MAVLink(None).parse_buffer(sock.recv(65535)) or [] if m.get_type() == "PING"]
    finally:
        face.close()
    c = face.counters
    assert reply and reply[0].seq == 7 and reply[0].time_usec == 12345
    assert c["malformed"] > 1000 and c["not_for_us"] > 100 and c["rx"] > 10000
    print(f"\nGCS: {N_GCS} datagrams at {rate:.0f}/s; rx {c['rx']}, malformed {c['malformed']}, "
          f"not_for_us {c['not_for_us']}, unsupported {sum(v for k, v in c.items() if k.startswith('unsupported'))},"
          f" handler exceptions caught {handler_errors}")


# --- the service's simulator link ---------------------------------------------------------------
SERVICE_TYPES = ["HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "ODOMETRY", "ATTITUDE", "LOCAL_POSITION_NED",
                 "COMMAND_ACK", "HEARTBEAT"]


def _sensor(enc, t_us):
    return enc.hil_sensor_encode(t_us, 0.0, 0.0, -9.81, 0.0, 0.0, 0.0, 0.21, 0.0, 0.43, 955.0, 0.0, 488.0, 15.0,
                                 0x1FFF, 0).pack(enc)


def _gps(enc, t_us):
    return enc.hil_gps_encode(t_us, 3, 473977420, 85455940, 488000, 30, 40, 0, 0, 0, 0, 0, 10, 0, 0).pack(enc)


@pytest.mark.parametrize("source", ["sensors", "state"])
def test_service_link_survives_hostile_datagrams(vehicle, model, source):
    sim_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # we are the "simulator"
    sim_sock.bind(("127.0.0.1", 0))
    sim_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    link = Px4Link(f"udpout:127.0.0.1:{sim_sock.getsockname()[1]}", home=PX4_SITL_ORIGIN)
    stack = build_stack(FlightSetup(vehicle, model, nominal_gain(vehicle), None, None), link,
                        refmod.setpoint([0, 0, 0]), source=source, keep_history=True, link_timeout_s=30.0)
    loop, svc = stack.loop, stack.service
    stop = threading.Event()
    result = {}

    def fly():
        try:
            result["summary"] = svc.run(wall_timeout_s=80.0, stop=stop)
        except BaseException as e:  # surfaced below
            import traceback
            result["error"] = e
            result["traceback"] = traceback.format_exc()

    th = threading.Thread(target=fly, daemon=True)
    th.start()
    fz = Fuzzer(3 if source == "sensors" else 4, SERVICE_TYPES, target=(1, 1))
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=51)
    actuators, bad = 0, 0
    n = N_SERVICE // 2
    try:
        _, link_addr = sim_sock.recvfrom(65535)  # the link's heartbeat: its address
        sim_sock.setblocking(False)
        t_us = 1_000_000
        t0 = time.monotonic()
        for i in range(n):
            fz.now_us = t_us
            if i % 4 == 0:  # a valid sample now and then keeps the loop stepping
                t_us += 4000
                if i % 100 == 0:
                    sim_sock.sendto(_gps(enc, t_us), link_addr)
                sim_sock.sendto(_sensor(enc, t_us), link_addr)
            sim_sock.sendto(fz.datagram(), link_addr)
            if i % BATCH == BATCH - 1:
                time.sleep(0.001)
                a, b = _read_actuators(sim_sock)
                actuators, bad = actuators + a, bad + b
        rate = n / (time.monotonic() - t0)
        time.sleep(0.2)
        a, b = _read_actuators(sim_sock)
        actuators, bad = actuators + a, bad + b
        steps_before = loop.steps
        t_us += 1_000_000  # past every fuzzed time
        for k in range(10):  # still stepping on valid samples
            t_us += 4000
            sim_sock.sendto(_sensor(enc, t_us), link_addr)
            time.sleep(0.02)
    finally:
        stop.set()
        th.join(timeout=20)
        link.close()
        sim_sock.close()
    assert "error" not in result, result.get("traceback")
    assert not th.is_alive()
    assert loop.steps > steps_before and actuators > 100
    assert bad == 0, f"{bad} HIL_ACTUATOR_CONTROLS with non-finite or out-of-range controls"
    ctl = np.array([r.control.controls for r in loop.history])
    assert _finite(ctl) and ctl.min() >= 0.0 and ctl.max() <= 1.0
    drops = result["summary"].link_drops
    assert drops.get("malformed datagram", 0) > 500 and len(drops) > 5
    print(f"\nservice link ({source}): {n} fuzz datagrams (+ valid samples) at {rate:.0f}/s; steps {loop.steps}, "
          f"actuator msgs checked {actuators}, drops {sum(drops.values())} in {len(drops)} kinds")


def _read_actuators(sock) -> tuple[int, int]:
    """(HIL_ACTUATOR_CONTROLS read, how many had a non-finite or out-of-range control)."""
    n = bad = 0
    p = mav.MAVLink(None)
    while True:
        try:
            data = sock.recv(65535)
        except (BlockingIOError, OSError):
            return n, bad
        for m in p.parse_buffer(data) or []:
            if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                n += 1
                c = np.asarray(m.controls, dtype=float)
                bad += not (np.all(np.isfinite(c)) and c.min() >= 0.0 and c.max() <= 1.0)


# --- holes the fuzz found in the service's link (rossgc_mav/px4_link.py), fixed there -----------------
def _one_service(vehicle, model):
    sim_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim_sock.bind(("127.0.0.1", 0))
    link = Px4Link(f"udpout:127.0.0.1:{sim_sock.getsockname()[1]}", home=PX4_SITL_ORIGIN)
    stack = build_stack(FlightSetup(vehicle, model, nominal_gain(vehicle), None, None), link,
                        refmod.setpoint([0, 0, 0]), link_timeout_s=30.0)
    return sim_sock, link, stack.loop, stack.service


def _fly_with(vehicle, model, frames_after_hello):
    sim_sock, link, loop, svc = _one_service(vehicle, model)
    stop, result = threading.Event(), {}
    th = threading.Thread(target=lambda: result.update(s=svc.run(wall_timeout_s=20.0, stop=stop)), daemon=True)
    th.start()
    try:
        _, addr = sim_sock.recvfrom(65535)
        enc = mav.MAVLink(None, srcSystem=1, srcComponent=51)
        for f in frames_after_hello(enc):
            sim_sock.sendto(f, addr)
            time.sleep(0.01)
        time.sleep(0.2)
        alive = th.is_alive()
    finally:
        stop.set()
        th.join(timeout=10)
        link.close()
        sim_sock.close()
    return alive, loop


def test_service_survives_a_sensor_time_at_the_uint64_limit(vehicle, model):
    """Once its answer's time_usec overflowed the uint64 field: struct.error ended the loop."""
    alive, loop = _fly_with(vehicle, model, lambda enc: [_sensor(enc, 1_000_000), _sensor(enc, 2 ** 64 - 1),
                                                         _sensor(enc, 2 ** 64 - 1)])
    assert alive


def test_one_forged_future_sample_does_not_lock_out_the_simulator(vehicle, model):
    """Once every genuine sample after a forged one far in the future was 'time backwards'."""
    def frames(enc):
        yield from (_sensor(enc, 1_000_000 + 4000 * k) for k in range(5))
        yield _sensor(enc, 1_000_000_000_000)  # 11.6 days ahead
        yield from (_sensor(enc, 1_020_000 + 4000 * k) for k in range(20))
    alive, loop = _fly_with(vehicle, model, frames)
    assert alive and loop.steps >= 20


def test_gcs_face_denies_absurd_position_targets():
    """Finite but absurd targets (the fuzz found them: a Goto 1e43 m away overflowed the commander's
    min-snap move into a NaN reference) are refused at the face."""
    face = GcsFace(targets=())
    commander = Commander()
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.settimeout(0.5)
            out = commander.update(0.0, CommanderInputs(np.zeros(12), True, True, (),
                                                        landing=LandDetection.on_ground(0.0)))
            face.publish(Telemetry.from_commander(out, np.zeros(12), True, True))
            sock.sendto(enc.command_int_encode(1, 1, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0,
                                               -1, 0, 0, 0, 2_000_000_000, 85455940, 500.0).pack(enc), face.address)
            sock.sendto(enc.command_long_encode(1, 1, mav.MAV_CMD_DO_REPOSITION, 0, -1, 0, 0, 0, 47.39, 8.54,
                                                3e30).pack(enc), face.address)
            sock.sendto(enc.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                                 1e30, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc),
                        face.address)
            time.sleep(0.05)
            cmds = face.poll()
            acks = []
            end = time.monotonic() + 1.0
            while len(acks) < 2 and time.monotonic() < end:
                acks += [m for m in mav.MAVLink(None).parse_buffer(sock.recv(65535)) or []
                         if m.get_type() == "COMMAND_ACK"]
    finally:
        face.close()
    assert cmds == ()
    assert [a.result for a in acks] == [mav.MAV_RESULT_DENIED] * 2
    assert face.counters["unsupported:setpoint (out of range)"] == 1
