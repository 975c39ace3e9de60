"""Fence and rally items (rossgc_mav/gcs/fence_items.py): decoded into the paper frame with the origin,
malformed ones refused with the MAV_MISSION_RESULT and a reason naming the item, and the upload state
machine running each type's own checks."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN as ORIGIN
from rossgc_mav.gcs.fence_items import check_fence_item, check_rally_item, fence_from_items
from rossgc_mav.gcs.mission import MissionError, MissionItem, MissionUpload, Refused, SendAck

NAN = math.nan
FENCE, RALLY = mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY
INC, EXC = mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
CIRCLE_IN, CIRCLE_OUT = mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION


def at(seq, command, p1, xy_nwu_m, frame=mav.MAV_FRAME_GLOBAL_INT, kind=FENCE, z=0.0):
    """A fence / rally item at xy_nwu_m (2,) of the origin [m]."""
    lat, lon, _ = ORIGIN.to_global(np.array([xy_nwu_m[0], xy_nwu_m[1], 0.0]))
    return MissionItem(seq, frame, command, 0, 1, p1, 0.0, NAN, NAN, round(lat * 1e7), round(lon * 1e7), z, kind)


def polygon(start, command, corners):
    return [at(start + k, command, len(corners), c) for k, c in enumerate(corners)]


SQUARE = [(-20, -20), (20, -20), (20, 20), (-20, 20)]


def test_polygons_and_circles_decode_into_the_paper_frame():
    items = polygon(0, INC, SQUARE) + [at(4, CIRCLE_OUT, 5.0, (10.0, -8.0)),
                                       at(5, mav.MAV_CMD_NAV_FENCE_RETURN_POINT, 0.0, (0.0, 0.0))] \
        + polygon(6, EXC, [(0, 0), (3, 0), (0, 3)])
    fence = fence_from_items(items, ORIGIN)
    assert len(fence.polygons) == 2 and len(fence.circles) == 1  # the return point is no area
    np.testing.assert_allclose(fence.polygons[0].vertices_m, SQUARE, atol=0.01)  # 1e-7 deg: about 1 cm
    assert fence.polygons[0].inclusion and not fence.polygons[1].inclusion
    c = fence.circles[0]
    np.testing.assert_allclose(c.centre_m, [10.0, -8.0], atol=0.01)
    assert c.radius_m == 5.0 and not c.inclusion
    assert fence.breach([10.0, -6.0, 2.0], np.zeros(3)) == "3.00 m inside exclusion circle 0"
    for it in items:
        check_fence_item(it)


@pytest.mark.parametrize("bad, result, why", [
    (at(3, INC, 2, (0, 0)), mav.MAV_MISSION_INVALID_PARAM1, "fence item 3: polygon of 2 vertices"),
    (at(3, EXC, 3.5, (0, 0)), mav.MAV_MISSION_INVALID_PARAM1, "fence item 3: polygon of 3.5 vertices"),
    (at(3, CIRCLE_IN, 0.0, (0, 0)), mav.MAV_MISSION_INVALID_PARAM1, "fence item 3: circle radius 0 m"),
    (at(3, CIRCLE_OUT, NAN, (0, 0)), mav.MAV_MISSION_INVALID_PARAM1, "fence item 3: circle radius nan m"),
    (at(3, mav.MAV_CMD_NAV_WAYPOINT, 0, (0, 0)), mav.MAV_MISSION_UNSUPPORTED, "command 16 is no fence item"),
    (at(3, CIRCLE_IN, 5.0, (0, 0), frame=mav.MAV_FRAME_LOCAL_NED), mav.MAV_MISSION_UNSUPPORTED_FRAME, "frame 1"),
    (MissionItem(3, mav.MAV_FRAME_GLOBAL_INT, CIRCLE_IN, 0, 1, 5.0, 0, 0, 0, 910000000, 0, 0.0, FENCE),
     mav.MAV_MISSION_INVALID_PARAM5_X, "latitude out of range"),
])
def test_a_malformed_fence_item_is_refused_naming_it(bad, result, why):
    with pytest.raises(MissionError, match=why) as e:
        check_fence_item(bad)
    assert e.value.result == result


def test_a_polygon_whose_vertices_do_not_match_its_count_is_refused():
    short = polygon(0, INC, SQUARE)[:3] + [at(3, CIRCLE_IN, 5.0, (0, 0))]  # 4 announced, 3 given
    with pytest.raises(MissionError, match="fence item 0: polygon of 4 vertices has 3") as e:
        fence_from_items(short, ORIGIN)
    assert e.value.result == mav.MAV_MISSION_INVALID_PARAM1
    truncated = polygon(0, INC, SQUARE)[:3]
    with pytest.raises(MissionError, match="polygon of 4 vertices has 3"):
        fence_from_items(truncated, ORIGIN)
    two = polygon(0, INC, SQUARE[:3]) + polygon(3, INC, SQUARE)  # back to back: each its own count
    assert len(fence_from_items(two, ORIGIN).polygons) == 2


def test_rally_points_need_a_position():
    check_rally_item(at(0, mav.MAV_CMD_NAV_RALLY_POINT, 0, (30, 5), frame=mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                        kind=RALLY, z=15.0))
    with pytest.raises(MissionError, match="rally item 0: altitude not finite"):
        check_rally_item(at(0, mav.MAV_CMD_NAV_RALLY_POINT, 0, (30, 5), kind=RALLY, z=NAN))
    with pytest.raises(MissionError, match="command 5000 is no rally point") as e:
        check_rally_item(at(0, mav.MAV_CMD_NAV_FENCE_RETURN_POINT, 0, (30, 5), kind=RALLY))
    assert e.value.result == mav.MAV_MISSION_UNSUPPORTED


def _mission_check(it):
    raise AssertionError(f"a mission check on {it}")


def test_the_upload_runs_the_checks_of_its_type_only():
    up = MissionUpload(check_item=_mission_check,
                       checks={FENCE: (check_fence_item, lambda its: fence_from_items(its, ORIGIN))})
    items = polygon(0, INC, SQUARE)
    up.start(0.0, 4, FENCE, "gcs")
    for it in items[:3]:
        up.item(0.1, it, "gcs")
    assert up.item(0.2, items[3], "gcs")[0] == SendAck(mav.MAV_MISSION_ACCEPTED, FENCE, "gcs")
    up.start(1.0, 4, FENCE, "gcs")  # a polygon cut short by a circle: refused after its last item
    for it in items[:3]:
        up.item(1.1, it, "gcs")
    acts = up.item(1.2, at(3, CIRCLE_IN, 5.0, (0, 0)), "gcs")
    assert acts[0] == SendAck(mav.MAV_MISSION_INVALID_PARAM1, FENCE, "gcs") and isinstance(acts[1], Refused)
    up.start(2.0, 1, RALLY, "gcs")  # no checks for this type here: accepted as it comes
    assert up.item(2.1, at(0, 1234, 0, (0, 0), kind=RALLY), "gcs")[0].result == mav.MAV_MISSION_ACCEPTED
