"""The mission service of the GCS face over real loopback UDP, pymavlink as the ground station: a
refused upload gets one MISSION_ACK with the reason (never ACCEPTED first), and progress goes out as
PX4 sends it (MISSION_ITEM_REACHED for every item reached, the last repeated; MISSION_CURRENT with
the mission state at once when it changes)."""
from __future__ import annotations

import dataclasses
import math

from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import MissionUploaded
from rossgc_mav.gcs.face import GcsFace

from test_gcs_face import Clock, Peer, poll_until, telemetry


def _items(peer, commands):
    """MISSION_ITEM_INTs for (command, param1, param2, x, y, z) tuples, local NED frame."""
    return [peer.mav.mission_item_int_encode(1, 1, k, mav.MAV_FRAME_LOCAL_NED, c, 0, 1, p1, p2, 0.0, math.nan,
                                             x, y, z) for k, (c, p1, p2, x, y, z) in enumerate(commands)]


def upload(face, peer, items, kind=mav.MAV_MISSION_TYPE_MISSION) -> tuple[list, list]:
    """Upload ``items`` of mission type ``kind`` answering each request; (the face's commands, what it
    sent back)."""
    peer.send(peer.mav.mission_count_encode(1, 1, len(items), kind))
    cmds, msgs = [], []
    for _ in range(len(items) + 1):
        cmds += poll_until(face, 99, 0.05)
        got = peer.drain(0.05)
        msgs += got
        for m in got:
            if m.get_type() == "MISSION_REQUEST_INT":
                peer.send(items[m.seq])
    cmds += poll_until(face, 99, 0.05)
    return cmds, msgs + peer.drain(0.1)


def _link():
    peer, clock = Peer(), Clock()
    face = GcsFace(targets=[peer.addr], clock=clock)
    peer.face_addr = face.address
    return face, peer, clock


def test_an_unsupported_item_is_refused_with_one_ack_and_the_earlier_mission_stays():
    face, peer, _ = _link()
    try:
        face.publish(telemetry())
        wp = mav.MAV_CMD_NAV_WAYPOINT
        cmds, msgs = upload(face, peer, _items(peer, [(wp, 0, 1, 10000, 0, -2.0), (wp, 0, 1, 20000, 0, -2.0)]))
        assert [m.type for m in msgs if m.get_type() == "MISSION_ACK"] == [mav.MAV_MISSION_ACCEPTED]
        assert len(cmds) == 1 and isinstance(cmds[0], MissionUploaded) and len(cmds[0].items) == 2
        # a camera trigger in the middle: refused at it, the rest never requested
        bad = [(wp, 0, 1, 10000, 0, -2.0), (mav.MAV_CMD_IMAGE_START_CAPTURE, 0, 0, 0, 0, 0.0), (wp, 0, 1, 0, 0, -2.0)]
        cmds, msgs = upload(face, peer, _items(peer, bad))
        assert [m.type for m in msgs if m.get_type() == "MISSION_ACK"] == [mav.MAV_MISSION_UNSUPPORTED]
        assert [m.seq for m in msgs if m.get_type() == "MISSION_REQUEST_INT"] == [0, 1] and cmds == []
        assert any(m.get_type() == "STATUSTEXT" and "command 2000 not supported" in m.text for m in msgs)
        # a mission whose items are fine alone, but not together: refused after its last item
        rtl = mav.MAV_CMD_NAV_RETURN_TO_LAUNCH
        cmds, msgs = upload(face, peer, _items(peer, [(rtl, 0, 0, 0, 0, 0.0), (wp, 0, 1, 0, 0, -2.0)]))
        assert [m.type for m in msgs if m.get_type() == "MISSION_ACK"] == [mav.MAV_MISSION_INVALID_SEQUENCE] and cmds == []
        peer.send(peer.mav.mission_request_list_encode(1, 1))
        poll_until(face, 99, 0.1)
        assert [m.count for m in peer.drain(0.1) if m.get_type() == "MISSION_COUNT"] == [2]
        assert face.counters["mission rejected"] == 2
    finally:
        face.close()
        peer.close()


def test_every_item_reached_is_reported_and_the_state_at_once():
    face, peer, clock = _link()
    try:
        face.publish(telemetry())
        wp = mav.MAV_CMD_NAV_WAYPOINT
        upload(face, peer, _items(peer, [(wp, 0, 1, 10000, 0, -2.0), (mav.MAV_CMD_DO_CHANGE_SPEED, 1, 2, 0, 0, 0.0),
                                          (wp, 0, 1, 20000, 0, -2.0)]))
        peer.drain(0.1)
        base = dataclasses.replace(telemetry(t=10.0, armed=True, mode="MISSION"), mission_state="ACTIVE",
                                   mission_current=0)
        face.publish(base)
        msgs = peer.drain(0.1)
        cur = [(m.seq, m.total, m.mission_state) for m in msgs if m.get_type() == "MISSION_CURRENT"]
        assert cur[-1] == (0, 3, mav.MISSION_STATE_ACTIVE)
        clock.t += 0.01
        face.publish(dataclasses.replace(base, time_s=10.01, mission_current=2, mission_reached=1,
                                         mission_reached_now=(0, 1)))
        msgs = peer.drain(0.1)
        assert [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"] == [0, 1]
        assert [(m.seq, m.mission_state) for m in msgs if m.get_type() == "MISSION_CURRENT"] == [(2, mav.MISSION_STATE_ACTIVE)]
        done = dataclasses.replace(base, mode="HOLD", mission_current=2, mission_reached=2, mission_state="COMPLETE")
        clock.t += 0.01
        face.publish(dataclasses.replace(done, time_s=10.02, mission_reached_now=(2,)))
        msgs = peer.drain(0.1)
        assert [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"] == [2]
        assert [(m.seq, m.mission_state) for m in msgs if m.get_type() == "MISSION_CURRENT"] == [(2, mav.MISSION_STATE_COMPLETE)]
        repeats = []
        for k in range(1, 1500):  # 15 s of telemetry at 100 Hz: the last reached again each second, 10 times
            clock.t += 0.01
            face.publish(dataclasses.replace(done, time_s=10.02 + 0.01 * k))
            if k % 100 == 0:
                repeats += [m.seq for m in peer.drain(0.02) if m.get_type() == "MISSION_ITEM_REACHED"]
        repeats += [m.seq for m in peer.drain(0.1) if m.get_type() == "MISSION_ITEM_REACHED"]
        assert repeats == [2] * 10
    finally:
        face.close()
        peer.close()
