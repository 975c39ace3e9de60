"""The offboard setpoints through the real GcsFace over loopback UDP (pymavlink as the peer, a fake
clock): what reaches the commander, and that every refusal is counted and said as STATUSTEXT, at
most once per holdoff for a stream, never silently."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from rossgc_mav.flight.commander import Setpoint, Verdict
from rossgc_mav.gcs.face import GcsFace
from test_gcs_face import Clock, Peer, poll_until, telemetry

VEL_YAW = 0b1001_1100_0111
POS_VEL_ACC_YAW = 0b1000_0000_0000


@pytest.fixture
def link():
    """The face (fake clock) and a pymavlink peer that is its target (test_gcs_face's pattern)."""
    peer, clock = Peer(), Clock()
    face = GcsFace(targets=[peer.addr], clock=clock)
    peer.face_addr = face.address
    yield face, peer, clock
    face.close()
    peer.close()


def texts(msgs, severity=None):
    """The STATUSTEXTs in ``msgs`` (of ``severity``), MAVLink 2 chunks joined (same id, chunk_seq order)."""
    out, chunks = [], {}
    for m in msgs:
        if m.get_type() != "STATUSTEXT" or (severity is not None and m.severity != severity):
            continue
        if m.id == 0:
            out.append(m.text)
        else:
            if m.id not in chunks:
                out.append(m.id)  # its place in the order
            chunks.setdefault(m.id, []).append((m.chunk_seq, m.text))
    return [t if isinstance(t, str) else "".join(c for _, c in sorted(chunks[t])) for t in out]


def poll_until_raw(face, timeout_s=0.5):
    """The next poll's commands, unanswered (the caller answers them)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = face.poll()
        if got:
            return got
        time.sleep(0.005)
    return ()


def attitude_target(peer):
    peer.send(peer.mav.set_attitude_target_encode(0, 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5))


def test_velocity_setpoints_reach_the_commander_in_nwu(link):
    face, peer, _ = link
    peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, VEL_YAW,
                                                            0, 0, 0, 1.0, 2.0, -0.5, 0, 0, 0, 0.5, 0))
    peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_BODY_NED, 0b0101_1100_0111,
                                                            0, 0, 0, 1.0, 0.0, 0.0, 0, 0, 0, 0, 0.5))
    cmds = poll_until(face, 2, 0.5)
    assert len(cmds) == 2 and all(isinstance(c, Setpoint) for c in cmds)
    assert cmds[0].vel_m_s == (1.0, -2.0, 0.5) and cmds[0].yaw_rad == -0.5
    assert cmds[1].vel_frame == "body" and cmds[1].yaw_rate_rad_s == -0.5
    assert not any(k.startswith("unsupported:setpoint") for k in face.counters), face.counters


def test_attitude_targets_are_refused_counted_and_said_once_per_holdoff(link):
    face, peer, clock = link
    key = "unsupported:SET_ATTITUDE_TARGET (attitude control not flown)"
    for _ in range(50):  # one second of a 50 Hz stream
        attitude_target(peer)
        clock.t += 0.02
        face.poll()
    end = time.monotonic() + 1.0
    while face.counters[key] < 50 and time.monotonic() < end:  # (any still in the socket: same second)
        face.poll()
    msgs = peer.drain(0.3)
    said = texts(msgs, mav.MAV_SEVERITY_WARNING)
    assert len([t for t in said if "SET_ATTITUDE_TARGET refused" in t]) == 1, said
    assert face.counters[key] == 50 and face.counters["refusal_held"] == 49
    clock.t += 5.0  # the holdoff over: the next one is said again
    attitude_target(peer)
    assert poll_until(face, 1, 0.3) == []
    assert len([t for t in texts(peer.drain(0.3)) if "SET_ATTITUDE_TARGET refused" in t]) == 1


def test_refused_setpoints_are_said_with_their_reason(link):
    face, peer, _ = link
    peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b1100_0011_1111,
                                                            0, 0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0))  # acceleration only
    peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_ENU, VEL_YAW,
                                                            0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0))
    peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b1001_1111_1000,
                                                            2e5, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
    assert poll_until(face, 1, 0.3) == []
    said = texts(peer.drain(0.3), mav.MAV_SEVERITY_WARNING)
    assert any("acceleration setpoints are not flown" in t for t in said), said
    assert any("MAV_FRAME_LOCAL_ENU not supported" in t for t in said), said
    assert any("200000 m" in t for t in said), said
    for why in ("acceleration only", f"frame {mav.MAV_FRAME_LOCAL_ENU}", "out of range"):
        assert face.counters[f"unsupported:setpoint ({why})"] == 1, face.counters


def test_ignored_accelerations_are_flown_without_them_and_said(link):
    face, peer, _ = link
    for _ in range(3):
        peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, POS_VEL_ACC_YAW,
                                                                1.0, 0, -2.0, 0.5, 0, 0, 1.0, 1.0, 1.0, 0, 0))
    cmds = poll_until(face, 3, 0.5)
    assert len(cmds) == 3 and cmds[0].pos_m == (1.0, -0.0, 2.0) and cmds[0].vel_m_s == (0.5, -0.0, -0.0)
    notices = texts(peer.drain(0.3), mav.MAV_SEVERITY_NOTICE)
    assert notices == ["setpoint acceleration ignored: flown as position/velocity only"]
    assert face.counters["ignored:setpoint (acceleration)"] == 3


def test_a_setpoint_the_commander_denies_is_said_once_per_holdoff(link):
    face, peer, clock = link
    reason = "setpoint denied: 2000 m from home > GF_MAX_HOR_DIST 1000"
    n = 0
    for _ in range(20):  # a 20 Hz stream, each denied as the commander would
        peer.send(peer.mav.set_position_target_local_ned_encode(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b1001_1111_1000,
                                                                2000.0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0))
        clock.t += 0.05
        got = poll_until_raw(face)
        face.answer([Verdict(False, reason)] * len(got))
        n += len(got)
    assert n == 20
    said = texts(peer.drain(0.3), mav.MAV_SEVERITY_WARNING)
    assert said.count(reason) == 1, said
    assert face.counters["denied:setpoint"] == 20 and face.counters["unanswered"] == 0


def test_global_int_needs_home_for_relative_altitudes_then_flies_through_the_origin(link):
    face, peer, _ = link
    lat = PX4_SITL_ORIGIN.lat_deg + math.degrees(5.0 / 6371008.8)

    def send():
        peer.send(peer.mav.set_position_target_global_int_encode(
            0, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b1001_1111_1000, round(lat * 1e7),
            round(PX4_SITL_ORIGIN.lon_deg * 1e7), 2.0, 0, 0, 0, 0, 0, 0, 0, 0))
    send()
    assert poll_until(face, 1, 0.3) == []
    assert face.counters["unsupported:setpoint (no home)"] == 1
    assert any("home is known" in t for t in texts(peer.drain(0.3)))
    face.publish(telemetry(home=(0.0, 0.0, 0.5)))
    send()
    (sp,) = poll_until(face, 1, 0.5)
    np.testing.assert_allclose(sp.pos_m, [5.0, 0.0, 2.5], atol=0.02)
