"""GcsFace protocol details over a real loopback UDP socket, with pymavlink as the peer and a
fake clock for the stream rates."""
from __future__ import annotations

import dataclasses
import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import Arm, SetMode, SetParam, Setpoint, Takeoff, Verdict
from rossgc_mav.gcs.param_table import vehicle_table
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.telemetry import PX4_MODES, Telemetry
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class Peer:
    """A GCS: its own UDP socket (the face's target), pymavlink encoder/parser."""

    def __init__(self, system_id=255):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.addr = self.sock.getsockname()
        self.mav = mav.MAVLink(None, srcSystem=system_id, srcComponent=190)
        self.parser = mav.MAVLink(None)
        self.face_addr = None

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.face_addr)

    def send_raw(self, data: bytes):
        self.sock.sendto(data, self.face_addr)

    def drain(self, timeout_s=0.2) -> list:
        out, end = [], time.monotonic() + timeout_s
        self.sock.settimeout(0.02)
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            out += self.parser.parse_buffer(data) or []
        return out

    def close(self):
        self.sock.close()


def telemetry(t=1.0, state=None, armed=False, mode="HOLD", healthy=True, cert=True, home=(0.0, 0.0, 0.0)):
    return Telemetry(time_s=t, state=np.zeros(12) if state is None else np.asarray(state, float), armed=armed,
                     mode=mode, landed_state="ON_GROUND", estimator_healthy=healthy, certificate_ok=cert,
                     home_m=np.asarray(home, float))


@pytest.fixture
def link():
    peer = Peer()
    clock = Clock()
    face = GcsFace(targets=[peer.addr], clock=clock)
    peer.face_addr = face.address
    yield face, peer, clock
    face.close()
    peer.close()


def poll_until(face, n=1, timeout_s=1.0):
    cmds, end = [], time.monotonic() + timeout_s
    while len(cmds) < n and time.monotonic() < end:
        got = face.poll()
        if got:
            face.answer([Verdict(True)] * len(got))
        cmds += got
        time.sleep(0.005)
    return cmds


def command_long(peer, command, *params, target=1):
    p = list(params) + [0.0] * (7 - len(params))
    peer.send(peer.mav.command_long_encode(target, 1, command, 0, *p))


def acks(msgs, command):
    return [m.result for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == command]


def test_binds_loopback_only_by_default(link):
    face, _, _ = link
    assert face.address[0] == "127.0.0.1"


def test_streams_at_default_rates_with_px4_heartbeat(link):
    face, peer, clock = link
    for _ in range(300):  # 3 s of fake time, 100 Hz publishing
        face.publish(telemetry(armed=True, mode="MISSION"))
        clock.t += 0.01
    msgs = peer.drain(0.3)
    count = {k: sum(m.get_type() == k for m in msgs) for k in ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED")}
    assert count["HEARTBEAT"] in (3, 4) and 55 <= count["ATTITUDE"] <= 61 and 28 <= count["LOCAL_POSITION_NED"] <= 31
    hb = next(m for m in msgs if m.get_type() == "HEARTBEAT")
    main, sub = PX4_MODES["MISSION"]
    assert (hb.type, hb.autopilot) == (mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == main << 16 | sub << 24 and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert all(m.get_msgbuf()[0] == 0xFD for m in msgs)  # MAVLink 2


def test_telemetry_is_sent_in_ned_frd_and_global_coordinates(link):
    face, peer, _ = link
    s = np.zeros(12)
    s[0:3] = [1.0, 2.0, 3.0]  # 1 m north, 2 m west, 3 m up
    s[3:6] = [0.1, 0.2, 0.5]
    s[6:9] = [0.4, 0.5, 0.6]
    face.publish(telemetry(state=s))
    msgs = {m.get_type(): m for m in peer.drain(0.3)}
    lp = msgs["LOCAL_POSITION_NED"]
    np.testing.assert_allclose([lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz], [1, -2, -3, 0.4, -0.5, -0.6], atol=1e-6)
    att = msgs["ATTITUDE"]
    np.testing.assert_allclose([att.roll, att.pitch, att.yaw], [0.1, -0.2, -0.5], atol=1e-6)
    g = msgs["GLOBAL_POSITION_INT"]
    assert g.relative_alt == 3000 and g.alt == int(PX4_SITL_ORIGIN.alt_m * 1000) + 3000
    back = PX4_SITL_ORIGIN.to_local(g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)
    np.testing.assert_allclose(back, [1.0, 2.0, 3.0], atol=0.02)
    assert g.hdg == round(math.degrees(-0.5) % 360 * 100)


def test_estimator_status_only_with_an_uncertainty(link):
    face, peer, clock = link
    face.publish(telemetry())
    assert not any(m.get_type() == "ESTIMATOR_STATUS" for m in peer.drain(0.2))
    clock.t += 5.0
    std = np.full(12, 0.01)
    std[0:3] = [0.3, 0.4, 0.2]
    face.publish(dataclasses.replace(telemetry(), state_std=std))
    es = next(m for m in peer.drain(0.2) if m.get_type() == "ESTIMATOR_STATUS")
    assert es.pos_horiz_accuracy == pytest.approx(0.5) and es.pos_vert_accuracy == pytest.approx(0.2)
    assert es.flags & mav.ESTIMATOR_POS_HORIZ_ABS


def test_sys_status_health_bits_follow_estimator_and_certificate(link):
    face, peer, clock = link
    prearm = mav.MAV_SYS_STATUS_PREARM_CHECK
    gyro = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    for healthy, cert, want_gyro, want_prearm in [(True, True, True, True), (True, False, True, False),
                                                  (False, True, False, False)]:
        clock.t += 5.0
        face.publish(telemetry(healthy=healthy, cert=cert))
        st = next(m for m in peer.drain(0.2) if m.get_type() == "SYS_STATUS")
        assert st.onboard_control_sensors_present & prearm and st.onboard_control_sensors_enabled & gyro
        assert bool(st.onboard_control_sensors_health & gyro) == want_gyro
        assert bool(st.onboard_control_sensors_health & prearm) == want_prearm


def test_set_message_interval_and_request_message(link):
    face, peer, clock = link
    face.publish(telemetry())
    peer.drain(0.1)
    command_long(peer, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ATTITUDE, -1)
    command_long(peer, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_HEARTBEAT, 100000)
    command_long(peer, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100000)
    command_long(peer, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    command_long(peer, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
    command_long(peer, mav.MAV_CMD_REQUEST_MESSAGE, 9999)
    assert poll_until(face, 99, 0.3) == []  # link-level: nothing for the commander
    msgs = peer.drain(0.2)
    assert acks(msgs, mav.MAV_CMD_SET_MESSAGE_INTERVAL) == [mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_ACCEPTED,
                                                            mav.MAV_RESULT_UNSUPPORTED]
    assert acks(msgs, mav.MAV_CMD_REQUEST_MESSAGE) == [mav.MAV_RESULT_ACCEPTED, mav.MAV_RESULT_ACCEPTED,
                                                       mav.MAV_RESULT_UNSUPPORTED]
    av = next(m for m in msgs if m.get_type() == "AUTOPILOT_VERSION")
    assert av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and av.capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert any(m.get_type() == "HOME_POSITION" for m in msgs)
    for _ in range(100):  # 1 s
        clock.t += 0.01
        face.publish(telemetry())
    msgs = peer.drain(0.2)
    assert not any(m.get_type() == "ATTITUDE" for m in msgs)
    assert 9 <= sum(m.get_type() == "HEARTBEAT" for m in msgs) <= 11


def test_commands_are_decoded_and_acked_with_the_commanders_verdict(link):
    face, peer, _ = link
    face.publish(telemetry(home=(0.0, 0.0, 1.0)))
    command_long(peer, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)
    command_long(peer, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, PX4_SITL_ORIGIN.alt_m + 4.0)
    command_long(peer, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6)
    time.sleep(0.1)
    cmds = face.poll()
    assert cmds == (Arm(force=True), Takeoff(3.0), SetMode("LAND"))  # takeoff: AMSL -> above home (1 m)
    face.answer([Verdict(True), Verdict(False, "takeoff denied: test"), Verdict(True)])
    msgs = peer.drain(0.2)
    assert acks(msgs, mav.MAV_CMD_COMPONENT_ARM_DISARM) == [mav.MAV_RESULT_ACCEPTED]
    assert acks(msgs, mav.MAV_CMD_NAV_TAKEOFF) == [mav.MAV_RESULT_DENIED]
    assert any(m.get_type() == "STATUSTEXT" and m.text == "takeoff denied: test" for m in msgs)
    with pytest.raises(ValueError, match="verdicts"):
        face.answer([Verdict(True)])


def test_unsupported_and_foreign_commands(link):
    face, peer, _ = link
    command_long(peer, mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
    command_long(peer, mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5, 0)  # ACRO: no RC here
    command_long(peer, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=7)  # another vehicle
    assert poll_until(face, 99, 0.3) == []
    msgs = peer.drain(0.2)
    assert acks(msgs, mav.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) == [mav.MAV_RESULT_UNSUPPORTED]
    assert acks(msgs, mav.MAV_CMD_DO_SET_MODE) == [mav.MAV_RESULT_UNSUPPORTED]
    assert acks(msgs, mav.MAV_CMD_COMPONENT_ARM_DISARM) == []
    assert face.counters["not_for_us"] == 1


def test_position_setpoints_become_nwu_setpoints(link):
    face, peer, _ = link
    pos_only = 0b1001_1111_1000  # ignore velocity, acceleration and yaw rate
    peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, pos_only,
                                                            1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.5, 0))
    vel_only = 0b1001_1100_0111
    peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, vel_only,
                                                            0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0))
    cmds = poll_until(face, 2, 0.3)
    assert cmds[0] == Setpoint((1.0, -2.0, 3.0), -0.5)
    vel = cmds[1]  # a velocity setpoint is flown too (it was dropped): 1 m/s north, nothing else given
    assert vel.vel_m_s == (1.0, -0.0, -0.0) and np.all(np.isnan(vel.pos_m)) and len(cmds) == 2


def test_malformed_input_is_counted_and_dropped(link):
    face, peer, _ = link
    peer.send_raw(b"\x00garbage\xff" * 10)
    good = peer.mav.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(peer.mav)
    bad = bytearray(good)
    bad[-1] ^= 0xFF  # CRC
    peer.send_raw(bytes(bad))
    peer.send_raw(good[:7])  # truncated
    peer.send(peer.mav.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    cmds = poll_until(face, 1, 0.5)
    assert cmds == [Arm()]  # the good one after the junk still gets through
    assert face.counters["malformed"] >= 1


def test_parameters_list_read_and_set(link):
    face, peer, _ = link
    peer.send(peer.mav.param_request_list_encode(1, 1))
    time.sleep(0.05)
    face.poll()
    values = {m.param_id: m.param_value for m in peer.drain(0.2) if m.get_type() == "PARAM_VALUE"}
    assert values["MIS_TAKEOFF_ALT"] == pytest.approx(2.5) and len(values) == len(vehicle_table())
    peer.send(peer.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 4.0, mav.MAV_PARAM_TYPE_REAL32))
    peer.send(peer.mav.param_set_encode(1, 1, b"MPC_LAND_SPEED", 9.0, mav.MAV_PARAM_TYPE_REAL32))
    time.sleep(0.05)
    cmds = face.poll()
    assert cmds == (SetParam("MIS_TAKEOFF_ALT", 4.0), SetParam("MPC_LAND_SPEED", 9.0))
    face.answer([Verdict(True), Verdict(False, "parameter MPC_LAND_SPEED = 9.0 outside [0.1, 2.0]")])
    echoed = {m.param_id: m.param_value for m in peer.drain(0.2) if m.get_type() == "PARAM_VALUE"}
    assert echoed == {"MIS_TAKEOFF_ALT": 4.0, "MPC_LAND_SPEED": pytest.approx(0.5)}  # denied: old value back


def test_mission_upload_with_a_lost_item_and_a_rejected_mission(link):
    face, peer, clock = link
    face.publish(telemetry())

    def item(seq, frame=mav.MAV_FRAME_LOCAL_NED, command=mav.MAV_CMD_NAV_WAYPOINT):
        return peer.mav.mission_item_int_encode(1, 1, seq, frame, command, 0, 1, 0, 0, 0, math.nan,
                                                (seq + 1) * 10000, 0, -2.0)

    peer.send(peer.mav.mission_count_encode(1, 1, 2))
    poll_until(face, 99, 0.1)
    reqs = [m.seq for m in peer.drain(0.1) if m.get_type() == "MISSION_REQUEST_INT"]
    assert reqs == [0]
    clock.t += 0.6  # item 0 "lost": the face asks again
    face.poll()
    assert [m.seq for m in peer.drain(0.1) if m.get_type() == "MISSION_REQUEST_INT"] == [0]
    peer.send(item(0))
    peer.send(item(1))
    cmds = poll_until(face, 1, 0.5)
    msgs = peer.drain(0.1)
    assert [m.type for m in msgs if m.get_type() == "MISSION_ACK"] == [mav.MAV_MISSION_ACCEPTED]
    assert len(cmds) == 1
    np.testing.assert_allclose(cmds[0].waypoints_m, [[1.0, 0.0, 2.0], [2.0, 0.0, 2.0]])  # NED -> NWU
    # a frame we do not fly: accepted by the protocol, then refused with a reason
    peer.send(peer.mav.mission_count_encode(1, 1, 1))
    poll_until(face, 99, 0.1)
    peer.send(item(0, frame=mav.MAV_FRAME_BODY_FRD))
    assert poll_until(face, 1, 0.3) == []
    msgs = peer.drain(0.1)
    assert [m.type for m in msgs if m.get_type() == "MISSION_ACK"][-1] == mav.MAV_MISSION_UNSUPPORTED_FRAME
    assert any(m.get_type() == "STATUSTEXT" and "frame" in m.text for m in msgs)
    # the earlier mission is still the one a download returns
    peer.send(peer.mav.mission_request_list_encode(1, 1))
    poll_until(face, 99, 0.1)
    counts = [m.count for m in peer.drain(0.1) if m.get_type() == "MISSION_COUNT"]
    assert counts == [2]
