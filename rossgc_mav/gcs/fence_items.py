"""Geofence and rally point items of the mission protocol (MISSION_ITEM_INT of mission_type FENCE /
RALLY), checked and decoded as PX4 reads them; the upload itself is rossgc_mav.gcs.mission's.

Fence items, global frames only (GLOBAL, GLOBAL_INT, GLOBAL_RELATIVE_ALT[_INT]: x, y lat/lon [deg 1e7];
the altitude is not used, PX4's areas are horizontal), converted to the paper frame (world NWU [m]) with
the face's GeoOrigin into a rossgc_mav.flight.geofence.Geofence:

    NAV_FENCE_RETURN_POINT (5000)              kept (served back on download), not flown
    NAV_FENCE_POLYGON_VERTEX_INCLUSION (5001)  one vertex; param1 the polygon's vertex count (>= 3, the
                                               same on each of its consecutive vertices), param2 the
                                               inclusion group (kept; PX4 ignores groups, so does this)
    NAV_FENCE_POLYGON_VERTEX_EXCLUSION (5002)  one vertex; param1 the vertex count
    NAV_FENCE_CIRCLE_INCLUSION (5003)          param1 radius [m] (> 0), param2 the inclusion group
    NAV_FENCE_CIRCLE_EXCLUSION (5004)          param1 radius [m] (> 0)

Rally items: NAV_RALLY_POINT (5100), global frames, lat/lon and a finite altitude; kept and served
back, not flown (RTL goes home). Anything else refuses the upload (MissionError: its
MAV_MISSION_RESULT and the reason), never accepted and then dropped.
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight.geofence import CircleFence, Geofence, PolygonFence
from rossgc_mav.gcs.mission import MissionError, MissionItem

__all__ = ["check_fence_item", "fence_from_items", "check_rally_item"]

_GLOBAL = {mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
           mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_POLYGONS = {mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True, mav.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False}
_CIRCLES = {mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True, mav.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}


def check_fence_item(it: MissionItem) -> None:
    """Raise MissionError when fence item ``it`` alone is malformed: a command that is no fence item, a
    frame not global, lat/lon out of range, a polygon of fewer than 3 vertices, a radius not > 0."""
    c = it.command
    if c not in _POLYGONS and c not in _CIRCLES and c != mav.MAV_CMD_NAV_FENCE_RETURN_POINT:
        raise MissionError(mav.MAV_MISSION_UNSUPPORTED, f"fence item {it.seq}: command {c} is no fence item")
    _latlon(it, "fence")
    if c in _POLYGONS and not (math.isfinite(it.param1) and it.param1 == int(it.param1) and it.param1 >= 3):
        raise MissionError(mav.MAV_MISSION_INVALID_PARAM1, f"fence item {it.seq}: polygon of {it.param1:g} vertices")
    if c in _CIRCLES and not (math.isfinite(it.param1) and it.param1 > 0.0):
        raise MissionError(mav.MAV_MISSION_INVALID_PARAM1, f"fence item {it.seq}: circle radius {it.param1:g} m")


def fence_from_items(items, origin: GeoOrigin) -> Geofence:
    """The geofence's areas from a complete fence upload (each item as :func:`check_fence_item` passes it);
    MissionError when a polygon's vertices do not come as its count says (fewer, or a count changing)."""
    polygons, circles, k = [], [], 0
    while k < len(items):
        it = items[k]
        if it.command in _CIRCLES:
            circles.append(CircleFence(_xy(it, origin), float(it.param1), inclusion=_CIRCLES[it.command]))
        elif it.command in _POLYGONS:
            n = int(it.param1)
            same = [(v.command, v.param1) == (it.command, it.param1) for v in items[k:k + n]]
            got = same.index(False) if False in same else len(same)  # the consecutive vertices of this polygon
            if got < n:
                raise MissionError(mav.MAV_MISSION_INVALID_PARAM1, f"fence item {it.seq}: polygon of {n} vertices has {got}")
            polygons.append(PolygonFence(np.array([_xy(v, origin) for v in items[k:k + n]]),
                                         inclusion=_POLYGONS[it.command]))
            k += n
            continue
        k += 1
    return Geofence(tuple(polygons), tuple(circles))


def check_rally_item(it: MissionItem) -> None:
    """Raise MissionError when rally item ``it`` is malformed: no NAV_RALLY_POINT, a frame not global,
    lat/lon out of range, an altitude not finite."""
    if it.command != mav.MAV_CMD_NAV_RALLY_POINT:
        raise MissionError(mav.MAV_MISSION_UNSUPPORTED, f"rally item {it.seq}: command {it.command} is no rally point")
    _latlon(it, "rally")
    if not math.isfinite(it.z):
        raise MissionError(mav.MAV_MISSION_INVALID_PARAM7, f"rally item {it.seq}: altitude not finite")


def _latlon(it: MissionItem, what: str) -> None:
    if it.frame not in _GLOBAL:
        raise MissionError(mav.MAV_MISSION_UNSUPPORTED_FRAME, f"{what} item {it.seq}: frame {it.frame} not supported")
    if not -90.0 <= it.x * 1e-7 <= 90.0:
        raise MissionError(mav.MAV_MISSION_INVALID_PARAM5_X, f"{what} item {it.seq}: latitude out of range")
    if not -180.0 <= it.y * 1e-7 <= 180.0:
        raise MissionError(mav.MAV_MISSION_INVALID_PARAM6_Y, f"{what} item {it.seq}: longitude out of range")


def _xy(it: MissionItem, origin: GeoOrigin) -> np.ndarray:
    """(2,) NWU [m] of the item's lat/lon."""
    return np.asarray(origin.to_local(it.x * 1e-7, it.y * 1e-7, origin.alt_m), float)[0:2]
