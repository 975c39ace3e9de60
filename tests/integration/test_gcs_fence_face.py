"""Geofence and rally points through the GCS face over real loopback UDP, pymavlink as the ground
station: an accepted fence goes to the commander (FenceUploaded, paper frame) and comes back on download
item for item; a malformed one is refused with one MISSION_ACK and a STATUSTEXT, the earlier one
staying; MISSION_CLEAR_ALL clears its type (FenceCleared); a mission with a waypoint outside the fence
is refused at its upload; rally points round-trip; an unknown mission type is refused."""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN as ORIGIN
from rossgc_mav.flight.commander import FenceCleared, FenceUploaded, MissionCleared, MissionUploaded
from rossgc_mav.gcs.face import GcsFace

from test_gcs_face import Clock, Peer, poll_until, telemetry
from test_gcs_mission_face import upload

FENCE, RALLY, MISSION = mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY, mav.MAV_MISSION_TYPE_MISSION
INC, CIRCLE_OUT = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
SQUARE = [(-20.0, -20.0), (20.0, -20.0), (20.0, 20.0), (-20.0, 20.0)]  # NWU [m] about the origin


def _item(peer, seq, command, p1, xy, kind, frame=mav.MAV_FRAME_GLOBAL_INT, z=0.0, p2=0.0):
    lat, lon, _ = ORIGIN.to_global(np.array([xy[0], xy[1], 0.0]))
    return peer.mav.mission_item_int_encode(1, 1, seq, frame, command, 0, 1, p1, p2, math.nan, math.nan,
                                            round(lat * 1e7), round(lon * 1e7), z, kind)


def _fence(peer, corners=SQUARE, count=None):
    n = len(corners) if count is None else count
    items = [_item(peer, k, INC, n, c, FENCE, p2=1.0) for k, c in enumerate(corners)]
    return items + [_item(peer, len(items), CIRCLE_OUT, 4.0, (10.0, 0.0), FENCE)]


def _download(face, peer, kind) -> list:
    """MISSION_REQUEST_LIST, then each MISSION_REQUEST_INT: the items served back."""
    peer.send(peer.mav.mission_request_list_encode(1, 1, kind))
    poll_until(face, 99, 0.05)
    count = next(m for m in peer.drain(0.1) if m.get_type() == "MISSION_COUNT")
    assert count.mission_type == kind
    items = []
    for seq in range(count.count):
        peer.send(peer.mav.mission_request_int_encode(1, 1, seq, kind))
        poll_until(face, 99, 0.05)
        items += [m for m in peer.drain(0.1) if m.get_type() == "MISSION_ITEM_INT"]
    return items


def _acks(msgs) -> list:
    return [(m.type, m.mission_type) for m in msgs if m.get_type() == "MISSION_ACK"]


def _said(msgs) -> list[str]:
    """The STATUSTEXTs in ``msgs``, MAVLink 2 chunks (same id) joined."""
    texts: dict = {}
    for m in (m for m in msgs if m.get_type() == "STATUSTEXT"):
        key = m.id or object()
        texts[key] = texts.get(key, "") + m.text
    return list(texts.values())


def _link():
    peer = Peer()
    face = GcsFace(targets=[peer.addr], clock=Clock())
    peer.face_addr = face.address
    face.publish(telemetry())
    peer.drain(0.05)
    return face, peer


def test_a_fence_goes_to_the_commander_comes_back_on_download_and_is_cleared():
    face, peer = _link()
    try:
        sent = _fence(peer)
        cmds, msgs = upload(face, peer, sent, FENCE)
        assert _acks(msgs) == [(mav.MAV_MISSION_ACCEPTED, FENCE)] and len(cmds) == 1
        fence = cmds[0].fence
        assert isinstance(cmds[0], FenceUploaded) and len(fence.polygons) == 1 and len(fence.circles) == 1
        np.testing.assert_allclose(fence.polygons[0].vertices_m, SQUARE, atol=0.01)
        assert fence.breach([11.0, 0.0, 2.0], np.zeros(3)) == "3.00 m inside exclusion circle 0"
        back = _download(face, peer, FENCE)
        assert [(m.seq, m.command, m.param1, m.param2, m.x, m.y, m.mission_type) for m in back] == \
            [(m.seq, m.command, m.param1, m.param2, m.x, m.y, m.mission_type) for m in sent]
        assert _download(face, peer, MISSION) == [] and _download(face, peer, RALLY) == []  # the others: empty
        # a mission with a waypoint outside the fence: refused at its upload, naming the item
        wp = [peer.mav.mission_item_int_encode(1, 1, k, mav.MAV_FRAME_LOCAL_NED, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
                                               0, 1, 0, math.nan, x, 0, -2.0) for k, x in enumerate((50000, 300000))]
        cmds, msgs = upload(face, peer, wp, MISSION)
        assert _acks(msgs) == [(mav.MAV_MISSION_INVALID_PARAM5_X, MISSION)] and cmds == []
        assert _said(msgs) == ["mission item 1: outside geofence: 10.00 m outside inclusion polygon 0"]
        peer.send(peer.mav.mission_clear_all_encode(1, 1, FENCE))
        cmds = poll_until(face, 1, 0.5)
        assert [type(c) for c in cmds] == [FenceCleared] and _acks(peer.drain(0.1)) == [(mav.MAV_MISSION_ACCEPTED, FENCE)]
        assert _download(face, peer, FENCE) == []
        cmds, msgs = upload(face, peer, wp, MISSION)  # no fence now: the same mission is accepted
        assert _acks(msgs) == [(mav.MAV_MISSION_ACCEPTED, MISSION)] and isinstance(cmds[0], MissionUploaded)
    finally:
        face.close()
        peer.close()


def test_malformed_fences_are_refused_with_one_ack_and_the_reason_and_the_earlier_fence_stays():
    face, peer = _link()
    try:
        upload(face, peer, _fence(peer), FENCE)
        bad = {
            "fence item 0: polygon of 2 vertices": (_fence(peer, SQUARE[:2]), mav.MAV_MISSION_INVALID_PARAM1),
            "fence item 0: polygon of 4 vertices has 3": (_fence(peer, SQUARE[:3], count=4),
                                                          mav.MAV_MISSION_INVALID_PARAM1),
            "fence item 0: circle radius -1 m": ([_item(peer, 0, CIRCLE_OUT, -1.0, (0, 0), FENCE)],
                                                 mav.MAV_MISSION_INVALID_PARAM1),
            "fence item 0: command 16 is no fence item": ([_item(peer, 0, mav.MAV_CMD_NAV_WAYPOINT, 0, (0, 0), FENCE)],
                                                          mav.MAV_MISSION_UNSUPPORTED),
        }
        for why, (items, result) in bad.items():
            cmds, msgs = upload(face, peer, items, FENCE)
            assert cmds == [] and _acks(msgs) == [(result, FENCE)], why
            assert _said(msgs) == [why]
        assert len(_download(face, peer, FENCE)) == 5 and face.counters["mission rejected"] == len(bad)
    finally:
        face.close()
        peer.close()


def test_rally_points_round_trip_and_clear_all_clears_every_type():
    face, peer = _link()
    try:
        rally = [_item(peer, k, mav.MAV_CMD_NAV_RALLY_POINT, 0, xy, RALLY, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                       z=15.0) for k, xy in enumerate([(30.0, 5.0), (-12.0, 40.0)])]
        cmds, msgs = upload(face, peer, rally, RALLY)
        assert _acks(msgs) == [(mav.MAV_MISSION_ACCEPTED, RALLY)] and cmds == []  # kept, not flown
        back = _download(face, peer, RALLY)
        assert [(m.x, m.y, m.z, m.frame, m.command) for m in back] == [(m.x, m.y, m.z, m.frame, m.command) for m in rally]
        bad = [_item(peer, 0, mav.MAV_CMD_NAV_RALLY_POINT, 0, (0, 0), RALLY, frame=mav.MAV_FRAME_LOCAL_NED)]
        _, msgs = upload(face, peer, bad, RALLY)
        assert _acks(msgs) == [(mav.MAV_MISSION_UNSUPPORTED_FRAME, RALLY)] and len(_download(face, peer, RALLY)) == 2
        peer.send(peer.mav.mission_count_encode(1, 1, 1, 7))  # no such mission type
        poll_until(face, 99, 0.1)
        msgs = peer.drain(0.1)
        assert _acks(msgs) == [(mav.MAV_MISSION_UNSUPPORTED, 7)]
        assert not any(m.get_type() == "MISSION_REQUEST_INT" for m in msgs)
        upload(face, peer, _fence(peer), FENCE)
        peer.send(peer.mav.mission_clear_all_encode(1, 1, mav.MAV_MISSION_TYPE_ALL))
        cmds = poll_until(face, 2, 0.5)
        assert {type(c) for c in cmds} == {MissionCleared, FenceCleared}
        assert all(_download(face, peer, k) == [] for k in (MISSION, FENCE, RALLY))
    finally:
        face.close()
        peer.close()
