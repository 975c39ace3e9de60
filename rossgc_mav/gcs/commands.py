"""Commands from ground stations: COMMAND_LONG / COMMAND_INT, SET_MODE and the offboard setpoints
(SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT) decoded into commander commands
(rossgc_mav.flight.commander), and the queue that carries them to the commander and its verdicts back
as answers.

A command the commander judges is answered after its verdict (COMMAND_ACK ACCEPTED / DENIED, the
reason as STATUSTEXT). Link-level commands (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL,
REQUEST_PROTOCOL_VERSION, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION) and commands we cannot
decode are acked at once; a requested message goes first, then the ACK, as PX4 does.
Units on the wire: MAVLink's (angles [deg], positions AMSL [m], lat/lon [deg] or [deg 1e7] in
COMMAND_INT, local NED [m]); commander commands are in the paper frame (NWU [m], yaw [rad]).

Offboard setpoints (a stream, no ACK; as PX4's mavlink receiver, type_mask bits set = ignored):
    SET_POSITION_TARGET_LOCAL_NED  position, velocity, both, per axis, with a yaw and/or a yaw rate, in
        LOCAL_NED          position and velocity world NED
        LOCAL_OFFSET_NED   position relative to the vehicle, NED axes; velocity world NED
        BODY_NED           position world NED (MAVLink: "as LOCAL_NED for positions"), velocity in the
                           vehicle's heading axes forward/right/down (MAVSDK's set_velocity_body)
        BODY_OFFSET_NED, BODY_FRD  position relative to the vehicle and velocity, both heading axes FRD
      NED -> NWU and FRD -> FLU are (x, -y, -z), yaw and yaw rate change sign; the yaw is absolute
      (world) in every frame, as PX4's. The commander's "body" frame is the heading frame (yaw only):
      forward stays level however the vehicle is tilted. Accelerations are not flown: ignored (counted,
      said once per holdoff) beside a position or velocity, refused alone; force setpoints are refused.
    SET_POSITION_TARGET_GLOBAL_INT  lat/lon [deg 1e7] with the altitude AMSL (GLOBAL_INT, GLOBAL) or
        above home (GLOBAL_RELATIVE_ALT_INT, GLOBAL_RELATIVE_ALT) through the face's geodetic origin;
        velocities NED; terrain frames refused (no terrain data).
    SET_ATTITUDE_TARGET  never flown (attitude and rate setpoints would bypass the certified monitor):
        refused, counted, said.
A setpoint refused here, or denied by the commander (e.g. farther than GF_MAX_HOR_DIST), is counted
(``unsupported:setpoint (<why>)``, ``unsupported:SET_ATTITUDE_TARGET (...)``, ``denied:setpoint``; a flown
one's ignored acceleration: ``ignored:setpoint (acceleration)``) and said as a STATUSTEXT (warning; the
ignored acceleration: notice) at most once per ``refusal_holdoff_s`` of the face's clock per kind, as a
stream arrives at 20-50 Hz (the texts held back: ``refusal_held``): never silently dropped.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.frames import FLIP
from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight import commander as cmd
from rossgc_mav.flight.commander import Verdict
from rossgc_mav.gcs.streams import MESSAGE_NAMES, TelemetryStreams
from rossgc_mav.gcs.telemetry import PX4_MODES
from rossgc_mav.gcs.transport import Handler, Peer, Transport

__all__ = ["Reply", "CommandQueue", "CommandService", "Decoded", "setpoint_from_local_ned",
           "setpoint_from_global_int"]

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
_MAX_LOCAL_M = 100e3  # farthest position target accepted, from the origin [m] (as px4_link's range check)
_MAX_SPEED_M_S = 100e3  # largest velocity component accepted [m/s] (the shaper caps what is flown)
_MAX_YAW_RATE_RAD_S = math.radians(200.0)  # PX4 MC_YAWRATE_MAX default: larger yaw rates refused
_REFUSAL_HOLDOFF_S = 5.0  # least clock time between two STATUSTEXTs of one kind of setpoint refusal [s]
# SET_POSITION_TARGET_* type_mask (POSITION_TARGET_TYPEMASK): a set bit ignores that field
_POS_BITS = (mav.POSITION_TARGET_TYPEMASK_X_IGNORE, mav.POSITION_TARGET_TYPEMASK_Y_IGNORE,
             mav.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VEL_BITS = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE, mav.POSITION_TARGET_TYPEMASK_VY_IGNORE,
             mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_ACC_BITS = (mav.POSITION_TARGET_TYPEMASK_AX_IGNORE, mav.POSITION_TARGET_TYPEMASK_AY_IGNORE,
             mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
_FORCE_BIT = mav.POSITION_TARGET_TYPEMASK_FORCE_SET
_YAW_IGNORE = mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
_YAW_RATE_IGNORE = mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# SET_POSITION_TARGET_LOCAL_NED coordinate_frame -> the Setpoint's (pos_frame, vel_frame)
_LOCAL_FRAMES = {
    mav.MAV_FRAME_LOCAL_NED: ("world", "world"),
    mav.MAV_FRAME_LOCAL_OFFSET_NED: ("offset", "world"),
    mav.MAV_FRAME_BODY_NED: ("world", "body"),  # MAVLink: positions as LOCAL_NED, velocities as BODY_FRD
    mav.MAV_FRAME_BODY_OFFSET_NED: ("body", "body"),  # MAVLink: "the same as MAV_FRAME_BODY_FRD"
    mav.MAV_FRAME_BODY_FRD: ("body", "body"),
}
# SET_POSITION_TARGET_GLOBAL_INT coordinate_frame above terrain: refused (the others: _GLOBAL_FRAMES)
_TERRAIN_FRAMES = (mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
_AXES = "xyz"

# how to answer one command once the commander has judged it
Reply = Callable[[Verdict], None]


class CommandQueue:
    """The commander commands decoded in one poll, in order, each with its :data:`Reply`.

    A denial's reason is announced (STATUSTEXT) for every command that has a reply, except those of a
    stream (setpoints: their reply says it, rate-limited); commands pushed without a reply (missions)
    are not answered at all.
    """

    def __init__(self, announce: Callable[[str, int], None]):
        self._announce = announce
        self._commands: list = []
        self._replies: list[Reply | None] = []
        self._stream: list[bool] = []

    def begin(self) -> int:
        """Start a new poll; how many commands of the last one had a reply and got no verdict (a
        stream's setpoints not counted: they carry no ACK)."""
        unanswered = sum(r is not None and not st for r, st in zip(self._replies, self._stream))
        self._commands, self._replies, self._stream = [], [], []
        return unanswered

    def push(self, command, reply: Reply | None, *, stream: bool = False) -> None:
        """Queue ``command``; ``reply`` gets its verdict. ``stream``: one of a setpoint stream, whose
        reply announces its own denials (rate-limited), so the queue does not."""
        self._commands.append(command)
        self._replies.append(reply)
        self._stream.append(stream)

    def commands(self) -> tuple:
        return tuple(self._commands)

    def answer(self, verdicts) -> None:
        """Answer the poll's commands, ``verdicts[i]`` for command i."""
        verdicts = tuple(verdicts)
        if len(verdicts) != len(self._replies):
            raise ValueError(f"answer() needs {len(self._replies)} verdicts, found {len(verdicts)}")
        for reply, stream, v in zip(self._replies, self._stream, verdicts):
            if reply is None:
                continue
            if not v.accepted and v.reason and not stream:
                self._announce(v.reason, mav.MAV_SEVERITY_WARNING)
            reply(v)
        self._replies, self._stream = [], []


class CommandService:
    """Decodes commands into ``queue``; answers link-level ones from ``streams``.

    Parameters
    ----------
    link, queue, streams : the face's link, command queue and telemetry streams (latest telemetry:
        home altitude for takeoff and reposition).
    origin : geodetic origin of the local frame.
    refusal_holdoff_s : least clock time between two STATUSTEXTs of one kind of setpoint refusal [s].
    """

    def __init__(self, link: Transport, queue: CommandQueue, streams: TelemetryStreams, origin: GeoOrigin,
                 refusal_holdoff_s: float = _REFUSAL_HOLDOFF_S):
        self._link, self._queue, self._streams, self._origin = link, queue, streams, origin
        self._holdoff_s = refusal_holdoff_s
        self._said: dict[str, float] = {}  # kind of refusal -> clock time [s] it was last announced

    def handlers(self) -> dict[str, Handler]:
        return {"COMMAND_LONG": self._on_command_long, "COMMAND_INT": self._on_command_int,
                "SET_MODE": self._on_set_mode, "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target,
                "SET_POSITION_TARGET_GLOBAL_INT": self._on_global_target,
                "SET_ATTITUDE_TARGET": self._on_attitude_target}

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
        self._offer(setpoint_from_local_ned(m), now)

    def _on_global_target(self, m, peer: Peer, now: float) -> None:
        tel = self._streams.latest
        self._offer(setpoint_from_global_int(m, self._origin, None if tel is None else tel.home_m), now)

    def _on_attitude_target(self, m, peer: Peer, now: float) -> None:
        """Attitude / body-rate / thrust setpoints are never flown: the certified monitor judges the
        reference (position, velocity, yaw) it tracks, and an attitude loop from outside would bypass it."""
        self._refuse("SET_ATTITUDE_TARGET (attitude control not flown)",
                     "SET_ATTITUDE_TARGET refused: attitude/rate control is not flown (it would bypass the "
                     "certified monitor); send position or velocity setpoints", now)

    def _offer(self, d: "Decoded", now: float) -> None:
        """A decoded setpoint to the commander (a stream: no ACK; a denial said, rate-limited), or its
        refusal counted and said."""
        if d.setpoint is None:
            self._refuse(f"setpoint ({d.why})", d.text, now)
            return
        if d.why:  # flown, with a part left out (the acceleration)
            self._link.counters[f"ignored:setpoint ({d.why})"] += 1
            self._say(f"ignored:{d.why}", d.text, now, mav.MAV_SEVERITY_NOTICE)

        def reply(v: Verdict) -> None:
            if not v.accepted:
                self._link.counters["denied:setpoint"] += 1
                self._say("denied:setpoint", v.reason or "setpoint denied", now)
        self._queue.push(d.setpoint, reply, stream=True)

    def _refuse(self, what: str, text: str, now: float) -> None:
        self._link.counters[f"unsupported:{what}"] += 1
        self._say(what, text, now)

    def _say(self, kind: str, text: str, now: float, severity: int = mav.MAV_SEVERITY_WARNING) -> None:
        """STATUSTEXT ``text``, unless one of this kind went out less than the holdoff ago (counted)."""
        last = self._said.get(kind)
        if last is not None and now - last < self._holdoff_s:
            self._link.counters["refusal_held"] += 1
            return
        self._said[kind] = now
        self._link.announce(text, severity)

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


# --- offboard setpoints: the MAVLink boundary (NED / FRD -> the paper frame) ------------------------
@dataclass(frozen=True)
class Decoded:
    """A SET_POSITION_TARGET_* message decoded: the commander's Setpoint (paper frame), or None when
    refused; ``why`` (a counter's fixed name) and ``text`` (the STATUSTEXT) say why it was refused, or,
    beside a setpoint, what of it is not flown."""
    setpoint: cmd.Setpoint | None
    why: str = ""
    text: str = ""


def _refused(why: str, text: str) -> Decoded:
    return Decoded(None, why, "setpoint refused: " + text)


def setpoint_from_local_ned(m) -> Decoded:
    """SET_POSITION_TARGET_LOCAL_NED (module docstring: frames, type_mask) as a paper-frame Setpoint:
    NED / FRD (x, y, z) -> NWU / FLU (x, -y, -z), yaw and yaw rate negated."""
    frames = _LOCAL_FRAMES.get(m.coordinate_frame)
    if frames is None:
        name = mav.enums["MAV_FRAME"].get(m.coordinate_frame)
        return _refused(f"frame {m.coordinate_frame}",
                        f"frame {name.name if name else m.coordinate_frame} not supported (LOCAL_NED, "
                        "LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD)")
    mask = m.type_mask
    pos_given = np.array([not mask & b for b in _POS_BITS])
    pos = np.array([m.x, m.y, m.z], dtype=float)
    for i in np.flatnonzero(pos_given):  # range checked on the wire's values (offsets included)
        if not abs(pos[i]) <= _MAX_LOCAL_M:  # NaN fails this too
            return _refused("out of range", f"{_AXES[i]} = {pos[i]:g} m not finite or beyond {_MAX_LOCAL_M:g} m")
    return _setpoint(mask, FLIP * pos, pos_given, FLIP * np.array([m.vx, m.vy, m.vz], dtype=float),
                     m.yaw, m.yaw_rate, *frames)


def setpoint_from_global_int(m, origin: GeoOrigin, home_m) -> Decoded:
    """SET_POSITION_TARGET_GLOBAL_INT as a world (NWU) Setpoint through ``origin``: lat/lon [deg 1e7],
    alt AMSL or above ``home_m`` (3,) NWU [m] (None: not known yet, relative altitudes refused);
    velocities NED, yaw and yaw rate as in SET_POSITION_TARGET_LOCAL_NED."""
    frame, mask = m.coordinate_frame, m.type_mask
    if frame in _TERRAIN_FRAMES:
        return _refused("terrain altitude", "terrain altitude frames not supported (no terrain data)")
    if frame not in _GLOBAL_FRAMES:
        name = mav.enums["MAV_FRAME"].get(frame)
        return _refused(f"frame {frame}", f"frame {name.name if name else frame} not supported (GLOBAL_INT, "
                                          "GLOBAL_RELATIVE_ALT_INT)")
    pos_given = np.array([not mask & b for b in _POS_BITS])
    if pos_given[0] != pos_given[1]:
        return _refused("lat/lon pair", "latitude and longitude come together")
    lat, lon, alt = m.lat_int * 1e-7, m.lon_int * 1e-7, float(m.alt)
    pos = np.full(3, np.nan)
    if pos_given[0]:
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return _refused("out of range", f"lat/lon {lat:g}, {lon:g} deg out of range")
        pos[0:2] = origin.to_local(lat, lon, origin.alt_m)[0:2]
    if pos_given[2]:
        if not abs(alt) <= _MAX_LOCAL_M:
            return _refused("out of range", f"alt = {alt:g} m not finite or beyond {_MAX_LOCAL_M:g} m")
        if frame in _RELATIVE_ALT_FRAMES:
            if home_m is None:
                return _refused("no home", "altitude above home before home is known")
            pos[2] = float(home_m[2]) + alt
        else:
            pos[2] = alt - origin.alt_m
    if not np.all(np.abs(pos[pos_given]) <= _MAX_LOCAL_M):
        return _refused("out of range", f"target {np.abs(pos[pos_given]).max():.0f} m from the origin, "
                                        f"beyond {_MAX_LOCAL_M:g} m")
    return _setpoint(mask, pos, pos_given, FLIP * np.array([m.vx, m.vy, m.vz], dtype=float), m.yaw, m.yaw_rate,
                     "world", "world")


def _setpoint(mask: int, pos, pos_given, vel, yaw, yaw_rate, pos_frame: str, vel_frame: str) -> Decoded:
    """The Setpoint of a type_mask and the paper-frame values (3,) each (``pos`` checked and NaN where
    not given; ``vel`` raw), yaw and yaw rate as on the wire (NED, negated here), in the commander's
    frames. The commander rotates a "body" vector as a whole, so a body vector gets no NaN: a missing
    horizontal component of a given pair is 0 (PX4's BODY_NED rule), a vector without a horizontal part
    goes in the frame where that makes no difference ("offset" / "world")."""
    pos_given = np.array(pos_given, dtype=bool)  # (a copy: body pairs fill it in below)
    vel_given = np.array([not mask & b for b in _VEL_BITS])
    acc_given = any(not mask & b for b in _ACC_BITS)
    if acc_given and mask & _FORCE_BIT:
        return _refused("force", "force setpoints not supported")
    for i in np.flatnonzero(vel_given):
        if not abs(vel[i]) <= _MAX_SPEED_M_S:
            return _refused("out of range", f"v{_AXES[i]} = {vel[i]:g} m/s not finite or beyond {_MAX_SPEED_M_S:g}")
    yaw = None if mask & _YAW_IGNORE else float(yaw)
    rate = None if mask & _YAW_RATE_IGNORE else float(yaw_rate)
    if yaw is not None and not abs(yaw) <= _MAX_LOCAL_M:
        return _refused("out of range", f"yaw {yaw:g} rad not finite or beyond {_MAX_LOCAL_M:g}")
    if rate is not None and not abs(rate) <= _MAX_YAW_RATE_RAD_S:
        return _refused("out of range", f"yaw rate {math.degrees(rate):g} deg/s not finite or beyond "
                                        f"{math.degrees(_MAX_YAW_RATE_RAD_S):g} (MC_YAWRATE_MAX)")
    if not pos_given.any() and not vel_given.any():
        if acc_given:
            return _refused("acceleration only", "acceleration setpoints are not flown; send a position or "
                                                 "velocity")
        return _refused("no position or velocity", "no position or velocity given")
    pos = np.where(pos_given, pos, np.nan)
    vel = np.where(vel_given, vel, np.nan)
    if pos_frame == "body" and pos_given[0:2].any():  # a horizontal pair, its missing part 0
        pos[0:2], pos_given[0:2] = np.nan_to_num(pos[0:2], nan=0.0), True
    if vel_frame == "body" and vel_given[0:2].any():
        vel[0:2], vel_given[0:2] = np.nan_to_num(vel[0:2], nan=0.0), True
    for i in range(3):
        if not (pos_given[i] or vel_given[i]):
            return _refused("axis not given", f"{_AXES[i]} has neither a position nor a velocity")
    if pos_frame == "body":
        if not pos_given[0:2].any():
            pos_frame = "offset"  # only z: the heading makes no difference
        elif not pos_given[2]:
            pos[2] = 0.0  # z flies on its velocity (given: checked above), which wins over a position
    if vel_frame == "body":
        if not vel_given[0:2].any():
            vel_frame = "world"  # only vz, or none: the heading makes no difference
        elif not vel_given[2]:
            return _refused("body velocity without vz", "a body-frame velocity needs vz too")
    sp = cmd.Setpoint(tuple(float(v) for v in pos), None if yaw is None else -yaw,
                      None if not vel_given.any() else tuple(float(v) for v in vel),
                      None if rate is None else -rate, pos_frame, vel_frame)
    if acc_given:
        return Decoded(sp, "acceleration", "setpoint acceleration ignored: flown as position/velocity only")
    return Decoded(sp)
