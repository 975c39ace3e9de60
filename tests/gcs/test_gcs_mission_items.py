"""Mission items as MAVLink sends them -> the commander's mission item commands, and the refusals
(one MISSION_ACK with the reason, at the item or for the whole mission; never accepted, then dropped)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight import commander as cmd
from rossgc_mav.gcs.mission import (
    DEFAULT_ACCEPTANCE_M, MissionError, MissionItem, MissionUpload, Refused, RequestItem, SendAck, check_item,
    plan_from_items,
)

ORIGIN = GeoOrigin(47.0, 8.0, 500.0)
NAN = math.nan
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MISSION_FRAME = mav.MAV_FRAME_MISSION


def latlon(north_m: float, east_m: float) -> tuple[int, int]:
    lat = ORIGIN.lat_deg + math.degrees(north_m / 6371008.8)
    lon = ORIGIN.lon_deg + math.degrees(east_m / (6371008.8 * math.cos(math.radians(ORIGIN.lat_deg))))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def item(seq, command, p1=NAN, p2=NAN, p3=NAN, p4=NAN, x=0, y=0, z=0.0, frame=REL):
    return MissionItem(seq, frame, command, 0, 1, p1, p2, p3, p4, x, y, z)


def wp(seq, north_m, east_m, alt_m, hold=0.0, radius=1.0, yaw_deg=NAN):
    return item(seq, mav.MAV_CMD_NAV_WAYPOINT, hold, radius, 0.0, yaw_deg, *latlon(north_m, east_m), alt_m)


def speed(seq, m_s, kind=1.0):
    return item(seq, mav.MAV_CMD_DO_CHANGE_SPEED, kind, m_s, -1.0, 0.0, frame=MISSION_FRAME, z=NAN)


def test_a_mavsdk_mission_with_return_after_it_becomes_the_commanders_items():
    # MAVSDK 4.1's items for 2 waypoints at 2 m/s (the first a stop: hold 0.5 s) and
    # set_return_to_launch_after_mission(True)
    items = [wp(0, 10.0, 0.0, 3.0, hold=0.5), speed(1, 2.0), wp(2, 10.0, 5.0, 4.0, radius=3.0, yaw_deg=90.0),
             speed(3, 2.0), item(4, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=MISSION_FRAME)]
    plan = plan_from_items(items, ORIGIN, home_m=(0.0, 0.0, 1.0))
    w0, s1, w2, s3, r4 = plan.items
    assert isinstance(w0, cmd.MissionWaypoint) and w0.hold_s == 0.5 and w0.above_home and w0.acceptance_m == 1.0
    np.testing.assert_allclose(w0.pos_m, (10.0, 0.0, 3.0), atol=0.01)  # relative altitude kept relative
    assert s1 == cmd.MissionSpeed(1, 2.0) and s3 == cmd.MissionSpeed(3, 2.0) and r4 == cmd.MissionReturn(4)
    assert w2.hold_s is None and w2.acceptance_m == 3.0  # fly through
    assert w2.yaw_rad == pytest.approx(-math.pi / 2)  # heading 90 deg (east) = -pi/2 about +z (NWU)
    np.testing.assert_allclose(w2.pos_m, (10.0, -5.0, 4.0), atol=0.01)
    np.testing.assert_allclose(plan.waypoints_m, [(10.0, 0.0, 4.0), (10.0, -5.0, 5.0)], atol=0.01)
    assert plan.item_seq == (0, 2) and plan.speed_m_s == 2.0 and plan.land_at_end
    assert plan.initial_speed_m_s() is None  # the items say where the speed changes


def test_every_flown_command_converts():
    lat, lon = latlon(5.0, -2.0)
    items = [item(0, mav.MAV_CMD_NAV_TAKEOFF, z=2.5),  # lat = lon = 0: where the vehicle is
             item(1, mav.MAV_CMD_NAV_LOITER_TIME, 7.0, x=lat, y=lon, z=3.0),
             item(2, mav.MAV_CMD_NAV_DELAY, 4.0, -1.0, -1.0, -1.0, frame=MISSION_FRAME),
             item(3, mav.MAV_CMD_DO_SET_HOME, 1.0, frame=MISSION_FRAME),
             item(4, mav.MAV_CMD_DO_SET_HOME, 0.0, x=lat, y=lon, z=510.0, frame=mav.MAV_FRAME_GLOBAL_INT),
             item(5, mav.MAV_CMD_DO_JUMP, 1.0, 2.0, frame=MISSION_FRAME),
             speed(6, -2.0), speed(7, -1.0, kind=0.0),
             item(8, mav.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, NAN, 10000, -20000, -3.0, frame=mav.MAV_FRAME_LOCAL_NED),
             item(9, mav.MAV_CMD_NAV_LOITER_UNLIM, NAN, NAN, NAN, 180.0, x=lat, y=lon, z=3.0),
             item(10, mav.MAV_CMD_NAV_LAND, x=0, y=0, z=0.0)]
    got = plan_from_items(items, ORIGIN, home_m=(0.0, 0.0, 0.0)).items
    assert isinstance(got[0], cmd.MissionTakeoff) and np.all(np.isnan(got[0].pos_m[0:2])) and got[0].pos_m[2] == 2.5
    assert isinstance(got[1], cmd.MissionLoiter) and got[1].time_s == 7.0
    np.testing.assert_allclose(got[1].pos_m, (5.0, 2.0, 3.0), atol=0.01)
    assert got[2] == cmd.MissionDelay(2, 4.0) and got[3] == cmd.MissionSetHome(3, None)
    np.testing.assert_allclose(got[4].pos_m, (5.0, 2.0, 10.0), atol=0.01)  # AMSL 510 m: 10 m above the origin
    assert got[5] == cmd.MissionJump(5, 1, 2)
    assert got[6] == cmd.MissionSpeed(6, None) and math.isnan(got[7].speed_m_s)  # default again; no change
    assert got[8].pos_m == pytest.approx((1.0, 2.0, 3.0)) and not got[8].above_home  # local NED -> NWU
    assert got[8].acceptance_m == DEFAULT_ACCEPTANCE_M  # radius 0: the default
    assert isinstance(got[9], cmd.MissionLoiter) and got[9].time_s == math.inf and got[9].yaw_rad == pytest.approx(-math.pi)
    assert isinstance(got[10], cmd.MissionLand) and np.all(np.isnan(got[10].pos_m[0:2]))


@pytest.mark.parametrize("bad, result, why", [
    (item(0, mav.MAV_CMD_IMAGE_START_CAPTURE, 0, 0, 1, 0, frame=MISSION_FRAME), mav.MAV_MISSION_UNSUPPORTED, "command 2000"),
    (item(0, mav.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, frame=MISSION_FRAME), mav.MAV_MISSION_UNSUPPORTED, "command 1000"),
    (item(0, mav.MAV_CMD_NAV_SPLINE_WAYPOINT, z=3.0), mav.MAV_MISSION_UNSUPPORTED, "command 82"),
    (item(0, mav.MAV_CMD_DO_LAND_START, frame=MISSION_FRAME), mav.MAV_MISSION_UNSUPPORTED, "command 189"),
    (item(0, mav.MAV_CMD_NAV_DELAY, -1.0, 12.0, 0.0, 0.0, frame=MISSION_FRAME), mav.MAV_MISSION_UNSUPPORTED, "time of day"),
    (speed(0, 2.0, kind=2.0), mav.MAV_MISSION_UNSUPPORTED, "DO_CHANGE_SPEED type 2"),
    (speed(0, 0.0), mav.MAV_MISSION_INVALID_PARAM2, "speed 0"),
    (wp(0, 1.0, 0.0, 2.0, hold=-1.0), mav.MAV_MISSION_INVALID_PARAM1, "hold time"),
    (item(0, mav.MAV_CMD_NAV_LOITER_TIME, NAN, x=1, y=1, z=2.0), mav.MAV_MISSION_INVALID_PARAM1, "loiter time"),
    (item(0, mav.MAV_CMD_DO_JUMP, 1.5, 1.0, frame=MISSION_FRAME), mav.MAV_MISSION_INVALID_PARAM1, "target"),
    (item(0, mav.MAV_CMD_DO_JUMP, 1.0, -1.0, frame=MISSION_FRAME), mav.MAV_MISSION_INVALID_PARAM2, "repeat count"),
    (wp(0, 1.0, 0.0, NAN), mav.MAV_MISSION_INVALID_PARAM7, "altitude"),
    (item(0, mav.MAV_CMD_NAV_WAYPOINT, z=2.0, frame=mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT),
     mav.MAV_MISSION_UNSUPPORTED_FRAME, "frame"),
])
def test_an_item_that_cannot_be_flown_is_refused_with_its_result(bad, result, why):
    with pytest.raises(MissionError, match="mission item 0") as e:
        check_item(bad)
    assert e.value.result == result and why in str(e.value)


@pytest.mark.parametrize("items, result, why", [
    ([wp(0, 1, 0, 2), item(1, mav.MAV_CMD_DO_JUMP, 7.0, 1.0, frame=MISSION_FRAME)], mav.MAV_MISSION_INVALID_PARAM1,
     "item 1: DO_JUMP target 7"),
    ([wp(0, 1, 0, 2), item(1, mav.MAV_CMD_DO_JUMP, 1.0, 1.0, frame=MISSION_FRAME)], mav.MAV_MISSION_INVALID_PARAM1,
     "item 1: DO_JUMP target 1"),
    ([wp(0, 1, 0, 2), item(1, mav.MAV_CMD_DO_JUMP, 0.0, 20000.0, frame=MISSION_FRAME)], mav.MAV_MISSION_INVALID_PARAM2,
     "item 1: DO_JUMP loops"),
    ([item(0, mav.MAV_CMD_NAV_LAND), wp(1, 1, 0, 2)], mav.MAV_MISSION_INVALID_SEQUENCE, "item 1: item after a landing"),
    ([item(0, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=MISSION_FRAME), speed(1, 2.0)], mav.MAV_MISSION_INVALID_SEQUENCE,
     "item after a return"),
])
def test_a_mission_that_cannot_be_flown_is_refused_naming_the_item(items, result, why):
    with pytest.raises(MissionError, match=why) as e:
        plan_from_items(items, ORIGIN, (0.0, 0.0, 0.0))
    assert e.value.result == result


def _upload():
    return MissionUpload(check_item=check_item, check_mission=lambda its: plan_from_items(its, ORIGIN, np.zeros(3)))


def test_an_upload_is_refused_at_the_unsupported_item_with_one_ack_and_no_acceptance():
    up = _upload()
    assert up.start(0.0, 3, 0, "gcs") == [RequestItem(0, 0, "gcs")]
    assert up.item(0.1, wp(0, 1, 0, 2), "gcs") == [RequestItem(1, 0, "gcs")]
    acts = up.item(0.2, item(1, mav.MAV_CMD_IMAGE_START_CAPTURE, 0, 0, 1, 0, frame=MISSION_FRAME), "gcs")
    assert acts[0] == SendAck(mav.MAV_MISSION_UNSUPPORTED, 0, "gcs") and isinstance(acts[1], Refused)
    assert "mission item 1: command 2000 not supported" in acts[1].reason and len(acts) == 2
    assert not up.active and up.item(0.3, wp(2, 1, 0, 2), "gcs") == [] and up.tick(5.0) == []


def test_an_upload_is_refused_after_its_last_item_when_the_mission_cannot_be_flown():
    up = _upload()
    up.start(0.0, 2, 0, "gcs")
    up.item(0.1, item(0, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=MISSION_FRAME), "gcs")
    acts = up.item(0.2, wp(1, 1, 0, 2), "gcs")
    assert [type(a) for a in acts] == [SendAck, Refused] and acts[0].result == mav.MAV_MISSION_INVALID_SEQUENCE
    assert not up.active


def test_fences_and_rally_points_are_not_checked_as_missions():
    up = _upload()
    up.start(0.0, 1, mav.MAV_MISSION_TYPE_FENCE, "gcs")
    fence = MissionItem(0, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1, 50.0, NAN, NAN, NAN,
                        470000000, 80000000, 0.0, mav.MAV_MISSION_TYPE_FENCE)
    acts = up.item(0.1, fence, "gcs")
    assert acts[0] == SendAck(mav.MAV_MISSION_ACCEPTED, mav.MAV_MISSION_TYPE_FENCE, "gcs")


def test_a_float_mission_item_without_a_position_converts():
    m = mav.MAVLink_mission_item_message(1, 1, 0, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_CMD_NAV_LAND, 0, 1,
                                         NAN, NAN, NAN, NAN, NAN, NAN, 0.0)
    it = MissionItem.from_message(m)
    assert (it.x, it.y) == (0, 0)
    check_item(it)
