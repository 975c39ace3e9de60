"""The flight service's MAVLink face towards ground stations and APIs (QGroundControl, MAVProxy,
MAVSDK), shaped like PX4 SITL so that those clients work with their usual settings.

One UDP socket, bound to ``bind`` (loopback by default), sends MAVLink 2 to each target
(default 127.0.0.1:14550 for ground stations and 127.0.0.1:14540 for APIs, as PX4 SITL does)
and to every peer that has sent to it; replies go back to the asker.

We present ourselves as HEARTBEAT type MAV_TYPE_QUADROTOR, autopilot MAV_AUTOPILOT_PX4 (12),
so that MAVSDK and QGroundControl use their PX4 code paths: PX4 custom modes
(custom_mode = main << 16 | sub << 24), PX4 parameter names, COMMAND_ACK for every command.

Per control step the owner calls, in this order:
    commands = face.poll()                    # decoded commander commands (rossgc_mav.flight.commander)
    out = commander.update(t, CommanderInputs(..., commands=commands))
    face.answer(out.verdicts)                 # COMMAND_ACK / PARAM_VALUE / STATUSTEXT reasons
    for text in out.events: face.announce(text)
    face.publish(Telemetry.from_commander(out, state, ...))   # rate-limited streams
``face.last_heard_s`` (its clock) is when a peer last sent us a message: the failsafe's GCS link
age (rossgc_mav.flight.failsafe.policy). Link-level requests (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, parameters,
mission transfer, PING, TIMESYNC) are answered inside ``poll``. Malformed or unsupported input is counted in
``face.counters`` and logged, never raised.

Signing (optional, ``signing=SigningConfig(...)``, rossgc_mav.gcs.signing): every frame we send is
signed; received messages that change what the vehicle does (signing.MUST_BE_SIGNED: commands,
arming included, setpoints, SET_MODE, PARAM_SET, the mission protocol) are dropped unless validly
signed and fresh, counted as ``signing_rejected`` and ``signing_rejected:<verdict>:<TYPE>``; the
first of each kind is announced. Read-only traffic (heartbeats, parameter reads...) is accepted
unsigned. Without ``signing`` nothing is checked (signed frames are read like unsigned ones).

Frames: Telemetry holds the paper frame (world NWU, body FLU); everything sent is NED / FRD
(converted by rossgc_mav.core.frames), positions global via rossgc_mav.core.geodetic.
"""
from __future__ import annotations

import collections
import logging
import math
import socket
import struct
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight import commander as cmd
from rossgc_mav.flight.commander import CommanderOutput
from rossgc_mav.core.frames import FLIP, quat_from_euler, state_to_ned
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN, GeoOrigin
from rossgc_mav.gcs.mission import Completed, MissionError, MissionItem, MissionUpload, RequestItem, SendAck, plan_from_items
from rossgc_mav.gcs.signing import REJECTED, SignatureChecker, SigningConfig, sign_outgoing, signing_timestamp

__all__ = ["Telemetry", "GcsFace", "PX4_MODES", "DEFAULT_TARGETS", "STREAM_INTERVALS_S"]

log = logging.getLogger(__name__)

DEFAULT_TARGETS = (("127.0.0.1", 14550), ("127.0.0.1", 14540))

# commander mode -> PX4 (main mode, sub mode); custom_mode = main << 16 | sub << 24
PX4_MODES = {
    "HOLD": (4, 3),  # AUTO.LOITER
    "TAKEOFF": (4, 2),  # AUTO.TAKEOFF
    "LAND": (4, 6),  # AUTO.LAND
    "MISSION": (4, 4),  # AUTO.MISSION
    "RTL": (4, 5),  # AUTO.RTL
    "OFFBOARD": (6, 0),
}
_MODE_OF_PX4 = {v: k for k, v in PX4_MODES.items()}
_PX4_MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
                   7: "STABILIZED", 8: "RATTITUDE"}

# default stream intervals [s] (PX4's normal-mode UDP rates, roughly); SET_MESSAGE_INTERVAL changes them
STREAM_INTERVALS_S = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "ATTITUDE": 0.05,
    "ATTITUDE_QUATERNION": 0.1, "LOCAL_POSITION_NED": 0.1, "GLOBAL_POSITION_INT": 0.1,
    "VFR_HUD": 0.25, "HOME_POSITION": 2.0, "MISSION_CURRENT": 1.0, "ESTIMATOR_STATUS": 1.0,
}
_ON_REQUEST = ("AUTOPILOT_VERSION",)  # sent only when asked for
_MSG_ID = {name: getattr(mav, f"MAVLINK_MSG_ID_{name}") for name in (*STREAM_INTERVALS_S, *_ON_REQUEST)}
_MSG_NAME = {v: k for k, v in _MSG_ID.items()}
_MIN_INTERVAL_S = 0.01  # cap requested rates at 100 Hz

_S = mav  # MAV_SYS_STATUS_SENSOR bits below
_SENSORS = (_S.MAV_SYS_STATUS_SENSOR_3D_GYRO | _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL | _S.MAV_SYS_STATUS_SENSOR_3D_MAG
            | _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | _S.MAV_SYS_STATUS_SENSOR_GPS | _S.MAV_SYS_STATUS_AHRS)
_PREARM = _S.MAV_SYS_STATUS_PREARM_CHECK
_ESTIMATOR_OK = (mav.ESTIMATOR_ATTITUDE | mav.ESTIMATOR_VELOCITY_HORIZ | mav.ESTIMATOR_VELOCITY_VERT
                 | mav.ESTIMATOR_POS_HORIZ_REL | mav.ESTIMATOR_POS_HORIZ_ABS | mav.ESTIMATOR_POS_VERT_ABS)
_LANDED = {"ON_GROUND": mav.MAV_LANDED_STATE_ON_GROUND, "TAKEOFF": mav.MAV_LANDED_STATE_TAKEOFF,
           "IN_AIR": mav.MAV_LANDED_STATE_IN_AIR, "LANDING": mav.MAV_LANDED_STATE_LANDING}
_CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
_VERSION = (0, 1, 0)  # rossgc-mav version, in AUTOPILOT_VERSION (PX4 encoding, type 255 = release)
_FORCE_MAGIC = 21196  # PX4/MAVLink "force" value of MAV_CMD_COMPONENT_ARM_DISARM param2
_POS_IGNORE = 0b111  # SET_POSITION_TARGET type_mask: x, y, z ignored
_YAW_IGNORE = 1 << 10
_MAX_PEERS = 8
_MAX_LOCAL_M = 100e3  # farthest position target accepted, from the origin [m] (as px4_link's range check)
_MAX_DATAGRAMS_PER_POLL = 256
# MAVLink FTP: NAK opcode, the open/list operations, and error codes
_FTP_NAK, _FTP_FILE_OPS, _FTP_FILE_NOT_FOUND, _FTP_UNKNOWN_COMMAND = 129, (3, 4, 6, 11, 14, 16), 10, 7


@dataclass(frozen=True)
class Telemetry:
    """What the service knows at one control step, paper frame."""
    time_s: float  # since service start [s] (time_boot_ms)
    state: np.ndarray  # (12,) estimate: x y z phi theta psi vx vy vz p q r (NWU / FLU)
    armed: bool
    mode: str  # commander mode (commander.MODES)
    landed_state: str  # commander.LANDED_STATES
    estimator_healthy: bool
    certificate_ok: bool
    home_m: np.ndarray  # (3,) NWU
    state_std: np.ndarray | None = None  # (12,) 1-sigma of the estimate, if known (ESTIMATOR_STATUS)
    battery_voltage_v: float = math.nan  # not measured yet: sent as unknown
    battery_remaining_pct: int = -1
    mission_current: int = -1
    mission_reached: int = -1

    @classmethod
    def from_commander(cls, out: CommanderOutput, state, estimator_healthy: bool, certificate_ok: bool,
                       state_std=None) -> "Telemetry":
        return cls(time_s=out.time_s, state=np.asarray(state, float), armed=out.armed, mode=out.mode,
                   landed_state=out.landed_state, estimator_healthy=estimator_healthy,
                   certificate_ok=certificate_ok, home_m=out.home_m, state_std=state_std,
                   mission_current=out.mission_current,
                   mission_reached=out.mission_reached)


@dataclass(frozen=True)
class _Peer:
    addr: tuple[str, int]
    system_id: int
    component_id: int


@dataclass(frozen=True)
class _Pending:
    """How to answer a command once the commander has judged it."""
    kind: str  # "command" (COMMAND_ACK), "param" (PARAM_VALUE), "quiet" (STATUSTEXT on denial only)
    peer: _Peer
    command_id: int = 0
    param: str = ""


class GcsFace:
    """MAVLink endpoint towards ground stations / APIs. Not thread-safe: use from one loop."""

    def __init__(self, bind: str = "127.0.0.1", port: int = 0, targets=DEFAULT_TARGETS,
                 system_id: int = 1, component_id: int = 1, origin: GeoOrigin = PX4_SITL_ORIGIN,
                 params: dict[str, float] | None = None, clock=time.monotonic,
                 signing: SigningConfig | None = None):
        self.system_id, self.component_id, self.origin = system_id, component_id, origin
        self._clock = clock
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((bind, port))
        self._sock.setblocking(False)
        self.address = self._sock.getsockname()
        self._targets = [tuple(t) for t in targets]
        self._peers: dict[tuple, None] = {}  # insertion-ordered set of addresses that wrote to us
        self._out = mav.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._checker = None if signing is None else SignatureChecker(signing)
        if signing is not None:
            sign_outgoing(self._out, signing)
        self._intervals = dict(STREAM_INTERVALS_S)
        self._due = {name: 0.0 for name in self._intervals}
        self._params = dict(params or cmd.CommanderConfig().params())
        self._tel: Telemetry | None = None
        self._pending: list[_Pending | None] = []
        self._pending_param_value: dict[str, float] = {}
        self._upload = MissionUpload()
        self._mission_items: tuple[MissionItem, ...] = ()
        self._last_reached = -1
        # rx, malformed, not_for_us, command:<id>, request:<msg>, interval:<msg>=<us>, ignored:<type>,
        # unsupported:<what>, unanswered, send_error, signing_rejected[:<verdict>:<type>]: what peers
        # sent and what was dropped
        self.counters = collections.Counter()
        self.gcs_heartbeats: set[tuple[int, int]] = set()  # (system, component) of peers heard
        # clock time [s] of the last message a peer sent us (past the signature check; not our own
        # echo), None before the first: the failsafe's GCS link age is clock() - last_heard_s
        self.last_heard_s: float | None = None

    # --- owner API --------------------------------------------------------------------------------
    def poll(self) -> tuple:
        """Read everything waiting; answer link-level requests; return commander commands.
        Commands of the previous poll that were never answered are dropped (counted)."""
        self.counters["unanswered"] += sum(p is not None for p in self._pending)
        self._pending = []
        commands: list = []
        now = self._clock()
        for _ in range(_MAX_DATAGRAMS_PER_POLL):  # a flood must not stall the control loop
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. ICMP port unreachable surfacing on Linux
                self.counters["socket_error"] += 1
                log.debug("recv error %s", e)
                continue
            self._note_peer(addr)
            for m in self._parse(addr, data):
                if self._checker is not None and not self._signature_ok(m, addr):
                    continue
                try:
                    self._dispatch(m, _Peer(addr, m.get_srcSystem(), m.get_srcComponent()), commands, now)
                except Exception as e:  # a bad field must not stop the service
                    self.counters["malformed"] += 1
                    log.warning("dropped %s from %s: %s", m.get_type(), addr, e)
        for a in self._upload.tick(now):
            self._mission_action(a, commands)
        return tuple(commands)

    def answer(self, verdicts) -> None:
        """Send the replies for the commands of the last ``poll`` (``verdicts[i]`` for command i)."""
        verdicts = tuple(verdicts)
        if len(verdicts) != len(self._pending):
            raise ValueError(f"answer() needs {len(self._pending)} verdicts, found {len(verdicts)}")
        for p, v in zip(self._pending, verdicts):
            if p is None:
                continue
            if not v.accepted and v.reason:
                self.announce(v.reason, mav.MAV_SEVERITY_WARNING)
            if p.kind == "command":
                self._ack(p.command_id, mav.MAV_RESULT_ACCEPTED if v.accepted else mav.MAV_RESULT_DENIED, p.peer)
            elif p.kind == "param":
                if v.accepted:
                    self._params[p.param] = self._pending_param_value[p.param]
                self._send_param(p.param, p.peer.addr)
        self._pending = []

    def publish(self, tel: Telemetry) -> None:
        """Remember ``tel`` and send whichever streams are due (wall-clock rate limits)."""
        self._tel = tel
        now = self._clock()
        for name, interval in self._intervals.items():
            if interval is None or now < self._due[name]:
                continue
            self._due[name] = now + interval
            if (name == "MISSION_CURRENT" and not self._mission_items) or (
                    name == "ESTIMATOR_STATUS" and tel.state_std is None):
                continue
            self._broadcast(self._build(name, tel))
        if tel.mission_reached != self._last_reached:
            self._last_reached = tel.mission_reached
            if tel.mission_reached >= 0:
                self._broadcast(self._out.mission_item_reached_encode(tel.mission_reached))

    def announce(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT to everyone (cut to MAVLink's 50 characters)."""
        self._broadcast(self._out.statustext_encode(severity, text.encode("utf-8", "replace")[:50]))

    def close(self) -> None:
        self._sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def peers(self) -> tuple:
        """Addresses that have sent us something."""
        return tuple(self._peers)

    # --- receiving --------------------------------------------------------------------------------
    def _note_peer(self, addr):
        if addr not in self._peers and len(self._peers) < _MAX_PEERS:
            self._peers[addr] = None
            log.info("GCS/API peer %s:%d", *addr)

    def _parse(self, addr, data: bytes) -> list:
        """Messages of one datagram. A datagram carries whole packets, so each gets a fresh
        parser: a corrupt or truncated one cannot swallow the next datagram's packets."""
        p = mav.MAVLink(None)
        p.robust_parsing = True
        try:
            msgs = p.parse_buffer(data) or []
        except Exception as e:  # pymavlink raises on some corrupt input even when robust
            self.counters["malformed"] += 1
            log.debug("unparsable datagram from %s: %s", addr, e)
            return []
        if p.buf_len() > 0:
            self.counters["malformed"] += 1  # a truncated packet at the end
        good = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.counters["malformed"] += 1
            else:
                self.counters["rx"] += 1
                good.append(m)
        return good

    def _signature_ok(self, m, addr) -> bool:
        verdict = self._checker.judge(m)
        if verdict not in REJECTED:
            return True
        key = f"signing_rejected:{verdict}:{m.get_type()}"
        self.counters["signing_rejected"] += 1
        self.counters[key] += 1
        if self.counters[key] == 1:  # the first of each kind: log and tell the operator
            log.warning("rejected %s %s from %s:%d", verdict, m.get_type(), *addr)
            self.announce(f"rejected {verdict} {m.get_type()}", mav.MAV_SEVERITY_WARNING)
        return False

    def _for_us(self, m) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        return ts in (0, self.system_id) and tc in (0, self.component_id)

    def _dispatch(self, m, peer: _Peer, commands: list, now: float) -> None:
        t = m.get_type()
        if (peer.system_id, peer.component_id) == (self.system_id, self.component_id):
            self.counters["own_echo"] += 1  # our own stream looped back (e.g. a forwarding GCS)
            return
        self.last_heard_s = now
        if t == "HEARTBEAT":
            self.gcs_heartbeats.add((peer.system_id, peer.component_id))
            return
        if not self._for_us(m):
            self.counters["not_for_us"] += 1
            return
        handler = getattr(self, f"_on_{t.lower()}", None)
        if handler is None:
            self.counters[f"ignored:{t}"] += 1
            return
        handler(m, peer, commands, now)

    def _push(self, commands: list, command, pending: _Pending | None) -> None:
        commands.append(command)
        self._pending.append(pending)

    # commands
    def _on_command_long(self, m, peer, commands, now):
        self._command(m.command, [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7],
                      None, peer, commands)

    def _on_command_int(self, m, peer, commands, now):
        self._command(m.command, [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z], m.frame, peer, commands)

    def _command(self, c: int, p: list, frame: int | None, peer, commands) -> None:
        """Decode one COMMAND_LONG (frame None) / COMMAND_INT; link-level ones are answered here."""
        self.counters[f"command:{c}"] += 1
        if c in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                 mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mav.MAV_CMD_GET_HOME_POSITION):
            self._ack(c, self._link_command(c, p, peer), peer)
            return
        decoded = self._decode(c, p, frame)
        if isinstance(decoded, int):  # a MAV_RESULT: not for the commander
            self.counters[f"unsupported:command {c}"] += 1
            self._ack(c, decoded, peer)
            return
        self._push(commands, decoded, _Pending("command", peer, command_id=c))

    def _decode(self, c: int, p: list, frame):
        if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(_finite(p[1], 0.0))) == _FORCE_MAGIC
            if p[0] == 1.0:
                return cmd.Arm(force)
            return cmd.Disarm(force) if p[0] == 0.0 else mav.MAV_RESULT_DENIED
        if c == mav.MAV_CMD_NAV_TAKEOFF:  # param7: altitude AMSL [m]; NaN (MAVSDK/PX4): MIS_TAKEOFF_ALT
            if not math.isfinite(p[6]):
                return cmd.Takeoff(None)
            home_amsl = self.origin.alt_m + (self._tel.home_m[2] if self._tel is not None else 0.0)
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
            self.announce(f"mode {_PX4_MAIN_NAMES.get(main, main)}.{sub} not available", mav.MAV_SEVERITY_WARNING)
            return mav.MAV_RESULT_UNSUPPORTED
        return cmd.SetMode(mode)

    def _decode_reposition(self, p: list, frame):
        """DO_REPOSITION: param4 yaw [deg, NED], x/y lat/lon (deg, or deg 1e7 in COMMAND_INT), z AMSL
        (or relative in a *_RELATIVE_ALT frame)."""
        lat, lon, alt = p[4], p[5], p[6]
        if frame is not None:
            if frame not in (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                             mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                return mav.MAV_RESULT_UNSUPPORTED
            lat, lon = lat * 1e-7, lon * 1e-7
        if not all(math.isfinite(v) for v in (lat, lon, alt)) or self._tel is None \
                or not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return mav.MAV_RESULT_DENIED
        pos = self.origin.to_local(lat, lon, alt)
        if frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            pos[2] = self._tel.home_m[2] + alt
        if not np.abs(pos).max() <= _MAX_LOCAL_M:  # a finite but absurd target would overflow the move
            return mav.MAV_RESULT_DENIED
        yaw = -math.radians(p[3]) if math.isfinite(p[3]) else None
        return cmd.Goto(tuple(map(float, pos)), yaw)

    def _link_command(self, c: int, p: list, peer) -> int:
        if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = _MSG_NAME.get(int(_finite(p[0], -1)))
            self.counters[f"interval:{name or int(_finite(p[0], -1))}={_finite(p[1], 0.0):.0f}us"] += 1
            if name not in self._intervals:
                return mav.MAV_RESULT_UNSUPPORTED
            us = _finite(p[1], 0.0)
            self._intervals[name] = (None if us < 0 else STREAM_INTERVALS_S[name] if us == 0
                                     else max(us * 1e-6, _MIN_INTERVAL_S))
            self._due[name] = 0.0
            return mav.MAV_RESULT_ACCEPTED
        if c == mav.MAV_CMD_REQUEST_MESSAGE:
            name = _MSG_NAME.get(int(_finite(p[0], -1)))
        elif c == mav.MAV_CMD_GET_HOME_POSITION:
            name = "HOME_POSITION"
        else:
            name = "AUTOPILOT_VERSION"
        self.counters[f"request:{name or int(_finite(p[0], -1))}"] += 1
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED
        if self._tel is None and name != "AUTOPILOT_VERSION":
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self._send(self._build(name, self._tel), peer.addr)
        return mav.MAV_RESULT_ACCEPTED

    def _on_set_mode(self, m, peer, commands, now):
        decoded = self._decode_mode(m.base_mode, (m.custom_mode >> 16) & 0xFF, (m.custom_mode >> 24) & 0xFF)
        if isinstance(decoded, int):
            self.counters["unsupported:SET_MODE"] += 1
            return
        self._push(commands, decoded, _Pending("quiet", peer))

    def _on_set_position_target_local_ned(self, m, peer, commands, now):
        if m.coordinate_frame != mav.MAV_FRAME_LOCAL_NED or m.type_mask & _POS_IGNORE:
            self.counters["unsupported:setpoint (only LOCAL_NED positions)"] += 1
            return
        if not all(abs(v) <= _MAX_LOCAL_M for v in (m.x, m.y, m.z)):  # NaN fails this too
            self.counters["unsupported:setpoint (out of range)"] += 1
            return
        yaw = None if m.type_mask & _YAW_IGNORE else -float(m.yaw)
        self._push(commands, cmd.Setpoint((float(m.x), -float(m.y), -float(m.z)), yaw), None)

    # parameters (PX4 names, REAL32)
    def _on_param_request_list(self, m, peer, commands, now):
        for name in self._params:
            self._send_param(name, peer.addr)

    def _on_param_request_read(self, m, peer, commands, now):
        names = list(self._params)
        name = m.param_id if m.param_index < 0 else (names[m.param_index] if m.param_index < len(names) else None)
        if name in self._params:
            self._send_param(name, peer.addr)
        else:
            self.counters["unsupported:param read"] += 1

    def _on_param_set(self, m, peer, commands, now):
        if m.param_id not in self._params:
            self.counters["unsupported:param set"] += 1
            self.announce(f"unknown parameter {m.param_id}", mav.MAV_SEVERITY_WARNING)
            return
        self._pending_param_value[m.param_id] = float(m.param_value)
        self._push(commands, cmd.SetParam(m.param_id, float(m.param_value)), _Pending("param", peer, param=m.param_id))

    # mission protocol
    def _on_mission_count(self, m, peer, commands, now):
        for a in self._upload.start(now, m.count, m.mission_type, peer):
            self._mission_action(a, commands)

    def _on_mission_item_int(self, m, peer, commands, now):
        for a in self._upload.item(now, MissionItem.from_message(m), peer):
            self._mission_action(a, commands)

    _on_mission_item = _on_mission_item_int

    def _on_mission_request_list(self, m, peer, commands, now):
        n = len(self._mission_items) if m.mission_type == mav.MAV_MISSION_TYPE_MISSION else 0
        self._send(self._out.mission_count_encode(peer.system_id, peer.component_id, n, m.mission_type), peer.addr)

    def _on_mission_request_int(self, m, peer, commands, now):
        if m.mission_type != mav.MAV_MISSION_TYPE_MISSION or not 0 <= m.seq < len(self._mission_items):
            self._send(self._out.mission_ack_encode(peer.system_id, peer.component_id,
                                                    mav.MAV_MISSION_INVALID_SEQUENCE, m.mission_type), peer.addr)
            return
        it = self._mission_items[m.seq]
        self._send(self._out.mission_item_int_encode(
            peer.system_id, peer.component_id, it.seq, it.frame, it.command, it.current, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type), peer.addr)

    _on_mission_request = _on_mission_request_int

    def _on_mission_ack(self, m, peer, commands, now):
        pass  # end of a download: nothing to do

    def _on_mission_clear_all(self, m, peer, commands, now):
        if m.mission_type == mav.MAV_MISSION_TYPE_MISSION:
            self._mission_items = ()
            self._push(commands, cmd.MissionCleared(), None)
        self._send(self._out.mission_ack_encode(peer.system_id, peer.component_id, mav.MAV_MISSION_ACCEPTED,
                                                m.mission_type), peer.addr)

    def _mission_action(self, a, commands) -> None:
        p = a.peer
        if isinstance(a, RequestItem):
            self._send(self._out.mission_request_int_encode(p.system_id, p.component_id, a.seq, a.mission_type), p.addr)
        elif isinstance(a, SendAck):
            self._send(self._out.mission_ack_encode(p.system_id, p.component_id, a.result, a.mission_type), p.addr)
        elif isinstance(a, Completed):
            self._mission_completed(a, commands)

    def _mission_completed(self, a: Completed, commands) -> None:
        """The ack was sent already for the protocol; a mission we cannot fly is refused by
        sending a second, negative ack and a STATUSTEXT (QGC/MAVSDK show both)."""
        if a.mission_type != mav.MAV_MISSION_TYPE_MISSION:
            return  # geofence / rally points: accepted and ignored (not implemented)
        home = self._tel.home_m if self._tel is not None else np.zeros(3)
        try:
            plan = plan_from_items(a.items, self.origin, home)
        except MissionError as e:
            self.counters["mission rejected"] += 1
            self.announce(str(e), mav.MAV_SEVERITY_WARNING)
            self._send(self._out.mission_ack_encode(a.peer.system_id, a.peer.component_id, e.result,
                                                    a.mission_type), a.peer.addr)
            return
        self._mission_items = a.items
        self._push(commands, plan if a.items else cmd.MissionCleared(), None)

    # small protocol services
    def _on_ping(self, m, peer, commands, now):
        if m.target_system == 0:  # a request (a reply would name us)
            self._send(self._out.ping_encode(m.time_usec, m.seq, peer.system_id, peer.component_id), peer.addr)

    def _on_timesync(self, m, peer, commands, now):
        if m.tc1 == 0:
            self._send(self._out.timesync_encode(time.monotonic_ns(), m.ts1), peer.addr)

    def _on_file_transfer_protocol(self, m, peer, commands, now):
        """No file system: NAK every MAVLink-FTP request, so that clients (MAVProxy fetches
        parameters over FTP first) fall back to the plain protocols at once."""
        seq, session, opcode = struct.unpack_from("<HBB", bytes(m.payload[:4]))
        error = _FTP_FILE_NOT_FOUND if opcode in _FTP_FILE_OPS else _FTP_UNKNOWN_COMMAND
        reply = struct.pack("<HBBBBBBIB", (seq + 1) & 0xFFFF, session, _FTP_NAK, 1, opcode, 0, 0, 0, error)
        self._send(self._out.file_transfer_protocol_encode(0, peer.system_id, peer.component_id,
                                                           reply.ljust(251, b"\0")), peer.addr)

    # --- sending ----------------------------------------------------------------------------------
    def _pack(self, msg) -> bytes:
        if self._checker is not None:  # signing timestamps follow wall time, not just our frame count
            s = self._out.signing
            s.timestamp = max(s.timestamp, signing_timestamp(time.time()))
        return msg.pack(self._out)

    def _send(self, msg, addr) -> None:
        try:
            self._sock.sendto(self._pack(msg), addr)
        except OSError as e:
            self.counters["send_error"] += 1
            log.debug("send to %s failed: %s", addr, e)

    def _broadcast(self, msg) -> None:
        buf = self._pack(msg)
        for addr in dict.fromkeys([*self._targets, *self._peers]):
            try:
                self._sock.sendto(buf, addr)
            except OSError:
                self.counters["send_error"] += 1

    def _ack(self, command_id: int, result: int, peer: _Peer) -> None:
        self._send(self._out.command_ack_encode(command_id, result, 0, 0, peer.system_id, peer.component_id),
                   peer.addr)

    def _send_param(self, name: str, addr) -> None:
        names = list(self._params)
        self._send(self._out.param_value_encode(name.encode(), self._params[name], mav.MAV_PARAM_TYPE_REAL32,
                                                len(names), names.index(name)), addr)

    def _build(self, name: str, tel: Telemetry):
        o = self._out
        ms = int(tel.time_s * 1000) & 0xFFFFFFFF if tel is not None else 0
        if name == "AUTOPILOT_VERSION":
            major, minor, patch = _VERSION
            sw = major << 24 | minor << 16 | patch << 8 | 255
            return o.autopilot_version_encode(_CAPABILITIES, sw, 0, 0, 0, b"rossgc\0\0", [0] * 8, [0] * 8, 0, 0,
                                              self.system_id)
        pos, euler, vel, rates = state_to_ned(tel.state)
        if name == "HEARTBEAT":
            main, sub = PX4_MODES.get(tel.mode, (4, 3))
            base = (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
                    | mav.MAV_MODE_FLAG_GUIDED_ENABLED | (mav.MAV_MODE_FLAG_AUTO_ENABLED if main == 4 else 0)
                    | (mav.MAV_MODE_FLAG_SAFETY_ARMED if tel.armed else 0))
            status = (mav.MAV_STATE_CRITICAL if tel.armed and not tel.estimator_healthy
                      else mav.MAV_STATE_ACTIVE if tel.armed else mav.MAV_STATE_STANDBY)
            return o.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, main << 16 | sub << 24,
                                      status)
        if name == "SYS_STATUS":
            # sensors healthy iff the estimator is; PREARM_CHECK healthy iff arming would be accepted
            health = (_SENSORS if tel.estimator_healthy else 0) | (
                _PREARM if tel.estimator_healthy and tel.certificate_ok else 0)
            mv = int(tel.battery_voltage_v * 1000) if math.isfinite(tel.battery_voltage_v) else 0xFFFF
            return o.sys_status_encode(_SENSORS | _PREARM, _SENSORS | _PREARM, health, 0, mv, -1,
                                       tel.battery_remaining_pct, 0, 0, 0, 0, 0, 0)
        if name == "EXTENDED_SYS_STATE":
            return o.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, _LANDED[tel.landed_state])
        if name == "ATTITUDE":
            return o.attitude_encode(ms, *map(float, euler), *map(float, rates))
        if name == "ATTITUDE_QUATERNION":
            return o.attitude_quaternion_encode(ms, *map(float, quat_from_euler(*euler)), *map(float, rates))
        if name == "LOCAL_POSITION_NED":
            return o.local_position_ned_encode(ms, *map(float, pos), *map(float, vel))
        if name == "GLOBAL_POSITION_INT":
            lat, lon, alt = self.origin.to_global(tel.state[0:3])
            return o.global_position_int_encode(
                ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                int(round((tel.state[2] - tel.home_m[2]) * 1000)), *(int(round(v * 100)) for v in vel),
                int(round(math.degrees(euler[2]) % 360.0 * 100)) % 36000)
        if name == "VFR_HUD":
            _, _, alt = self.origin.to_global(tel.state[0:3])
            return o.vfr_hud_encode(float(np.hypot(vel[0], vel[1])), float(np.hypot(vel[0], vel[1])),
                                    int(math.degrees(euler[2]) % 360.0), 0, float(alt), float(-vel[2]))
        if name == "HOME_POSITION":
            lat, lon, alt = self.origin.to_global(tel.home_m)
            hx, hy, hz = (float(v) for v in FLIP * np.asarray(tel.home_m))
            return o.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                          hx, hy, hz, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0)
        if name == "ESTIMATOR_STATUS":  # 1-sigma accuracies [m]; the solution flags iff healthy
            flags = _ESTIMATOR_OK if tel.estimator_healthy else 0
            std = np.asarray(tel.state_std, float)
            return o.estimator_status_encode(int(tel.time_s * 1e6), flags, 0, 0, 0, 0, 0, 0,
                                             float(np.hypot(std[0], std[1])), float(std[2]))
        if name == "MISSION_CURRENT":
            state = mav.MISSION_STATE_ACTIVE if tel.mode == "MISSION" else mav.MISSION_STATE_NOT_STARTED
            return o.mission_current_encode(max(tel.mission_current, 0), len(self._mission_items), state)
        raise KeyError(name)


def _finite(v: float, default: float) -> float:
    return float(v) if v is not None and math.isfinite(v) else default
