"""The flight service's MAVLink face towards ground stations and APIs (QGroundControl, MAVProxy,
MAVSDK), shaped like PX4 SITL so that those clients work with their usual settings.

One UDP socket, bound to ``bind`` (loopback by default), sends MAVLink 2 to each target
(default 127.0.0.1:14550 for ground stations and 127.0.0.1:14540 for APIs, as PX4 SITL does)
and to every peer that has sent to it; replies go back to the asker.

:class:`GcsFace` composes the link and its services, as PX4's mavlink module and MAVSDK do:
    transport.Transport           socket, peers, framing, signing, dispatch by message type
    commands.CommandService       COMMAND_LONG / COMMAND_INT / SET_MODE / setpoints -> commander commands
    parameters.ParameterService   PARAM_*
    mission_service.MissionService  MISSION_* (upload, download, clear, progress)
    services.ProtocolServices     PING, TIMESYNC, MAVLink-FTP
    streams.TelemetryStreams      rate-limited telemetry (telemetry.py builds each message)
    battery.SimulatedBattery      the pack reported in SYS_STATUS / BATTERY_STATUS, loaded by the sent thrusts
    battery_failsafe.BatteryFailsafe  COM_LOW_BAT_ACT: warnings, RTL / LAND, arming refused on a critical pack
    statustext.TransitionLimiter  at most one "NN engaged/disengaged" per 5 s (the latest state wins)

Per control step the owner calls, in this order:
    commands = face.poll()                    # decoded commander commands (rossgc_mav.flight.commander)
    out = commander.update(t, CommanderInputs(..., commands=commands, landing=...))
    face.answer(out.verdicts)                 # COMMAND_ACK / PARAM_VALUE / STATUSTEXT reasons
    for text in out.events: face.announce(text)   # CRITICAL for out.critical_events (a geofence breach)
    face.publish(Telemetry.from_commander(out, state, ..., thrust_N=rec.control.thrust_N))  # streams
``face.last_heard_s`` (its clock) is when a peer last sent us a message: the failsafe's GCS link
age (rossgc_mav.flight.failsafe.policy). Link-level requests (REQUEST_MESSAGE, SET_/GET_MESSAGE_INTERVAL,
REQUEST_PROTOCOL_VERSION, parameters, mission transfer, PING, TIMESYNC) are answered inside ``poll``.
Malformed or unsupported input is counted in ``face.counters`` and logged, never raised.

Battery: each ``publish`` advances the simulated pack to the telemetry's time (the sensor clock) with
the rotor thrusts it carries (``Telemetry.thrust_N``; without them only the avionics load the pack),
unless the telemetry brings a battery reading of its own. The battery failsafe decides on that reading
(rossgc_mav/gcs/battery_failsafe.py): its STATUSTEXT goes out at once, its RTL or LAND goes to the
commander with the commands of the next ``poll`` (first, so that a ground station's command of the same
poll wins), and while the pack is CRITICAL or worse every Arm of a poll is answered DENIED by the face
itself, before the commander sees it. Announcements: long texts go as MAVLink 2
STATUSTEXT chunks; "NN engaged" / "NN disengaged" at most once per ``announce_holdoff_s`` of the
clock (statustext.TransitionLimiter; held ones are counted as ``announce_held``).

Signing (optional, ``signing=SigningConfig(...)``, rossgc_mav.gcs.signing): every frame we send is
signed; received messages that change what the vehicle does (signing.MUST_BE_SIGNED: commands,
arming included, setpoints, SET_MODE, PARAM_SET, the mission protocol) are dropped unless validly
signed and fresh, counted as ``signing_rejected`` and ``signing_rejected:<verdict>:<TYPE>``; the
first of each kind is announced. Read-only traffic (heartbeats, parameter reads...) is accepted
unsigned. Without ``signing`` nothing is checked (signed frames are read like unsigned ones).
"""
from __future__ import annotations

import dataclasses
import functools
import time

from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN, GeoOrigin
from rossgc_mav.flight.commander import Arm, Verdict
from rossgc_mav.gcs.battery import BatteryParams, SimulatedBattery
from rossgc_mav.gcs.battery_failsafe import BatteryDecision, BatteryFailsafe, BatteryInputs, arm_refusal
from rossgc_mav.gcs.commands import CommandQueue, CommandService
from rossgc_mav.gcs.mission_service import MissionService
from rossgc_mav.gcs.parameters import ParameterService
from rossgc_mav.gcs.services import ProtocolServices
from rossgc_mav.gcs.signing import SigningConfig
from rossgc_mav.gcs.statustext import TransitionLimiter
from rossgc_mav.gcs.streams import TelemetryStreams
from rossgc_mav.gcs.telemetry import Telemetry
from rossgc_mav.gcs.transport import Transport

__all__ = ["GcsFace", "DEFAULT_TARGETS"]

DEFAULT_TARGETS = (("127.0.0.1", 14550), ("127.0.0.1", 14540))


class GcsFace:
    """MAVLink endpoint towards ground stations / APIs. Not thread-safe: use from one loop.

    Parameters
    ----------
    bind, port : local address (port 0: any free port; ``address`` tells which).
    targets : (host, port) addresses that get the streams before they have sent anything.
    system_id, component_id : ours.
    origin : geodetic origin of the local frame (global positions, missions, DO_REPOSITION).
    params : PX4-named parameters and values; None: the commander's defaults.
    clock : monotonic time [s] for stream rates, mission retries and ``last_heard_s``.
    signing : see the module docstring; None: no signing.
    battery : the simulated pack (battery.BatteryParams: PX4's BAT_* defaults, 4S 5000 mAh).
    announce_holdoff_s : least clock time between two "NN engaged/disengaged" announcements [s].
    """

    def __init__(self, bind: str = "127.0.0.1", port: int = 0, targets=DEFAULT_TARGETS,
                 system_id: int = 1, component_id: int = 1, origin: GeoOrigin = PX4_SITL_ORIGIN,
                 params: dict[str, float] | None = None, clock=time.monotonic,
                 signing: SigningConfig | None = None, battery: BatteryParams | None = None,
                 announce_holdoff_s: float = 5.0):
        self.system_id, self.component_id, self.origin = system_id, component_id, origin
        self._clock = clock
        self._battery = SimulatedBattery(battery)
        self._battery_failsafe = BatteryFailsafe()
        self._pack_level, self._pack_time_s = "OK", 0.0  # of the last published battery reading
        self._battery_orders: list[BatteryDecision] = []  # decided at publish, to the commander at the next poll
        self._battery_decisions: list[BatteryDecision] = []  # every one so far (at most a handful)
        self._vetoed: dict[int, Verdict] = {}  # index in the last poll's commands -> the face's own denial
        self._limiter = TransitionLimiter(announce_holdoff_s)
        self._link = Transport(bind, port, targets, system_id, component_id, signing)
        self.address = self._link.address
        # rx, malformed, command:<id>, request:<msg>, interval:<msg>=<us>, interval?:<msg>, ignored:<type>,
        # unsupported:<what>, unanswered, send_error, signing_rejected[:<verdict>:<type>], announce_held...:
        # what peers sent and what was dropped or held
        self.counters = self._link.counters
        self.gcs_heartbeats = self._link.gcs_heartbeats  # (system, component) of peers heard
        self._queue = CommandQueue(self._link.announce)
        self._missions = MissionService(self._link, self._queue, origin)
        self._streams = TelemetryStreams(self._link, system_id, origin, self._missions.item_count)
        self._params = ParameterService(self._link, self._queue, params)
        for service in (CommandService(self._link, self._queue, self._streams, origin), self._params,
                        self._missions, ProtocolServices(self._link)):
            self._link.register(service.handlers())

    @property
    def last_heard_s(self) -> float | None:
        """Clock time [s] of the last message a peer sent us (past the signature check; not our own
        echo), None before the first: the failsafe's GCS link age is clock() - last_heard_s."""
        return self._link.last_heard_s

    @property
    def battery_decisions(self) -> tuple[BatteryDecision, ...]:
        """The battery failsafe's decisions so far, in order (each with its telemetry time [s])."""
        return tuple(self._battery_decisions)

    @property
    def peers(self) -> tuple:
        """Addresses that have sent us something."""
        return self._link.peers

    def poll(self) -> tuple:
        """Read everything waiting; answer link-level requests; return commander commands (the battery
        failsafe's first; an Arm refused on a critical pack left out). Commands of the previous poll that
        were never answered are dropped (counted)."""
        self.counters["unanswered"] += self._queue.begin()
        for d in self._battery_orders:
            self._queue.push(d.command, functools.partial(self._on_battery_verdict, d))
        self._battery_orders = []
        now = self._clock()
        self._link.receive(now)
        self._missions.tick(now)
        self._release_announcements(now)
        commands = self._queue.commands()
        why = arm_refusal(self._pack_level)
        self._vetoed = {i: Verdict(False, why) for i, c in enumerate(commands) if why and isinstance(c, Arm)}
        return tuple(c for i, c in enumerate(commands) if i not in self._vetoed)

    def answer(self, verdicts) -> None:
        """Send the replies for the commands of the last ``poll`` (``verdicts[i]`` for command i)."""
        verdicts = list(verdicts)
        for i in sorted(self._vetoed):  # the face's own denials back in their places
            verdicts.insert(i, self._vetoed[i])
        self._vetoed = {}
        self._queue.answer(verdicts)

    def publish(self, tel: Telemetry) -> None:
        """Remember ``tel`` and send whichever streams are due (rate limits on the clock); the
        battery is advanced to ``tel.time_s`` unless ``tel`` has one."""
        if tel.battery is None:
            tel = dataclasses.replace(tel, battery=self._battery.update(tel.time_s, tel.thrust_N))
        self._pack_level, self._pack_time_s = tel.battery.warning, tel.time_s
        self._battery_decided(self._battery_failsafe.update(tel.time_s, BatteryInputs(
            tel.battery.warning, int(self._params.table.value("COM_LOW_BAT_ACT")), tel.armed, tel.mode,
            tel.landed_state == "ON_GROUND")))
        now = self._clock()
        self._streams.publish(tel, now)
        self._missions.publish(tel)
        self._release_announcements(now)

    def announce(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        """STATUSTEXT to everyone (MAVLink 2 chunks when longer than 50 bytes); "NN engaged/disengaged"
        rate-limited (module docstring)."""
        out = self._limiter.offer(text, severity, self._clock())
        if not out:
            self.counters["announce_held"] += 1
        for t, sev in out:
            self._link.announce(t, sev)

    def _battery_decided(self, d: BatteryDecision | None) -> None:
        if d is None:
            return
        self._battery_decisions.append(d)
        self._link.announce(d.text, d.severity)
        if d.command is not None:
            self._battery_orders.append(d)

    def _on_battery_verdict(self, d: BatteryDecision, verdict: Verdict) -> None:
        if not verdict.accepted:  # (the queue announces the reason)
            self._battery_decided(self._battery_failsafe.refused(self._pack_time_s, d))

    def _release_announcements(self, now: float) -> None:
        for t, sev in self._limiter.due(now):
            self._link.announce(t, sev)

    def close(self) -> None:
        self._link.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
