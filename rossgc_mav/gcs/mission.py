"""MAVLink mission protocol, vehicle side, without sockets.

Upload (GCS -> vehicle): MISSION_COUNT -> we request each item with MISSION_REQUEST_INT ->
MISSION_ITEM_INT (or the older float MISSION_ITEM) -> after the last one, MISSION_ACK.
:class:`MissionUpload` is the state machine: the GCS face feeds it messages and the time, and
sends the requests/acks it returns; a lost item is re-requested every ``retry_s``, and after
``retries`` tries the transfer is dropped (as PX4 does). A mission that cannot be flown is refused
with one MISSION_ACK naming why (MAV_MISSION_UNSUPPORTED, _INVALID_PARAMn, ...), as PX4 refuses it:
an item at its arrival (:func:`check_item`: command, frame, parameters), the whole mission after the
last item (:func:`plan_from_items`: jump targets, nothing after a landing or return); never accepted
and then dropped. Geofence and rally uploads run through the same machine with their own checks
(rossgc_mav/gcs/fence_items.py).

:func:`plan_from_items` turns the received items into the commander's
:class:`~rossgc_mav.flight.commander.MissionUploaded` (its ``items``: the commander's mission item
commands), positions in the paper frame (world NWU [m]) from global (lat/lon, AMSL or relative
altitude) or local (NED / ENU) frames; relative altitudes stay relative (the commander resolves them
against the home when it flies the item). Flown (rossgc_mav/flight/commander.py):

    NAV_WAYPOINT (16)          param1 hold [s] (0: fly through, the corner cut within param2), param2
                               acceptance radius [m] (<= 0: 1 m), param4 yaw [deg] (NaN: keep)
    NAV_LOITER_UNLIM (17)      hover at the position until another command (param4 yaw)
    NAV_LOITER_TIME (19)       hover there param1 [s]
    NAV_RETURN_TO_LAUNCH (20)  the mission ends; the commander's RTL flies home and lands
    NAV_LAND (21)              fly to lat/lon (0, 0: where the vehicle is), land; reached at touchdown
    NAV_TAKEOFF (22)           climb vertically to the altitude, then to lat/lon (0, 0: here)
    NAV_DELAY (93)             wait param1 [s] (time of day, param1 = -1: refused)
    DO_JUMP (177)              to item param1, param2 times
    DO_CHANGE_SPEED (178)      param1 0/1 (air/ground speed), param2 [m/s] (-1: no change, -2: default)
    DO_SET_HOME (179)          param1 1: where the vehicle is; 0: the item's position
Every other command is refused (MAV_MISSION_UNSUPPORTED): camera, gimbal and the rest have nothing
here to act on. Loiter radii (param2/param3 of the loiters) and NAV_WAYPOINT's pass radius are not
used (a multicopter hovers on the point, as PX4's).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight import commander as cmd
from rossgc_mav.flight.commander import MissionUploaded
from rossgc_mav.core.frames import FLIP
from rossgc_mav.core.geodetic import GeoOrigin

__all__ = ["MissionItem", "MissionError", "RequestItem", "SendAck", "Refused", "Completed", "MissionUpload",
           "check_item", "plan_from_items", "MAX_ITEMS", "DEFAULT_ACCEPTANCE_M"]

MAX_ITEMS = 500
DEFAULT_ACCEPTANCE_M = 1.0  # acceptance radius of an item that gives none [m] (MAVSDK's for a stop; PX4's
# NAV_ACC_RAD default, 10 m, is a fixed-wing figure)

# frames whose x/y are lat/lon [deg * 1e7] in MISSION_ITEM_INT
_GLOBAL_AMSL = {mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT}
_GLOBAL_REL = {mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
_LOCAL = {mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_ENU}
_ENDS = (mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH)  # nothing may follow these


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
        """From a MISSION_ITEM_INT or a float MISSION_ITEM message (scaled to the INT form; a NaN x or y,
        "not given", becomes 0)."""
        x, y = m.x, m.y
        if m.get_type() == "MISSION_ITEM":
            scale = 1e4 if m.frame in _LOCAL else 1e7
            x, y = (int(round(v * scale)) if math.isfinite(v) and abs(v * scale) < 2 ** 31 else 0 for v in (m.x, m.y))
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
class Refused:
    """The upload was refused (its SendAck says with what result): ``reason``, for the STATUSTEXT."""
    reason: str
    mission_type: int
    peer: object


@dataclass(frozen=True)
class Completed:
    items: tuple[MissionItem, ...]
    mission_type: int
    peer: object


class MissionUpload:
    """One upload at a time; a new MISSION_COUNT restarts it. ``peer`` is opaque (who to answer).

    ``check_item(item)`` and ``check_mission(items)`` (missions) raise MissionError for an item, or a
    complete mission, that cannot be flown: the upload ends with one MISSION_ACK of that result (and a
    Refused), as PX4 ends it. ``checks``: {mission_type: (check_item, check_all)} the same for the other
    types (fence, rally points); a type without checks is accepted as it comes."""

    def __init__(self, retry_s: float = 0.5, retries: int = 5,
                 check_item: Callable[[MissionItem], None] | None = None,
                 check_mission: Callable[[tuple[MissionItem, ...]], None] | None = None,
                 checks: dict[int, tuple] | None = None):
        self.retry_s, self.retries = retry_s, retries
        self._checks = {mav.MAV_MISSION_TYPE_MISSION: (check_item, check_mission), **(checks or {})}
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
        check_item, check_all = self._checks.get(self._type, (None, None))
        if refused := self._refusal(check_item, item):
            return refused
        self._items.append(item)
        if len(self._items) < self._count:
            return self._request(t_s)
        if refused := self._refusal(check_all, tuple(self._items)):
            return refused
        self._peer = None
        return [SendAck(mav.MAV_MISSION_ACCEPTED, self._type, peer),
                Completed(tuple(self._items), self._type, peer)]

    def _refusal(self, check, arg) -> list:
        """[] when ``check`` passes ``arg`` (or there is none); else the transfer ends: [SendAck(result),
        Refused(reason)]."""
        if check is None:
            return []
        try:
            check(arg)
        except MissionError as e:
            peer, self._peer = self._peer, None
            return [SendAck(e.result, self._type, peer), Refused(str(e), self._type, peer)]
        return []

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


def check_item(it: MissionItem) -> None:
    """Raise MissionError (naming the item and with the MAV_MISSION_RESULT) when item ``it`` alone cannot
    be flown: a command not flown here, a frame, a parameter or a position out of range."""
    _command(it, GeoOrigin(0.0, 0.0, 0.0), np.zeros(3))


def plan_from_items(items, origin: GeoOrigin, home_m) -> MissionUploaded:
    """Commander mission from received items. ``home_m`` (3,) NWU: where relative altitudes start
    (resolved now only for ``waypoints_m``; the items keep them relative). Raises MissionError (with the
    MAV_MISSION_RESULT) for what cannot be flown."""
    home = np.asarray(home_m, float)
    commands = []
    for k, it in enumerate(items):
        if k and items[k - 1].command in _ENDS:
            what = "a landing" if items[k - 1].command == mav.MAV_CMD_NAV_LAND else "a return to launch"
            raise MissionError(mav.MAV_MISSION_INVALID_SEQUENCE, f"mission item {it.seq}: item after {what}")
        commands.append(_command(it, origin, home))
    seqs = {it.seq for it in items}
    for c in commands:
        if isinstance(c, cmd.MissionJump) and (c.target_seq not in seqs or c.target_seq == c.seq):
            raise MissionError(mav.MAV_MISSION_INVALID_PARAM1, f"mission item {c.seq}: DO_JUMP target {c.target_seq}")
    try:
        cmd.flatten_mission(commands)
    except ValueError as e:
        raise MissionError(mav.MAV_MISSION_INVALID_PARAM2, str(e)) from None
    points, seqs_out = [], []
    for c in commands:
        if isinstance(c, (cmd.MissionWaypoint, cmd.MissionTakeoff, cmd.MissionLoiter, cmd.MissionLand)):
            p = np.asarray(c.pos_m, float).copy()
            p[0:2] = np.where(np.isfinite(p[0:2]), p[0:2], home[0:2])
            p[2] = home[2] if isinstance(c, cmd.MissionLand) else p[2] + (home[2] if c.above_home else 0.0)
            points.append(tuple(map(float, p)))
            seqs_out.append(c.seq)
    speed = next((c.speed_m_s for c in commands if isinstance(c, cmd.MissionSpeed) and c.speed_m_s is not None
                  and math.isfinite(c.speed_m_s)), None)
    land = bool(commands) and isinstance(commands[-1], (cmd.MissionLand, cmd.MissionReturn))
    return MissionUploaded(tuple(points), tuple(seqs_out), speed, land, items=tuple(commands))


def _command(it: MissionItem, origin: GeoOrigin, home: np.ndarray):
    """The commander's mission item command for one received item (MissionError when it cannot be flown)."""
    c, s = it.command, it.seq
    if c == mav.MAV_CMD_NAV_WAYPOINT:
        hold = _number(it, 1, it.param1, "hold time", default=0.0)
        pos, above = _position(it, origin)
        return cmd.MissionWaypoint(s, pos, None if hold == 0.0 else hold, _acceptance(it), _yaw(it.param4), above)
    if c in (mav.MAV_CMD_NAV_LOITER_UNLIM, mav.MAV_CMD_NAV_LOITER_TIME):
        pos, above = _position(it, origin, here_if_zero=True)
        if c == mav.MAV_CMD_NAV_LOITER_UNLIM:
            return cmd.MissionLoiter(s, pos, math.inf, DEFAULT_ACCEPTANCE_M, _yaw(it.param4), above)
        return cmd.MissionLoiter(s, pos, _number(it, 1, it.param1, "loiter time"), DEFAULT_ACCEPTANCE_M, None, above)
    if c == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return cmd.MissionReturn(s)
    if c == mav.MAV_CMD_NAV_LAND:
        pos, _ = _position(it, origin, here_if_zero=True, needs_alt=False)
        return cmd.MissionLand(s, pos, DEFAULT_ACCEPTANCE_M, _yaw(it.param4))
    if c == mav.MAV_CMD_NAV_TAKEOFF:
        pos, above = _position(it, origin, here_if_zero=True)
        return cmd.MissionTakeoff(s, pos, DEFAULT_ACCEPTANCE_M, _yaw(it.param4), above)
    if c == mav.MAV_CMD_NAV_DELAY:
        if it.param1 == -1:
            raise MissionError(mav.MAV_MISSION_UNSUPPORTED, f"mission item {s}: NAV_DELAY to a time of day not supported")
        return cmd.MissionDelay(s, _number(it, 1, it.param1, "delay"))
    if c == mav.MAV_CMD_DO_JUMP:
        return cmd.MissionJump(s, _count(it, 1, it.param1, "target"), _count(it, 2, it.param2, "repeat count"))
    if c == mav.MAV_CMD_DO_CHANGE_SPEED:
        if not (it.param1 in (0.0, 1.0) and (not math.isfinite(it.param4) or it.param4 == 0.0)):
            raise MissionError(mav.MAV_MISSION_UNSUPPORTED, f"mission item {s}: DO_CHANGE_SPEED type {it.param1:g} "
                               "(only air/ground speed, absolute) not supported")
        if it.param2 == -1.0:
            return cmd.MissionSpeed(s, math.nan)  # no change
        if it.param2 == -2.0:
            return cmd.MissionSpeed(s, None)  # back to MPC_XY_CRUISE
        if not (math.isfinite(it.param2) and it.param2 > 0.0):
            raise MissionError(mav.MAV_MISSION_INVALID_PARAM2, f"mission item {s}: speed {it.param2:g} m/s")
        return cmd.MissionSpeed(s, float(it.param2))
    if c == mav.MAV_CMD_DO_SET_HOME:
        if it.param1 == 1.0:
            return cmd.MissionSetHome(s, None)
        pos, above = _position(it, origin)
        return cmd.MissionSetHome(s, (pos[0], pos[1], pos[2] + (float(home[2]) if above else 0.0)))
    raise MissionError(mav.MAV_MISSION_UNSUPPORTED, f"mission item {s}: command {c} not supported")


def _number(it: MissionItem, k: int, v: float, what: str, default: float | None = None) -> float:
    """Parameter k (a duration [s], >= 0; NaN: ``default`` when there is one)."""
    if not math.isfinite(v) and default is not None:
        return default
    if not (math.isfinite(v) and v >= 0.0):
        raise MissionError(getattr(mav, f"MAV_MISSION_INVALID_PARAM{k}"), f"mission item {it.seq}: {what} {v:g}")
    return float(v)


def _count(it: MissionItem, k: int, v: float, what: str) -> int:
    """Parameter k, a whole number >= 0 (DO_JUMP's target and repeat count)."""
    if not (math.isfinite(v) and v >= 0.0 and v == int(v)):
        raise MissionError(getattr(mav, f"MAV_MISSION_INVALID_PARAM{k}"), f"mission item {it.seq}: DO_JUMP {what} {v:g}")
    return int(v)


def _acceptance(it: MissionItem) -> float:
    return float(it.param2) if math.isfinite(it.param2) and it.param2 > 0.0 else DEFAULT_ACCEPTANCE_M


def _yaw(yaw_deg: float) -> float | None:
    """Heading [deg, NED: 0 north, clockwise] -> yaw [rad] about +z (NWU); NaN: None (keep)."""
    return -math.radians(yaw_deg) if math.isfinite(yaw_deg) else None


def _position(it: MissionItem, origin: GeoOrigin, here_if_zero: bool = False, needs_alt: bool = True):
    """(pos_m (3,) NWU [m], above_home): global lat/lon or local NED / ENU; a relative altitude stays
    relative (above_home); lat = lon = 0 with ``here_if_zero``: x, y NaN (where the vehicle is)."""
    z = it.z if math.isfinite(it.z) or needs_alt else 0.0
    if not math.isfinite(z):
        raise MissionError(mav.MAV_MISSION_INVALID_PARAM7, f"mission item {it.seq}: altitude not finite")
    if it.frame in _GLOBAL_AMSL | _GLOBAL_REL:
        lat, lon = it.x * 1e-7, it.y * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise MissionError(mav.MAV_MISSION_INVALID_PARAM5_X, f"mission item {it.seq}: lat/lon out of range")
        xy = (math.nan, math.nan) if here_if_zero and it.x == 0 and it.y == 0 else origin.to_local(lat, lon, origin.alt_m)[0:2]
        above = it.frame in _GLOBAL_REL
        return (float(xy[0]), float(xy[1]), float(z if above else z - origin.alt_m)), above
    if it.frame == mav.MAV_FRAME_LOCAL_NED:
        p = FLIP * np.array([it.x * 1e-4, it.y * 1e-4, z])
        return (float(p[0]), float(p[1]), float(p[2])), False
    if it.frame == mav.MAV_FRAME_LOCAL_ENU:
        return (float(it.y * 1e-4), float(-it.x * 1e-4), float(z)), False
    raise MissionError(mav.MAV_MISSION_UNSUPPORTED_FRAME, f"mission item {it.seq}: frame {it.frame} not supported")
