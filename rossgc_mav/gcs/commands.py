"""Commands from ground stations: COMMAND_LONG / COMMAND_INT, SET_MODE and
SET_POSITION_TARGET_LOCAL_NED decoded into commander commands (rossgc_mav.flight.commander), and
the queue that carries them to the commander and its verdicts back as answers.

A command the commander judges is answered after its verdict (COMMAND_ACK ACCEPTED / DENIED, the
reason as STATUSTEXT). Link-level commands (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL,
REQUEST_PROTOCOL_VERSION, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION) and commands we cannot
decode are acked at once; a requested message goes first, then the ACK, as PX4 does.
Units on the wire: MAVLink's (angles [deg], positions AMSL [m], lat/lon [deg] or [deg 1e7] in
COMMAND_INT, local NED [m]); commander commands are in the paper frame (NWU [m], yaw [rad]).
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight import commander as cmd
from rossgc_mav.flight.commander import Verdict
from rossgc_mav.gcs.streams import MESSAGE_NAMES, TelemetryStreams
from rossgc_mav.gcs.telemetry import PX4_MODES
from rossgc_mav.gcs.transport import Handler, Peer, Transport

__all__ = ["Reply", "CommandQueue", "CommandService"]

_MODE_OF_PX4 = {v: k for k, v in PX4_MODES.items()}
_PX4_MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                   7: "STABILIZED", 8: "RATTITUDE"}
_LINK_COMMANDS = (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_CMD_GET_MESSAGE_INTERVAL,
                  mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                  mav.MAV_CMD_GET_HOME_POSITION)
_GLOBAL_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                  mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_RELATIVE_ALT_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
_FORCE_MAGIC = 21196  # PX4/MAVLink "force" value of MAV_CMD_COMPONENT_ARM_DISARM param2
_POS_IGNORE = 0b111  # SET_POSITION_TARGET type_mask: x, y, z ignored
_YAW_IGNORE = 1 << 10
_MAX_LOCAL_M = 100e3  # farthest position target accepted, from the origin [m] (as px4_link's range check)

# how to answer one command once the commander has judged it
Reply = Callable[[Verdict], None]


class CommandQueue:
    """The commander commands decoded in one poll, in order, each with its :data:`Reply`.

    A denial's reason is announced (STATUSTEXT) for every command that has a reply; commands
    pushed without one (setpoints, missions) are not answered at all.
    """

    def __init__(self, announce: Callable[[str, int], None]):
        self._announce = announce
        self._commands: list = []
        self._replies: list[Reply | None] = []

    def begin(self) -> int:
        """Start a new poll; how many commands of the last one had a reply and got no verdict."""
        unanswered = sum(r is not None for r in self._replies)
        self._commands, self._replies = [], []
        return unanswered

    def push(self, command, reply: Reply | None) -> None:
        self._commands.append(command)
        self._replies.append(reply)

    def commands(self) -> tuple:
        return tuple(self._commands)

    def answer(self, verdicts) -> None:
        """Answer the poll's commands, ``verdicts[i]`` for command i."""
        verdicts = tuple(verdicts)
        if len(verdicts) != len(self._replies):
            raise ValueError(f"answer() needs {len(self._replies)} verdicts, found {len(verdicts)}")
        for reply, v in zip(self._replies, verdicts):
            if reply is None:
                continue
            if not v.accepted and v.reason:
                self._announce(v.reason, mav.MAV_SEVERITY_WARNING)
            reply(v)
        self._replies = []


class CommandService:
    """Decodes commands into ``queue``; answers link-level ones from ``streams``.

    Parameters
    ----------
    link, queue, streams : the face's link, command queue and telemetry streams (latest telemetry:
        home altitude for takeoff and reposition).
    origin : geodetic origin of the local frame.
    """

    def __init__(self, link: Transport, queue: CommandQueue, streams: TelemetryStreams, origin: GeoOrigin):
        self._link, self._queue, self._streams, self._origin = link, queue, streams, origin

    def handlers(self) -> dict[str, Handler]:
        return {"COMMAND_LONG": self._on_command_long, "COMMAND_INT": self._on_command_int,
                "SET_MODE": self._on_set_mode, "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target}

    def _on_command_long(self, m, peer: Peer, now: float) -> None:
        self._command(m.command, [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7],
                      None, peer)

    def _on_command_int(self, m, peer: Peer, now: float) -> None:
        self._command(m.command, [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z], m.frame, peer)

    def _on_set_mode(self, m, peer: Peer, now: float) -> None:
        decoded = self._decode_mode(m.base_mode, (m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF)
        if isinstance(decoded, int):
            self._link.counters["unsupported:SET_MODE"] += 1
            return
        self._queue.push(decoded, _announce_only)

    def _on_position_target(self, m, peer: Peer, now: float) -> None:
        if m.coordinate_frame != mav.MAV_FRAME_LOCAL_NED or m.type_mask & _POS_IGNORE:
            self._link.counters["unsupported:setpoint (only LOCAL_NED positions)"] += 1
            return
        if not all(abs(v) <= _MAX_LOCAL_M for v in (m.x, m.y, m.z)):  # NaN fails this too
            self._link.counters["unsupported:setpoint (out of range)"] += 1
            return
        yaw = None if m.type_mask & _YAW_IGNORE else -float(m.yaw)
        self._queue.push(cmd.Setpoint((float(m.x), -float(m.y), -float(m.z)), yaw), None)  # a stream: no ACK

    def _command(self, c: int, p: list, frame: int | None, peer: Peer) -> None:
        """Decode one COMMAND_LONG (frame None) / COMMAND_INT; link-level ones are answered here."""
        self._link.counters[f"command:{c}"] += 1
        if c in _LINK_COMMANDS:
            self._ack(c, self._link_command(c, p, peer), peer)
            return
        decoded = self._decode(c, p, frame)
        if isinstance(decoded, int):  # a MAV_RESULT: not for the commander
            self._link.counters[f"unsupported:command {c}"] += 1
            self._ack(c, decoded, peer)
            return
        self._queue.push(decoded, lambda v: self._ack(
            c, mav.MAV_RESULT_ACCEPTED if v.accepted else mav.MAV_RESULT_DENIED, peer))

    def _ack(self, command_id: int, result: int, peer: Peer) -> None:
        self._link.send(self._link.encoder.command_ack_encode(command_id, result, 0, 0, peer.system_id,
                                                              peer.component_id), peer.addr)

    def _decode(self, c: int, p: list, frame: int | None):
        """The commander command, or the MAV_RESULT to ack with instead."""
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(_finite(p[1], 0.0))) == _FORCE_MAGIC
            if p[0] == 1.0:
                return cmd.Arm(force)
            return cmd.Disarm(force) if p[0] == 0.0 else mav.MAV_RESULT_DENIED
        if c == mav.MAV_CMD_NAV_TAKEOFF:  # param7: altitude AMSL [m]; NaN (MAVSDK/PX4): MIS_TAKEOFF_ALT
            if not math.isfinite(p[6]):
                return cmd.Takeoff(None)
            tel = self._streams.latest
            home_amsl = self._origin.alt_m + (tel.home_m[2] if tel is not None else 0.0)
            return cmd.Takeoff(float(p[6]) - home_amsl)
        if c == mav.MAV_CMD_NAV_LAND:
            return cmd.Land()
        if c == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return cmd.ReturnToLaunch()
        if c == mav.MAV_CMD_MISSION_START:
            return cmd.SetMode("MISSION")
        if c == mav.MAV_CMD_DO_SET_MODE:
            return self._decode_mode(int(_finite(p[0], 0)), int(_finite(p[1], 0)), int(_finite(p[2], 0)))
        if c == mav.MAV_CMD_DO_REPOSITION:
            return self._decode_reposition(p, frame)
        return mav.MAV_RESULT_UNSUPPORTED

    def _decode_mode(self, base: int, main: int, sub: int):
        if not base & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_UNSUPPORTED
        mode = _MODE_OF_PX4.get((main, sub))
        if mode is None:
            self._link.announce(f"mode {_PX4_MAIN_NAMES.get(main, main)}.{sub} not available",
                                mav.MAV_SEVERITY_WARNING)
            return mav.MAV_RESULT_UNSUPPORTED
        return cmd.SetMode(mode)

    def _decode_reposition(self, p: list, frame: int | None):
        """DO_REPOSITION: param4 yaw [deg, NED], x/y lat/lon (deg, or deg 1e7 in COMMAND_INT), z AMSL
        (or relative in a *_RELATIVE_ALT frame)."""
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:
            if frame not in _GLOBAL_FRAMES:
                return mav.MAV_RESULT_UNSUPPORTED
            lat, lon = lat * 1e-7, lon * 1e-7
        tel = self._streams.latest
        if not all(math.isfinite(v) for v in (lat, lon, alt)) or tel is None \
                or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return mav.MAV_RESULT_DENIED
        pos = self._origin.to_local(lat, lon, alt)
        if frame in _RELATIVE_ALT_FRAMES:
            pos[2] = tel.home_m[2] + alt
        if not np.abs(pos).max() <= _MAX_LOCAL_M:  # a finite but absurd target would overflow the move
            return mav.MAV_RESULT_DENIED
        yaw = -math.radians(p[3]) if math.isfinite(p[3]) else None
        return cmd.Goto(tuple(map(float, pos)), yaw)

    def _link_command(self, c: int, p: list, peer: Peer) -> int:
        """Stream rates and one-off messages (param1: the message id); the MAV_RESULT."""
        msg_id = int(_finite(p[0], -1))
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:  # param2: interval [us]
            name, interval_us = MESSAGE_NAMES.get(msg_id), _finite(p[1], 0.0)
            self._link.counters[f"interval:{name or msg_id}={interval_us:.0f}us"] += 1
            return self._streams.set_interval(name, interval_us)
        if c == mav.MAV_CMD_GET_MESSAGE_INTERVAL:  # answered with MESSAGE_INTERVAL (its message_id: uint16)
            if not 0 <= msg_id <= 0xFFFF:
                return mav.MAV_RESULT_DENIED
            name = MESSAGE_NAMES.get(msg_id)
            self._link.counters[f"interval?:{name or msg_id}"] += 1
            self._link.send(self._link.encoder.message_interval_encode(msg_id, self._streams.interval_us(name)),
                            peer.addr)
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_REQUEST_MESSAGE:
            name = MESSAGE_NAMES.get(msg_id)
        elif c == mav.MAV_CMD_GET_HOME_POSITION:
            name = "HOME_POSITION"
        elif c == mav.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            name = "PROTOCOL_VERSION"
        else:
            name = "AUTOPILOT_VERSION"
        self._link.counters[f"request:{name or msg_id}"] += 1
        return self._streams.request(name, peer.addr)


def _announce_only(verdict: Verdict) -> None:
    """SET_MODE has no ACK: a denial's STATUSTEXT (sent by the queue) is its only answer."""


def _finite(v: float, default: float) -> float:
    return float(v) if v is not None and math.isfinite(v) else default
