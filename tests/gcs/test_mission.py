"""Mission protocol state machine and item -> paper-frame waypoint conversion (no sockets)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.gcs.mission import (
    MAX_ITEMS, Completed, MissionError, MissionItem, MissionUpload, RequestItem, SendAck, plan_from_items,
)

ORIGIN = GeoOrigin(47.0, 8.0, 500.0)


def item(seq, x=0, y=0, z=0.0, frame=mav.MAV_FRAME_LOCAL_NED, command=mav.MAV_CMD_NAV_WAYPOINT, p2=0.0):
    return MissionItem(seq, frame, command, 0, 1, 0.0, p2, 0.0, math.nan, x, y, z)


def test_upload_requests_items_in_order_and_completes():
    up = MissionUpload()
    assert up.start(0.0, 3, 0, "gcs") == [RequestItem(0, 0, "gcs")]
    assert up.item(0.1, item(0), "gcs") == [RequestItem(1, 0, "gcs")]
    assert up.item(0.2, item(0), "gcs") == []  # duplicate of the last one
    assert up.item(0.3, item(2), "gcs") == [RequestItem(1, 0, "gcs")]  # out of order: ask again
    assert up.item(0.4, item(1), "other") == []  # not this transfer's peer
    assert up.item(0.5, item(1), "gcs") == [RequestItem(2, 0, "gcs")]
    acts = up.item(0.6, item(2), "gcs")
    assert acts[0] == SendAck(mav.MAV_MISSION_ACCEPTED, 0, "gcs")
    assert isinstance(acts[1], Completed) and [i.seq for i in acts[1].items] == [0, 1, 2]
    assert not up.active


def test_upload_retries_then_cancels():
    up = MissionUpload(retry_s=0.5, retries=2)
    up.start(0.0, 2, 0, "gcs")
    assert up.tick(0.4) == []
    assert up.tick(0.5) == [RequestItem(0, 0, "gcs")]
    assert up.tick(1.0) == [RequestItem(0, 0, "gcs")]
    assert up.tick(1.5) == [SendAck(mav.MAV_MISSION_OPERATION_CANCELLED, 0, "gcs")]
    assert not up.active and up.tick(5.0) == []


def test_upload_of_nothing_clears_and_too_many_is_refused():
    up = MissionUpload()
    acts = up.start(0.0, 0, 0, "gcs")
    assert acts == [SendAck(mav.MAV_MISSION_ACCEPTED, 0, "gcs"), Completed((), 0, "gcs")]
    assert up.start(0.0, MAX_ITEMS + 1, 0, "gcs") == [SendAck(mav.MAV_MISSION_NO_SPACE, 0, "gcs")]


def test_frames_convert_to_nwu():
    lat = int(round((ORIGIN.lat_deg + math.degrees(10.0 / 6371008.8)) * 1e7))
    lon = int(round((ORIGIN.lon_deg - math.degrees(4.0 / (6371008.8 * math.cos(math.radians(47.0))))) * 1e7))
    items = [
        item(0, 10000, 20000, -3.0),  # local NED: 1 m N, 2 m E, 3 m up
        item(1, 10000, 20000, 3.0, frame=mav.MAV_FRAME_LOCAL_ENU),  # 1 m E, 2 m N, 3 m up
        item(2, lat, lon, 2.0, frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT),  # 10 m N, 4 m W, 2 m above home
        item(3, lat, lon, 505.0, frame=mav.MAV_FRAME_GLOBAL_INT),  # 5 m above the origin
    ]
    plan = plan_from_items(items, ORIGIN, home_m=(0.0, 0.0, 1.0))
    np.testing.assert_allclose(plan.waypoints_m, [[1, -2, 3], [2, -1, 3], [10, 4, 3], [10, 4, 5]], atol=0.01)
    assert plan.item_seq == (0, 1, 2, 3) and not plan.land_at_end and plan.speed_m_s is None


def test_speed_actions_and_landing():
    items = [item(0, 0, 0, -2.0), item(1, command=mav.MAV_CMD_DO_CHANGE_SPEED, p2=3.0),
             item(2, 10000, 0, -2.0, command=mav.MAV_CMD_NAV_LAND)]
    plan = plan_from_items(items, ORIGIN, home_m=(0.0, 0.0, 0.5))
    assert plan.speed_m_s == 3.0 and plan.item_seq == (0, 2) and plan.land_at_end
    np.testing.assert_allclose(plan.waypoints_m[-1], [1.0, 0.0, 0.5])  # lands at home height


@pytest.mark.parametrize("bad, result", [
    (item(0, command=mav.MAV_CMD_IMAGE_START_CAPTURE), mav.MAV_MISSION_UNSUPPORTED),  # no camera to act on
    (item(0, command=mav.MAV_CMD_DO_JUMP), mav.MAV_MISSION_INVALID_PARAM1),  # a jump to itself
    (item(0, command=mav.MAV_CMD_NAV_SPLINE_WAYPOINT), mav.MAV_MISSION_UNSUPPORTED),
    (item(0, frame=mav.MAV_FRAME_BODY_FRD), mav.MAV_MISSION_UNSUPPORTED_FRAME),
    (item(0, z=math.nan), mav.MAV_MISSION_INVALID_PARAM7),
    (item(0, 2_000_000_000, 0, frame=mav.MAV_FRAME_GLOBAL_INT), mav.MAV_MISSION_INVALID_PARAM5_X),
])
def test_unflyable_items_name_the_item_and_result(bad, result):
    with pytest.raises(MissionError, match="mission item 0") as e:
        plan_from_items([bad], ORIGIN, (0.0, 0.0, 0.0))
    assert e.value.result == result


def test_waypoint_after_landing_is_invalid():
    items = [item(0, command=mav.MAV_CMD_NAV_LAND), item(1)]
    with pytest.raises(MissionError, match="after a landing"):
        plan_from_items(items, ORIGIN, (0.0, 0.0, 0.0))


def test_geodetic_round_trip():
    p = np.array([120.0, -75.0, 12.0])
    np.testing.assert_allclose(ORIGIN.to_local(*ORIGIN.to_global(p)), p, atol=1e-6)
