"""The parameter protocol, vehicle side, as PX4's mavlink module speaks it: PARAM_REQUEST_LIST and
PARAM_REQUEST_READ answered from the table (rossgc_mav/gcs/param_table.py: PX4 names, types, units),
PARAM_SET judged and answered.

Wire encoding: PARAM_VALUE / PARAM_SET carry every value in a float field. REAL32 parameters are that
float; INT32 ones are PX4's "bytewise" encoding: the int32's four bytes reinterpreted as the float
(MAVSDK, MAVProxy and QGroundControl decode it so from a MAV_AUTOPILOT_PX4 vehicle). A PARAM_SET whose
param_type is not the parameter's is refused (PX4 refuses it too).

A set of an ACTING parameter goes to the commander (commander.SetParam, through the command queue),
which judges its range; a READ-ONLY one, an unknown name or a type mismatch is refused here at once.
Accepted: the table stores the value (and saves the parameter file, through the table's ``on_set``),
and PARAM_VALUE with it goes to EVERY target and peer (MAVLink: all ground stations keep the same
table). Refused: PARAM_ERROR (MAVLink common, 345: DOES_NOT_EXIST, VALUE_OUT_OF_RANGE, READ_ONLY, or
TYPE_MISMATCH; MAVSDK 4 reports it as its ParamResult), then PARAM_VALUE with the current value to
the asker (what PX4 sends: a client without PARAM_ERROR sees its set did not take, at once, instead of
timing out), and the reason as STATUSTEXT to everyone. PARAM_ERROR goes first: MAVSDK takes a
PARAM_VALUE with another value for a stale echo and sets again. An unknown name in PARAM_REQUEST_READ
is answered with PARAM_ERROR DOES_NOT_EXIST. A parameter file that cannot be written is announced
(the set stays accepted) and counted as ``param_save_failed``.
"""
from __future__ import annotations

import logging
import struct
from collections.abc import Mapping

from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight import commander as cmd
from rossgc_mav.flight.commander import Verdict
from rossgc_mav.gcs.commands import CommandQueue
from rossgc_mav.gcs.param_table import INT32, REAL32, ParamTable, vehicle_table
from rossgc_mav.gcs.transport import Handler, Peer, Transport

__all__ = ["ParameterService", "encode_value", "decode_value", "MAV_PARAM_TYPE"]

log = logging.getLogger(__name__)

MAV_PARAM_TYPE = {REAL32: mav.MAV_PARAM_TYPE_REAL32, INT32: mav.MAV_PARAM_TYPE_INT32}
_TYPE_MISMATCH = 7  # MAV_PARAM_ERROR_TYPE_MISMATCH: in common.xml after pymavlink 2.4.50's copy (MAVSDK 4 knows it)


def encode_value(kind: str, value: float) -> float:
    """The float of PARAM_VALUE for a value of type ``kind`` (INT32: its bytes, bytewise)."""
    if kind == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_value(kind: str, wire: float) -> float:
    """The value a PARAM_SET's float carries for type ``kind`` (INT32: its bytes as an int32)."""
    if kind == INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class ParameterService:
    """Parameters
    ----------
    link, queue : the face's link and command queue.
    params : the table (param_table.ParamTable, shared: its owner may keep it and give it ``on_set``);
        a mapping: values for vehicle_table()'s acting parameters; None: vehicle_table(). Its
        MAV_SYS_ID and MAV_COMP_ID are set to the link's.
    """

    def __init__(self, link: Transport, queue: CommandQueue,
                 params: ParamTable | Mapping[str, float] | None = None):
        self._link, self._queue = link, queue
        if isinstance(params, ParamTable):
            self.table = params
        else:
            self.table = vehicle_table()
            self.table.load(dict(params or {}))
        for name, value in (("MAV_SYS_ID", link.system_id), ("MAV_COMP_ID", link.component_id)):
            if name in self.table:
                self.table.set_fact(name, value)

    def handlers(self) -> dict[str, Handler]:
        return {"PARAM_REQUEST_LIST": self._on_request_list, "PARAM_REQUEST_READ": self._on_request_read,
                "PARAM_SET": self._on_set}

    def _on_request_list(self, m, peer: Peer, now: float) -> None:
        for name in self.table.names:
            self._link.send(self._value_msg(name), peer.addr)

    def _on_request_read(self, m, peer: Peer, now: float) -> None:
        names = self.table.names
        if m.param_index >= 0:
            name = names[m.param_index] if m.param_index < len(names) else None
        else:
            name = m.param_id if m.param_id in self.table else None
        if name is None:
            self._link.counters["unsupported:param read"] += 1
            self._error(peer, m.param_id, m.param_index, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
            return
        self._link.send(self._value_msg(name), peer.addr)

    def _on_set(self, m, peer: Peer, now: float) -> None:
        name = m.param_id
        if name not in self.table:
            self._link.counters["unsupported:param set"] += 1
            self._refuse(peer, name, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST, f"unknown parameter {name}")
            return
        d = self.table.definition(name)
        if m.param_type != MAV_PARAM_TYPE[d.type]:
            self._link.counters["refused:param type"] += 1
            self._refuse(peer, name, _TYPE_MISMATCH, f"{name} is {d.type}: param_type {m.param_type} refused")
            return
        value = decode_value(d.type, m.param_value)
        if d.read_only:
            self._link.counters["refused:param read-only"] += 1
            self._refuse(peer, name, mav.MAV_PARAM_ERROR_READ_ONLY, self.table.refusal(name, value))
            return

        def reply(verdict: Verdict) -> None:  # the commander's verdict (the queue announces a refusal's reason)
            if not verdict.accepted:
                self._refuse(peer, name, mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, None)
                return
            why = self.table.refusal(name, value)
            if why:  # the commander accepted what the table refuses: keep the table's value
                self._refuse(peer, name, mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, why)
                return
            try:
                self.table.set(name, value)
            except Exception as e:  # the table's on_set (the parameter file) failed: the value stands
                self._link.counters["param_save_failed"] += 1
                log.warning("parameter %s set, but not saved: %s", name, e)
                self._link.announce(f"{name} set, not saved: {e}", mav.MAV_SEVERITY_WARNING)
            self._link.broadcast(self._value_msg(name))

        self._queue.push(cmd.SetParam(name, value), reply)

    def _refuse(self, peer: Peer, name: str, error: int, reason: str | None) -> None:
        """PARAM_ERROR and the current PARAM_VALUE to the asker; ``reason`` as STATUSTEXT (None: said already)."""
        self._error(peer, name, -1, error)
        if name in self.table:
            self._link.send(self._value_msg(name), peer.addr)
        if reason:
            self._link.announce(reason, mav.MAV_SEVERITY_WARNING)

    def _error(self, peer: Peer, name: str, index: int, error: int) -> None:
        self._link.send(self._link.encoder.param_error_encode(peer.system_id, peer.component_id, name.encode()[:16],
                                                              index, error), peer.addr)

    def _value_msg(self, name: str):
        d = self.table.definition(name)
        return self._link.encoder.param_value_encode(name.encode(), encode_value(d.type, self.table.value(name)),
                                                     MAV_PARAM_TYPE[d.type], len(self.table), self.table.index(name))
