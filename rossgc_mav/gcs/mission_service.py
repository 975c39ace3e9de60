"""The mission protocol on the link: MISSION_* messages drive the upload state machine
(rossgc_mav.gcs.mission.MissionUpload), downloads are served from the accepted mission, and
progress is reported as PX4 reports it.

An upload that cannot be flown is refused with one MISSION_ACK naming why (MAV_MISSION_UNSUPPORTED,
_UNSUPPORTED_FRAME, _INVALID_PARAMn, _INVALID_SEQUENCE): at the item (check_item) or, after the last,
for the mission (plan_from_items); a STATUSTEXT gives the reason, and the previous mission stays.
Only a mission that will be flown is acked ACCEPTED (MAVSDK's upload_mission then succeeds).

Progress: MISSION_ITEM_REACHED for every item the commander reports reached (each one, also the
DO_* items, the last, and a return or landing), the last one again once a second up to 10 times (as
PX4, for a ground station that joined late); MISSION_CURRENT, streamed, also at once when the current
item or the mission state changes (MAVSDK's mission_progress reaches N/N and is_mission_finished()
turns True on its COMPLETE).

Geofence (mission_type FENCE) and rally points (RALLY), as PX4 keeps them: an upload is checked item by
item and as a whole (rossgc_mav/gcs/fence_items.py) and refused like a mission (one MISSION_ACK with the
result, a STATUSTEXT with the reason, the previous one stays); an accepted fence goes to the commander
(FenceUploaded: its areas, in the paper frame; FenceCleared when it has none). A mission with a position
outside the fence's areas is refused at its upload (MAV_MISSION_INVALID_PARAM5_X: PX4's feasibility
check; GF_MAX_HOR_DIST and GF_MAX_VER_DIST are the commander's, checked when the mission starts). Each
type is served back on download as uploaded and cleared by a MISSION_CLEAR_ALL of its type (or ALL).
Rally points are kept, not flown.
"""
from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight import commander as cmd
from rossgc_mav.flight.geofence import Geofence
from rossgc_mav.gcs.commands import CommandQueue
from rossgc_mav.gcs.fence_items import check_fence_item, check_rally_item, fence_from_items
from rossgc_mav.gcs.mission import (Completed, MissionError, MissionItem, MissionUpload, Refused, RequestItem, SendAck,
                                    check_item, plan_from_items)
from rossgc_mav.gcs.telemetry import StreamContext, Telemetry, mission_current
from rossgc_mav.gcs.transport import Handler, Peer, Transport

__all__ = ["MissionService"]

_REACHED_REPEATS, _REPEAT_S = 10, 1.0  # PX4 re-sends the last MISSION_ITEM_REACHED 10 times, at 1 Hz
_MISSION, _FENCE, _RALLY = mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY


class MissionService:
    """Parameters
    ----------
    link, queue : the face's link and command queue (plans and clears go to the commander, unanswered).
    origin : geodetic origin of the local frame.
    """

    def __init__(self, link: Transport, queue: CommandQueue, origin: GeoOrigin):
        self._link, self._queue, self._origin = link, queue, origin
        self._upload = MissionUpload(check_item=check_item, check_mission=self._plan,
                                     checks={_FENCE: (check_fence_item, self._fence_of), _RALLY: (check_rally_item, None)})
        self._stored: dict[int, tuple[MissionItem, ...]] = {_MISSION: (), _FENCE: (), _RALLY: ()}  # as uploaded
        self._fence = Geofence()  # the accepted fence's areas
        self._home_m = np.zeros(3)  # (3,) NWU [m], of the last telemetry: where relative altitudes start
        self._last_reached = -1  # item seq of the last MISSION_ITEM_REACHED sent (-1: none)
        self._reached_repeats, self._reached_due_s = 0, 0.0  # its repeats left and when the next is due
        self._current_sent: tuple | None = None  # (seq, state, count) of the last MISSION_CURRENT sent at once

    def handlers(self) -> dict[str, Handler]:
        return {"MISSION_COUNT": self._on_count, "MISSION_ITEM_INT": self._on_item, "MISSION_ITEM": self._on_item,
                "MISSION_REQUEST_LIST": self._on_request_list, "MISSION_REQUEST_INT": self._on_request,
                "MISSION_REQUEST": self._on_request, "MISSION_ACK": self._on_ack,
                "MISSION_CLEAR_ALL": self._on_clear_all}

    def item_count(self) -> int:
        """Items of the accepted mission."""
        return len(self._stored[_MISSION])

    def tick(self, now: float) -> None:
        """Re-request a lost item, or give the upload up (clock time ``now`` [s])."""
        self._act(self._upload.tick(now))

    def publish(self, tel: Telemetry) -> None:
        """Note the home of ``tel``; MISSION_ITEM_REACHED to everyone for each item reached at this step
        (the last again each second, 10 times, on ``tel.time_s``), MISSION_CURRENT when it changed."""
        self._home_m = tel.home_m
        for seq in tel.mission_reached_now:
            self._link.broadcast(self._link.encoder.mission_item_reached_encode(seq))
        if tel.mission_reached_now:
            self._last_reached, self._reached_repeats = tel.mission_reached_now[-1], _REACHED_REPEATS
            self._reached_due_s = tel.time_s + _REPEAT_S
        elif tel.mission_reached < 0:
            self._last_reached, self._reached_repeats = -1, 0  # a new mission
        elif self._reached_repeats > 0 and tel.time_s >= self._reached_due_s:
            self._link.broadcast(self._link.encoder.mission_item_reached_encode(self._last_reached))
            self._reached_repeats, self._reached_due_s = self._reached_repeats - 1, tel.time_s + _REPEAT_S
        n = self.item_count()
        current = (max(tel.mission_current, 0), tel.mission_state, n)
        if n and current != self._current_sent:
            self._link.broadcast(mission_current(self._link.encoder, tel, StreamContext(0, self._origin, n)))
        self._current_sent = current

    # --- upload ----------------------------------------------------------------------------------
    def _on_count(self, m, peer: Peer, now: float) -> None:
        if m.mission_type not in self._stored:  # no such type: nothing would keep it
            self._ack(peer, mav.MAV_MISSION_UNSUPPORTED, m.mission_type)
            self._link.announce(f"mission type {m.mission_type} not supported", mav.MAV_SEVERITY_WARNING)
            return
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
            elif isinstance(a, Refused):
                self._link.counters["mission rejected"] += 1
                self._link.announce(a.reason, mav.MAV_SEVERITY_WARNING)
            elif isinstance(a, Completed):
                self._completed(a)

    def _plan(self, items):
        """The commander's mission for ``items`` (MissionError when it cannot be flown, or has a position
        outside the fence's areas)."""
        plan = plan_from_items(items, self._origin, self._home_m)
        for p, seq in zip(plan.waypoints_m, plan.item_seq):
            if why := self._fence.breach(p, self._home_m):
                raise MissionError(mav.MAV_MISSION_INVALID_PARAM5_X, f"mission item {seq}: outside geofence: {why}")
        return plan

    def _fence_of(self, items) -> Geofence:
        return fence_from_items(items, self._origin)

    def _completed(self, a: Completed) -> None:
        try:  # (checked before the ACCEPTED went out: only a home change between)
            plan = self._plan(a.items) if a.mission_type == _MISSION else None
            fence = self._fence_of(a.items) if a.mission_type == _FENCE else None
        except MissionError as e:
            self._link.counters["mission rejected"] += 1
            self._link.announce(str(e), mav.MAV_SEVERITY_WARNING)
            return
        self._stored[a.mission_type] = a.items
        if a.mission_type == _MISSION:
            self._queue.push(plan if a.items else cmd.MissionCleared(), None)
        elif a.mission_type == _FENCE:
            self._fence = fence
            self._queue.push(cmd.FenceUploaded(fence) if fence.has_areas else cmd.FenceCleared(), None)

    # --- download and clear ----------------------------------------------------------------------
    def _on_request_list(self, m, peer: Peer, now: float) -> None:
        n = len(self._stored.get(m.mission_type, ()))
        self._link.send(self._link.encoder.mission_count_encode(peer.system_id, peer.component_id, n,
                                                                m.mission_type), peer.addr)

    def _on_request(self, m, peer: Peer, now: float) -> None:  # MISSION_REQUEST_INT or MISSION_REQUEST
        items = self._stored.get(m.mission_type, ())
        if not 0 <= m.seq < len(items):
            self._ack(peer, mav.MAV_MISSION_INVALID_SEQUENCE, m.mission_type)
            return
        it = items[m.seq]
        self._link.send(self._link.encoder.mission_item_int_encode(
            peer.system_id, peer.component_id, it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type), peer.addr)

    def _on_ack(self, m, peer: Peer, now: float) -> None:
        """The end of a download: nothing to do (handled, so not counted as ignored)."""

    def _on_clear_all(self, m, peer: Peer, now: float) -> None:
        types = tuple(self._stored) if m.mission_type == mav.MAV_MISSION_TYPE_ALL else (m.mission_type,)
        for t in (t for t in types if t in self._stored):
            self._stored[t] = ()
            if t == _MISSION:
                self._queue.push(cmd.MissionCleared(), None)
            elif t == _FENCE:
                self._fence = Geofence()
                self._queue.push(cmd.FenceCleared(), None)
        self._ack(peer, mav.MAV_MISSION_ACCEPTED, m.mission_type)

    def _ack(self, peer: Peer, result: int, mission_type: int) -> None:
        self._link.send(self._link.encoder.mission_ack_encode(peer.system_id, peer.component_id, result,
                                                              mission_type), peer.addr)
