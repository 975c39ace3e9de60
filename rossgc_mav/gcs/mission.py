"""MAVLink mission protocol, vehicle side, without sockets.

Upload (GCS -> vehicle): MISSION_COUNT -> we request each item with MISSION_REQUEST_INT ->
MISSION_ITEM_INT (or the older float MISSION_ITEM) -> after the last one, MISSION_ACK.
:class:`MissionUpload` is the state machine: the GCS face feeds it messages and the time, and
sends the requests/acks it returns; a lost item is re-requested every ``retry_s``, and after
``retries`` tries the transfer is dropped (as PX4 does).

:func:`plan_from_items` turns the received items into the commander's
:class:`~rossgc_mav.flight.commander.MissionUploaded`: waypoints in the paper frame (world NWU [m]) from
global (lat/lon, AMSL or relative altitude) or local (NED / ENU) frames.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import MissionUploaded
from rossgc_mav.core.frames import FLIP
from rossgc_mav.core.geodetic import GeoOrigin

__all__ = ["MissionItem", "MissionError", "RequestItem", "SendAck", "Completed", "MissionUpload",
           "plan_from_items", "MAX_ITEMS"]

MAX_ITEMS = 500

# frames whose x/y are lat/lon [deg * 1e7] in MISSION_ITEM_INT
_GLOBAL_AMSL = {mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT}
_GLOBAL_REL = {mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_LOCAL = {mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_ENU}
# navigation commands flown as a position to pass through
_NAV_POINTS = {mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LOITER_TIME,
               mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LAND}
# commands that change what the mission means and are not implemented -> reject the upload
_REJECT = {mav.MAV_CMD_DO_JUMP, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_DO_LAND_START}


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT as received. x, y: lat/lon [deg 1e7] in global frames, local
    position [m 1e4] in local frames; z: altitude or local z [m]."""
    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = mav.MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_message(cls, m) -> "MissionItem":
        """From a MISSION_ITEM_INT or a float MISSION_ITEM message (scaled to the INT form)."""
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            scale = 1e4 if m.frame in _LOCAL else 1e7
            x, y = int(round(m.x * scale)), int(round(m.y * scale))
        return cls(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                   m.param3, m.param4, int(x), int(y), float(m.z),
                   getattr(m, "mission_type", mav.MAV_MISSION_TYPE_MISSION))


class MissionError(ValueError):
    """An uploaded mission cannot be flown; ``result`` is the MAV_MISSION_RESULT to send."""

    def __init__(self, result: int, message: str):
        super().__init__(message)
        self.result = result


@dataclass(frozen=True)
class RequestItem:
    seq: int
    mission_type: int
    peer: object


@dataclass(frozen=True)
class SendAck:
    result: int  # MAV_MISSION_RESULT
    mission_type: int
    peer: object


@dataclass(frozen=True)
class Completed:
    items: tuple[MissionItem, ...]
    mission_type: int
    peer: object


class MissionUpload:
    """One upload at a time; a new MISSION_COUNT restarts it. ``peer`` is opaque (who to answer)."""

    def __init__(self, retry_s: float = 0.5, retries: int = 5):
        self.retry_s, self.retries = retry_s, retries
        self._count = 0
        self._items: list[MissionItem] = []
        self._type = mav.MAV_MISSION_TYPE_MISSION
        self._peer = None
        self._sent_t = 0.0
        self._tries = 0

    @property
    def active(self) -> bool:
        return self._peer is not None

    def start(self, t_s: float, count: int, mission_type: int, peer) -> list:
        if count > MAX_ITEMS:
            self._peer = None
            return [SendAck(mav.MAV_MISSION_NO_SPACE, mission_type, peer)]
        if count <= 0:
            self._peer = None
            return [SendAck(mav.MAV_MISSION_ACCEPTED, mission_type, peer), Completed((), mission_type, peer)]
        self._count, self._items, self._type, self._peer = count, [], mission_type, peer
        return self._request(t_s)

    def item(self, t_s: float, item: MissionItem, peer) -> list:
        if not self.active or peer != self._peer or item.mission_type != self._type:
            return []  # not part of this transfer (PX4 ignores these too)
        if item.seq == len(self._items) - 1:
            return []  # duplicate of the last one (our next request crossed it)
        if item.seq != len(self._items):
            return self._request(t_s)  # out of order: ask again for the one we need
        self._items.append(item)
        if len(self._items) < self._count:
            return self._request(t_s)
        self._peer = None
        return [SendAck(mav.MAV_MISSION_ACCEPTED, self._type, peer),
                Completed(tuple(self._items), self._type, peer)]

    def tick(self, t_s: float) -> list:
        """Re-request a lost item; drop the transfer after too many tries."""
        if not self.active or t_s - self._sent_t < self.retry_s:
            return []
        if self._tries >= self.retries:
            peer, self._peer = self._peer, None
            return [SendAck(mav.MAV_MISSION_OPERATION_CANCELLED, self._type, peer)]
        return self._request(t_s, retry=True)

    def _request(self, t_s: float, retry: bool = False) -> list:
        self._tries = self._tries + 1 if retry else 0
        self._sent_t = t_s
        return [RequestItem(len(self._items), self._type, self._peer)]


def plan_from_items(items, origin: GeoOrigin, home_m) -> MissionUploaded:
    """Commander mission from received items. ``home_m`` (3,) NWU: where relative altitudes
    start. Raises MissionError (with the MAV_MISSION_RESULT) for what cannot be flown."""
    home = np.asarray(home_m, float)
    points, seqs, speed, land = [], [], None, False
    for it in items:
        if it.command in _REJECT:
            raise MissionError(mav.MAV_MISSION_UNSUPPORTED, f"mission item {it.seq}: command {it.command} not supported")
        if it.command == mav.MAV_CMD_DO_CHANGE_SPEED:
            if np.isfinite(it.param2) and it.param2 > 0:
                speed = float(it.param2)
            continue
        if it.command not in _NAV_POINTS:
            if it.command < mav.MAV_CMD_DO_SET_MODE:  # an unknown NAV_* command would change the path
                raise MissionError(mav.MAV_MISSION_UNSUPPORTED, f"mission item {it.seq}: command {it.command} not supported")
            continue  # DO_*/camera/gimbal actions: nothing to fly
        if land:
            raise MissionError(mav.MAV_MISSION_INVALID_SEQUENCE, f"mission item {it.seq}: waypoint after a landing")
        points.append(_position(it, origin, home))
        seqs.append(it.seq)
        land = it.command == mav.MAV_CMD_NAV_LAND
    if land:
        points[-1][2] = home[2]
    return MissionUploaded(tuple(tuple(map(float, p)) for p in points), tuple(seqs), speed, land)


def _position(it: MissionItem, origin: GeoOrigin, home: np.ndarray) -> np.ndarray:
    if not np.isfinite(it.z):
        raise MissionError(mav.MAV_MISSION_INVALID_PARAM7, f"mission item {it.seq}: altitude not finite")
    if it.frame in _GLOBAL_AMSL | _GLOBAL_REL:
        lat, lon = it.x * 1e-7, it.y * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise MissionError(mav.MAV_MISSION_INVALID_PARAM5_X, f"mission item {it.seq}: lat/lon out of range")
        p = origin.to_local(lat, lon, origin.alt_m)
        p[2] = it.z - origin.alt_m if it.frame in _GLOBAL_AMSL else home[2] + it.z
        return p
    if it.frame == mav.MAV_FRAME_LOCAL_NED:
        return FLIP * np.array([it.x * 1e-4, it.y * 1e-4, it.z])
    if it.frame == mav.MAV_FRAME_LOCAL_ENU:
        return np.array([it.y * 1e-4, -it.x * 1e-4, it.z])
    raise MissionError(mav.MAV_MISSION_UNSUPPORTED_FRAME, f"mission item {it.seq}: frame {it.frame} not supported")
