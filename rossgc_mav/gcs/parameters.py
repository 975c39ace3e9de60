"""The parameter protocol, vehicle side: PARAM_REQUEST_LIST / PARAM_REQUEST_READ answered from our
table, PARAM_SET handed to the commander (which validates the range) and answered with PARAM_VALUE
once judged: the new value if accepted, the old one if not (as PX4 does). PX4 names, REAL32 values,
in the units of each parameter (commander.CommanderConfig.params).
"""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight import commander as cmd
from rossgc_mav.flight.commander import Verdict
from rossgc_mav.gcs.commands import CommandQueue
from rossgc_mav.gcs.transport import Handler, Peer, Transport

__all__ = ["ParameterService"]


class ParameterService:
    """Parameters
    ----------
    link, queue : the face's link and command queue.
    params : name -> value; the table's order is the PARAM_VALUE index. None: the commander's
        defaults (CommanderConfig().params()).
    """

    def __init__(self, link: Transport, queue: CommandQueue, params: dict[str, float] | None = None):
        self._link, self._queue = link, queue
        self._params = dict(params or cmd.CommanderConfig().params())

    def handlers(self) -> dict[str, Handler]:
        return {"PARAM_REQUEST_LIST": self._on_request_list, "PARAM_REQUEST_READ": self._on_request_read,
                "PARAM_SET": self._on_set}

    def _on_request_list(self, m, peer: Peer, now: float) -> None:
        for name in self._params:
            self._send(name, peer.addr)

    def _on_request_read(self, m, peer: Peer, now: float) -> None:
        names = list(self._params)
        name = m.param_id if m.param_index < 0 else (names[m.param_index] if m.param_index < len(names) else None)
        if name in self._params:
            self._send(name, peer.addr)
        else:
            self._link.counters["unsupported:param read"] += 1

    def _on_set(self, m, peer: Peer, now: float) -> None:
        name, value = m.param_id, float(m.param_value)
        if name not in self._params:
            self._link.counters["unsupported:param set"] += 1
            self._link.announce(f"unknown parameter {name}", mav.MAV_SEVERITY_WARNING)
            return

        def reply(verdict: Verdict) -> None:
            if verdict.accepted:
                self._params[name] = value
            self._send(name, peer.addr)

        self._queue.push(cmd.SetParam(name, value), reply)

    def _send(self, name: str, addr) -> None:
        names = list(self._params)
        self._link.send(self._link.encoder.param_value_encode(
            name.encode(), self._params[name], mav.MAV_PARAM_TYPE_REAL32, len(names), names.index(name)), addr)
