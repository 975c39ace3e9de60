"""GcsFace telemetry as PX4 SITL sends it, over real loopback UDP with pymavlink as the peer and a
fake clock: per-link sequence numbers, PROTOCOL_VERSION, GET_MESSAGE_INTERVAL, chunked STATUSTEXT,
the engage/disengage rate limit, and the GPS_RAW_INT / ODOMETRY / ALTITUDE / GPS_GLOBAL_ORIGIN /
battery streams."""
from __future__ import annotations

import math
import socket
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.frames import dcm_from_quat
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.telemetry import Telemetry
from test_gcs_face import Clock, poll_until  # one fake clock and one poll helper for the face's tests

HOVER_N = 1.5 * 9.807 / 4  # the iris's rotor thrust in hover [N]
PROTOCOL_VERSION_ID, PROTOCOL_VERSION_CRC_EXTRA = 300, 217  # minimal.xml; MAVLink C headers


class RawPeer:
    """A ground station that keeps every datagram: pymavlink parses what it knows; PROTOCOL_VERSION,
    which pymavlink 2.4.50 does not generate, is decoded here from its definition (CRC checked)."""

    def __init__(self, system_id=255):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.addr = self.sock.getsockname()
        self.mav = mav.MAVLink(None, srcSystem=system_id, srcComponent=190)
        self.face_addr = None
        self.frames: list = []  # every message received, in order: pymavlink message or dict (PROTOCOL_VERSION)

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.face_addr)

    def command(self, command, *params):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(1, 1, command, 0, *p))

    def read(self) -> list:
        """Everything waiting now (the face sends synchronously on loopback)."""
        new = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                break
            new.append(self._decode(data))
        self.frames += new
        return new

    def _decode(self, data: bytes):
        assert data[0] == 0xFD, "not MAVLink 2"
        if int.from_bytes(data[7:10], "little") == PROTOCOL_VERSION_ID:
            from pymavlink.generator.mavcrc import x25crc
            n = data[1]
            crc = x25crc(data[1:10 + n])
            crc.accumulate([PROTOCOL_VERSION_CRC_EXTRA])
            assert struct.unpack_from("<H", data, 10 + n)[0] == crc.crc, "bad PROTOCOL_VERSION checksum"
            version, vmin, vmax = struct.unpack_from("<HHH", data[10:10 + n].ljust(22, b"\0"))
            return {"type": "PROTOCOL_VERSION", "seq": data[4], "version": version, "min": vmin, "max": vmax}
        (m,) = mav.MAVLink(None).parse_buffer(data)  # one frame per datagram
        return m

    def close(self):
        self.sock.close()


def kind(m) -> str:
    return m["type"] if isinstance(m, dict) else m.get_type()


def seq(m) -> int:
    return m["seq"] if isinstance(m, dict) else m.get_seq()


def telemetry(t=1.0, state=None, armed=False, healthy=True, std=None, thrust=None, home=(0.0, 0.0, 0.0)):
    return Telemetry(time_s=t, state=np.zeros(12) if state is None else np.asarray(state, float), armed=armed,
                     mode="HOLD", landed_state="IN_AIR" if armed else "ON_GROUND", estimator_healthy=healthy,
                     certificate_ok=True, home_m=np.asarray(home, float), state_std=std,
                     thrust_N=None if thrust is None else np.asarray(thrust, float))


@pytest.fixture
def two_peers():
    a, b, clock = RawPeer(), RawPeer(system_id=254), Clock()
    face = GcsFace(targets=[a.addr, b.addr], clock=clock)
    a.face_addr = b.face_addr = face.address
    yield face, a, b, clock
    face.close()
    a.close()
    b.close()


def answered(face, peer, n=1):
    """Poll until the face has read what ``peer`` sent (link-level requests are answered in poll)."""
    poll_until(face, 99, 0.1 * n)
    return peer.read()


def test_sequence_numbers_count_up_by_one_per_message_on_each_link(two_peers):
    face, a, b, clock = two_peers
    for step in range(400):  # 4 s of streams at 100 Hz, requests from b only, a long text now and then
        face.publish(telemetry(t=step * 0.01))
        if step % 50 == 0:
            b.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            poll_until(face, 99, 0.02)
            face.announce("x" * 120)  # three chunks
        clock.t += 0.01
        a.read()
        b.read()
    assert len(a.frames) > 300 and len(b.frames) > len(a.frames)  # b also got its replies
    for peer in (a, b):
        numbers = [seq(m) for m in peer.frames]
        assert numbers[0] == 0
        gaps = {(y - x) % 256 for x, y in zip(numbers, numbers[1:])}
        assert gaps == {1}, gaps  # wraps 255 -> 0, never skips nor repeats
    assert sum(kind(m) == "AUTOPILOT_VERSION" for m in a.frames) == 0  # replies go to the asker only


def test_protocol_version_is_answered_to_both_requests_before_any_telemetry(two_peers):
    face, a, _, _ = two_peers
    a.command(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)  # what QGroundControl sends on connect
    a.command(mav.MAV_CMD_REQUEST_MESSAGE, PROTOCOL_VERSION_ID)
    got = [m for m in answered(face, a) if kind(m) in ("PROTOCOL_VERSION", "COMMAND_ACK")]
    assert [kind(m) for m in got] == ["PROTOCOL_VERSION", "COMMAND_ACK"] * 2  # the message, then the ACK
    for pv in got[0::2]:
        assert (pv["version"], pv["min"], pv["max"]) == (200, 100, 200)
    assert [(m.command, m.result) for m in got[1::2]] == [
        (mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, mav.MAV_RESULT_ACCEPTED),
        (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_RESULT_ACCEPTED)]


def test_get_message_interval_reports_each_streams_interval(two_peers):
    face, a, _, _ = two_peers
    face.publish(telemetry())
    a.read()
    a.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ODOMETRY, 50000)  # MAVSDK set_rate_odometry(20)
    a.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_BATTERY_STATUS, -1)
    asked = {mav.MAVLINK_MSG_ID_ATTITUDE: 50000, mav.MAVLINK_MSG_ID_ODOMETRY: 50000,
             mav.MAVLINK_MSG_ID_BATTERY_STATUS: -1, mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1000000,
             mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 10000000,
             mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 0, 9999: 0}  # on request only, unknown: "not available"
    for msg_id in asked:
        a.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, msg_id)
    msgs = answered(face, a, 3)
    assert [m.result for m in msgs if kind(m) == "COMMAND_ACK" and m.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL] \
        == [mav.MAV_RESULT_ACCEPTED] * 2
    replies = [m for m in msgs if kind(m) in ("MESSAGE_INTERVAL", "COMMAND_ACK")
               and not (kind(m) == "COMMAND_ACK" and m.command != mav.MAV_CMD_GET_MESSAGE_INTERVAL)]
    assert [kind(m) for m in replies] == ["MESSAGE_INTERVAL", "COMMAND_ACK"] * len(asked)
    assert {m.message_id: m.interval_us for m in replies[0::2]} == asked
    assert {m.result for m in replies[1::2]} == {mav.MAV_RESULT_ACCEPTED}


def test_a_120_character_statustext_arrives_as_chunks_and_reassembles_whole(two_peers):
    face, a, _, _ = two_peers
    text = "".join(f"{i:03d}," for i in range(30))  # 120 characters, each position readable
    face.announce(text, mav.MAV_SEVERITY_WARNING)
    face.announce("short")
    face.announce("y" * 60)
    texts = [m for m in a.read() if kind(m) == "STATUSTEXT"]
    first = [m for m in texts if m.id == texts[0].id]
    assert texts[0].id != 0 and [m.chunk_seq for m in first] == [0, 1, 2]
    assert [len(m.text) for m in first] == [50, 50, 20] and {m.severity for m in first} == {mav.MAV_SEVERITY_WARNING}
    assert "".join(m.text for m in first) == text
    short = next(m for m in texts if m.text == "short")
    assert (short.id, short.chunk_seq) == (0, 0)
    third = [m for m in texts if m.id not in (0, texts[0].id)]
    assert "".join(m.text for m in third) == "y" * 60 and [m.chunk_seq for m in third] == [0, 1]


def test_nn_engage_disengage_announcements_are_limited_and_the_latest_state_wins(two_peers):
    face, a, _, clock = two_peers

    def texts():
        """Whole texts, chunks joined."""
        out = {}
        for m in a.read():
            if kind(m) == "STATUSTEXT":
                key = ("single", len(out)) if m.id == 0 else m.id
                out[key] = out.get(key, "") + m.text
        return list(out.values())

    face.announce("NN engaged at t=1.000 s: V/c=0.1 <= 0.5")
    face.announce("NN disengaged at t=1.500 s: V > c (V/c=1.2); PD only", mav.MAV_SEVERITY_WARNING)
    face.announce("NN engaged at t=2.000 s: V/c=0.2 <= 0.5")
    face.announce("NN disengaged at t=2.500 s: V > c (V/c=1.3); PD only", mav.MAV_SEVERITY_WARNING)
    face.announce("estimate healthy")  # other texts are never held
    assert texts() == ["NN engaged at t=1.000 s: V/c=0.1 <= 0.5", "estimate healthy"]
    assert face.counters["announce_held"] == 3
    clock.t += 4.9
    face.publish(telemetry())
    assert texts() == []
    clock.t += 0.1  # the hold-off ends: the latest state, saying how many changes it sums up
    face.publish(telemetry())
    (latest,) = texts()
    assert latest.startswith("NN disengaged at t=2.500 s") and "3 changes" in latest


def test_gps_raw_int_odometry_altitude_and_origin_from_the_estimate(two_peers):
    face, a, _, _ = two_peers
    s = np.zeros(12)
    s[0:3] = [3.0, 4.0, 5.0]  # 3 m north, 4 m west, 5 m up
    s[3:6] = [0.1, -0.2, 0.6]
    s[6:9] = [1.0, -1.0, 0.5]  # 1 m/s north, 1 m/s east, 0.5 m/s up
    s[9:12] = [0.01, 0.02, 0.03]
    std = np.linspace(0.1, 1.2, 12)
    face.publish(telemetry(state=s, std=std, home=(0.0, 0.0, 1.0)))
    got = {kind(m): m for m in a.read()}

    g, gp = got["GPS_RAW_INT"], got["GLOBAL_POSITION_INT"]
    assert g.fix_type == mav.GPS_FIX_TYPE_3D_FIX and (g.lat, g.lon, g.alt) == (gp.lat, gp.lon, gp.alt)
    assert g.alt_ellipsoid == g.alt and g.vel == round(100 * math.sqrt(2)) and g.cog == 4500  # towards north-east
    assert (g.eph, g.epv, g.satellites_visible) == (0xFFFF, 0xFFFF, 0xFF)  # not known to the service: unknown
    assert g.h_acc == round(1000 * math.hypot(std[0], std[1])) and g.v_acc == round(1000 * std[2])

    o, q = got["ODOMETRY"], got["ATTITUDE_QUATERNION"]
    assert (o.frame_id, o.child_frame_id) == (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD)
    assert o.estimator_type == mav.MAV_ESTIMATOR_TYPE_AUTOPILOT
    np.testing.assert_allclose([o.x, o.y, o.z], [3.0, -4.0, -5.0], atol=1e-6)
    np.testing.assert_allclose(o.q, [q.q1, q.q2, q.q3, q.q4], atol=1e-6)
    v_ned = dcm_from_quat(np.array(o.q, float)) @ [o.vx, o.vy, o.vz]  # body FRD back to NED
    np.testing.assert_allclose(v_ned, [1.0, 1.0, -0.5], atol=1e-5)
    np.testing.assert_allclose([o.rollspeed, o.pitchspeed, o.yawspeed], [0.01, -0.02, -0.03], atol=1e-6)
    diag = [0, 6, 11, 15, 18, 20]  # (i, i) of the 6 x 6 upper-right triangle, row-major
    np.testing.assert_allclose([o.pose_covariance[i] for i in diag], std[0:6] ** 2, rtol=1e-5)
    np.testing.assert_allclose([o.velocity_covariance[i] for i in diag[3:]], std[9:12] ** 2, rtol=1e-5)
    trace = sum(o.velocity_covariance[i] for i in diag[:3])  # a rotation keeps the trace
    assert trace == pytest.approx(float(np.sum(std[6:9] ** 2)), rel=1e-5)

    alt = got["ALTITUDE"]
    assert alt.altitude_local == pytest.approx(5.0) and alt.altitude_relative == pytest.approx(4.0)
    assert alt.altitude_amsl == pytest.approx(alt.altitude_monotonic) == pytest.approx(gp.alt / 1000, abs=1e-3)
    assert math.isnan(alt.altitude_terrain) and math.isnan(alt.bottom_clearance)

    origin = got["GPS_GLOBAL_ORIGIN"]
    assert (origin.latitude, origin.longitude, origin.altitude) == (
        round(PX4_SITL_ORIGIN.lat_deg * 1e7), round(PX4_SITL_ORIGIN.lon_deg * 1e7), round(PX4_SITL_ORIGIN.alt_m * 1000))

    face.publish(telemetry(t=2.0, state=s, healthy=False))  # no uncertainty known, estimate unhealthy
    a.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_GPS_RAW_INT)
    a.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_ODOMETRY)
    got = {kind(m): m for m in answered(face, a)}
    assert got["GPS_RAW_INT"].fix_type == mav.GPS_FIX_TYPE_NO_FIX and got["GPS_RAW_INT"].h_acc == 0
    assert all(math.isnan(c) for c in got["ODOMETRY"].pose_covariance)


def test_new_streams_run_at_px4s_rates(two_peers):
    face, a, _, clock = two_peers
    for step in range(1000):  # 10 s at 100 Hz
        face.publish(telemetry(t=step * 0.01, std=np.full(12, 0.1)))
        clock.t += 0.01
        a.read()
    count = {k: sum(kind(m) == k for m in a.frames)
             for k in ("GPS_RAW_INT", "BATTERY_STATUS", "ALTITUDE", "ODOMETRY", "GPS_GLOBAL_ORIGIN")}
    want = {"GPS_RAW_INT": 10, "BATTERY_STATUS": 5, "ALTITUDE": 10, "ODOMETRY": 100, "GPS_GLOBAL_ORIGIN": 1}
    assert all(abs(count[k] - n) <= max(1, n // 10) for k, n in want.items()), count  # (a 100 Hz publish grid)


def test_battery_in_sys_status_and_battery_status_sags_and_drains_with_the_sent_thrust(two_peers):
    face, a, _, clock = two_peers
    idle = RawPeer()  # a second face with the same pack, motors off
    face_off = GcsFace(targets=[idle.addr], clock=clock)

    def battery(peer, kinds=("SYS_STATUS", "BATTERY_STATUS")):
        got = {kind(m): m for m in peer.read() if kind(m) in kinds}
        return got["SYS_STATUS"], got["BATTERY_STATUS"]

    try:
        face.publish(telemetry(t=0.0, armed=True, thrust=[HOVER_N] * 4))
        face_off.publish(telemetry(t=0.0))
        st, bs = battery(a)
        st_off, bs_off = battery(idle)
        bit = mav.MAV_SYS_STATUS_SENSOR_BATTERY
        assert st.onboard_control_sensors_present & bit and st.onboard_control_sensors_health & bit
        assert st.voltage_battery == bs.voltages[0] and set(bs.voltages[1:]) == {0xFFFF}  # pack voltage first
        assert st.current_battery == bs.current_battery and st.battery_remaining == bs.battery_remaining == 100
        assert bs.type == mav.MAV_BATTERY_TYPE_LIPO and bs.charge_state == mav.MAV_BATTERY_CHARGE_STATE_OK
        assert 14800 <= bs.voltages[0] < bs_off.voltages[0] <= 16800  # 4S, sagging under load
        assert 1100 <= bs.current_battery <= 1250 and bs_off.current_battery == 50  # [cA]: 11-12.5 A, avionics
        for step in range(1, 6001):  # 60 s of hover on the sensor clock
            clock.t += 0.01
            face.publish(telemetry(t=step * 0.01, armed=True, thrust=[HOVER_N] * 4))
        a.read()
        clock.t += 5.0
        face.publish(telemetry(t=60.01, armed=True, thrust=[HOVER_N] * 4))
        st, bs = battery(a)
        assert bs.current_consumed == pytest.approx(bs.current_battery / 100 * 60 / 3.6, rel=0.02)  # [mAh]
        assert bs.battery_remaining == 96 and bs.voltages[0] < st_off.voltage_battery
    finally:
        face_off.close()
        idle.close()
