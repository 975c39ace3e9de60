"""The mission protocol on the link: MISSION_* messages drive the upload state machine
(rossgc_mav.gcs.mission.MissionUpload), downloads are served from the accepted mission, and
progress is reported with MISSION_ITEM_REACHED.

An uploaded mission is acked for the protocol first; if it cannot be flown (plan_from_items raises)
a second, negative MISSION_ACK and a STATUSTEXT follow (QGC and MAVSDK show both) and the previous
mission stays. Geofence and rally uploads are accepted and ignored (not implemented); downloads of
them are empty.
"""
from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight import commander as cmd
from rossgc_mav.gcs.commands import CommandQueue
from rossgc_mav.gcs.mission import Completed, MissionError, MissionItem, MissionUpload, RequestItem, SendAck, plan_from_items
from rossgc_mav.gcs.telemetry import Telemetry
from rossgc_mav.gcs.transport import Handler, Peer, Transport

__all__ = ["MissionService"]


class MissionService:
    """Parameters
    ----------
    link, queue : the face's link and command queue (plans and clears go to the commander, unanswered).
    origin : geodetic origin of the local frame.
    """

    def __init__(self, link: Transport, queue: CommandQueue, origin: GeoOrigin):
        self._link, self._queue, self._origin = link, queue, origin
        self._upload = MissionUpload()
        self._items: tuple[MissionItem, ...] = ()  # the accepted mission, as uploaded
        self._home_m = np.zeros(3)  # (3,) NWU [m], of the last telemetry: where relative altitudes start
        self._last_reached = -1

    def handlers(self) -> dict[str, Handler]:
        return {"MISSION_COUNT": self._on_count, "MISSION_ITEM_INT": self._on_item, "MISSION_ITEM": self._on_item,
                "MISSION_REQUEST_LIST": self._on_request_list, "MISSION_REQUEST_INT": self._on_request,
                "MISSION_REQUEST": self._on_request, "MISSION_ACK": self._on_ack,
                "MISSION_CLEAR_ALL": self._on_clear_all}

    def item_count(self) -> int:
        """Items of the accepted mission."""
        return len(self._items)

    def tick(self, now: float) -> None:
        """Re-request a lost item, or give the upload up (clock time ``now`` [s])."""
        self._act(self._upload.tick(now))

    def publish(self, tel: Telemetry) -> None:
        """Note the home of ``tel``; MISSION_ITEM_REACHED to everyone when a new item is reached."""
        self._home_m = tel.home_m
        if tel.mission_reached != self._last_reached:
            self._last_reached = tel.mission_reached
            if tel.mission_reached >= 0:
                self._link.broadcast(self._link.encoder.mission_item_reached_encode(tel.mission_reached))

    # --- upload ----------------------------------------------------------------------------------
    def _on_count(self, m, peer: Peer, now: float) -> None:
        self._act(self._upload.start(now, m.count, m.mission_type, peer))

    def _on_item(self, m, peer: Peer, now: float) -> None:  # MISSION_ITEM_INT or the float MISSION_ITEM
        self._act(self._upload.item(now, MissionItem.from_message(m), peer))

    def _act(self, actions) -> None:
        for a in actions:
            if isinstance(a, RequestItem):
                self._link.send(self._link.encoder.mission_request_int_encode(
                    a.peer.system_id, a.peer.component_id, a.seq, a.mission_type), a.peer.addr)
            elif isinstance(a, SendAck):
                self._ack(a.peer, a.result, a.mission_type)
            elif isinstance(a, Completed):
                self._completed(a)

    def _completed(self, a: Completed) -> None:
        if a.mission_type != mav.MAV_MISSION_TYPE_MISSION:
            return  # geofence / rally points: accepted and ignored (not implemented)
        try:
            plan = plan_from_items(a.items, self._origin, self._home_m)
        except MissionError as e:
            self._link.counters["mission rejected"] += 1
            self._link.announce(str(e), mav.MAV_SEVERITY_WARNING)
            self._ack(a.peer, e.result, a.mission_type)
            return
        self._items = a.items
        self._queue.push(plan if a.items else cmd.MissionCleared(), None)

    # --- download and clear ----------------------------------------------------------------------
    def _on_request_list(self, m, peer: Peer, now: float) -> None:
        n = len(self._items) if m.mission_type == mav.MAV_MISSION_TYPE_MISSION else 0
        self._link.send(self._link.encoder.mission_count_encode(peer.system_id, peer.component_id, n,
                                                                m.mission_type), peer.addr)

    def _on_request(self, m, peer: Peer, now: float) -> None:  # MISSION_REQUEST_INT or MISSION_REQUEST
        if m.mission_type != mav.MAV_MISSION_TYPE_MISSION or not 0 <= m.seq < len(self._items):
            self._ack(peer, mav.MAV_MISSION_INVALID_SEQUENCE, m.mission_type)
            return
        it = self._items[m.seq]
        self._link.send(self._link.encoder.mission_item_int_encode(
            peer.system_id, peer.component_id, it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type), peer.addr)

    def _on_ack(self, m, peer: Peer, now: float) -> None:
        """The end of a download: nothing to do (handled, so not counted as ignored)."""

    def _on_clear_all(self, m, peer: Peer, now: float) -> None:
        if m.mission_type == mav.MAV_MISSION_TYPE_MISSION:
            self._items = ()
            self._queue.push(cmd.MissionCleared(), None)
        self._ack(peer, mav.MAV_MISSION_ACCEPTED, m.mission_type)

    def _ack(self, peer: Peer, result: int, mission_type: int) -> None:
        self._link.send(self._link.encoder.mission_ack_encode(peer.system_id, peer.component_id, result,
                                                              mission_type), peer.addr)
