"""ArduPilot side of ArduPilot's JSON SITL interface (libraries/SITL/SIM_JSON): the service flies
a physics backend that speaks it (sim/ardupilot_json.py, or any other JSON backend).

Out, to the backend's UDP port (9002 by default): one servo packet per control step,
``struct.pack('<HHI16H', 18458, frame_rate, frame_count, *pwm)`` (40 bytes): frame_rate [Hz] is
the physics step the backend takes per new frame_count (1 / control rate), pwm [us] is
1000 + 1000 * command (command in [0, 1], the Controller's 16 actuator channels, so the motor
channels are the vehicle file's motors[].output); all channels 1000 (motors off) while disarmed.
In: the backend's reply to the packet's source address, one JSON object per line
(``"\\n" + json + "\\n"``): ``timestamp`` [s], ``imu.gyro`` [rad/s, body FRD], ``imu.accel_body``
[m/s^2 specific force, body FRD], ``position`` [m, NED], ``velocity`` [m/s, NED] and
``quaternion`` [w, x, y, z] (body FRD -> NED; preferred) or ``attitude`` [roll, pitch, yaw rad].
Each reply becomes two :class:`~rossgc_mav.px4_link.Received`: a full "state" measurement (for
the state-message KF, source "state") and then an "imu" sample, whose arrival the FlightService
answers with the next control step; a reply with an already seen timestamp is "duplicate_imu", an
out-of-range or mistimed one "dropped_imu" (answered all the same: the backend waits for a frame).
The backend sends no HIL_SENSOR-style sensor stream (no magnetometer, barometer or GPS), so only
the state estimator (source "state") can fly it.

Lockstep like ArduPilot: the backend steps only on a new frame_count; with no reply for
``resend_s`` (1 s, as ArduPilot does) the last packet is sent again with the same frame_count.
There is no heartbeat in this protocol. Malformed, non-finite, out-of-range or time-reversed
replies are counted in ``decoder.drops`` and dropped. Frames: rossgc_mav/frames.py only.
"""
from __future__ import annotations

import json
import logging
import math
import select
import socket
import time
from dataclasses import dataclass

import numpy as np

from rossgc_mav.core.actuators import N_CHANNELS
from rossgc_mav.flight.messages import ImuMeasurement
from rossgc_mav.core.frames import FLIP, quat_from_euler
from rossgc_mav.links.plausibility import MAX_ACCEL_M_S2, MAX_GYRO_RAD_S, MAX_RANGE_M
from rossgc_mav.links.px4 import Decoder, Received
from rossgc_mav.links.ardupilot_wire import DEFAULT_PORT, PWM_OFF_US, pack_servo, pwm_from_controls

__all__ = ["ArduPilotJsonLink", "JsonDecoder", "JsonReply", "SIM_SCHEME", "parse_sim"]

log = logging.getLogger(__name__)

RESEND_S = 1.0  # ArduPilot resends its frame after about a second without a reply
SIM_SCHEME = "ardupilot-json"  # `rossgc serve --sim ardupilot-json:127.0.0.1:9002`


def parse_sim(text: str) -> tuple[str, int] | None:
    """The backend address of a ``ardupilot-json[:HOST[:PORT]]`` simulator spec (default
    127.0.0.1:9002); None for any other spec (a pymavlink URL); ValueError for a bad one."""
    scheme, _, rest = text.partition(":")
    if scheme != SIM_SCHEME:
        return None
    host, _, port = rest.partition(":")
    try:
        addr = (host or "127.0.0.1", int(port) if port else DEFAULT_PORT)
    except ValueError:
        raise ValueError(f"{text!r}: expected {SIM_SCHEME}:HOST:PORT, e.g. {SIM_SCHEME}:127.0.0.1:9002") from None
    if not 0 < addr[1] < 65536:
        raise ValueError(f"{text!r}: port {addr[1]} out of range")
    return addr


@dataclass(frozen=True)
class JsonReply:
    """One parsed JSON line, kept as ``Received.msg`` (raw logging calls get_type / to_dict)."""

    fields: dict

    def get_type(self) -> str:
        return "ARDUPILOT_JSON"

    def to_dict(self) -> dict:
        return dict(self.fields)


def _vector(obj: dict, key: str, n: int) -> np.ndarray:
    v = obj.get(key)
    if not isinstance(v, list) or len(v) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                         for x in v):
        raise ValueError(f"'{key}' is not {n} numbers")
    a = np.array(v, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"'{key}' is not finite")
    return a


class JsonDecoder(Decoder):
    """JSON reply line -> [state, imu] measurements in the paper frame; counts every drop."""

    def decode_line(self, line: bytes) -> list[Received]:
        try:
            obj = json.loads(line)
        except (ValueError, RecursionError):  # JSONDecodeError, UnicodeDecodeError, absurd nesting
            self.count("JSON: malformed")
            return []
        try:
            if not isinstance(obj, dict):
                raise ValueError("not a JSON object")
            return self._reply(obj)
        except ValueError as e:
            self.count(f"JSON: {e}")
        except OverflowError:  # an integer no float can hold
            self.count("JSON: number out of range")
        return []

    def _reply(self, obj: dict) -> list[Received]:
        t = obj.get("timestamp")
        if not isinstance(t, (int, float)) or isinstance(t, bool) or not math.isfinite(t):
            raise ValueError("'timestamp' is not a finite number")
        imu = obj.get("imu")
        if not isinstance(imu, dict):
            raise ValueError("'imu' is not an object")
        gyro, accel = _vector(imu, "gyro", 3), _vector(imu, "accel_body", 3)
        pos, vel = _vector(obj, "position", 3), _vector(obj, "velocity", 3)
        if "quaternion" in obj:
            q = _vector(obj, "quaternion", 4)
        elif "attitude" in obj:
            q = quat_from_euler(*_vector(obj, "attitude", 3))
        else:
            raise ValueError("neither 'quaternion' nor 'attitude'")
        t, msg = float(t), JsonReply(obj)
        if np.abs(accel).max() > MAX_ACCEL_M_S2 or np.abs(gyro).max() > MAX_GYRO_RAD_S:
            return [self._drop_sample("JSON: IMU out of range", t, msg)]
        if np.abs(pos).max() > MAX_RANGE_M:
            return [self._drop_sample("JSON: position out of range", t, msg)]
        why = self._time_ok("imu", t)
        if why == "duplicate":  # the backend answered a resent frame again
            return [Received("duplicate_imu", None, msg)]
        if why:
            return [self._drop_sample(f"JSON: time {why}", t, msg)]
        out = []
        state = self._state("JSON", t, FLIP * pos, q, vel, gyro, msg)
        if state.kind == "state":  # state first: the control step runs on the imu sample after it
            out.append(state)
        out.append(Received("imu", ImuMeasurement(t_s=t, gyro_rad_s=FLIP * gyro, specific_force_m_s2=FLIP * accel,
                                                  mag_gauss=None, baro_alt_m=None), msg))
        return out


class ArduPilotJsonLink:
    """UDP link to an ArduPilot JSON physics backend, with the interface the FlightService uses.

    Parameters
    ----------
    addr : the backend's (host, port), default ("127.0.0.1", 9002).
    frame_rate_hz : written into every packet: the backend steps 1 / frame_rate_hz [s] per frame,
        so it should be the control rate (one packet per control step).
    resend_s : resend the unanswered packet after this many wall-clock seconds.
    bind : local address of the socket (loopback by default; "0.0.0.0" or an interface's address
        for a backend on another machine).
    """

    lockstep = True  # the backend steps once per new frame: answer every reply
    closed = False  # UDP: the backend cannot close the link

    def __init__(self, addr: tuple[str, int] = ("127.0.0.1", DEFAULT_PORT), *, frame_rate_hz: int = 250,
                 resend_s: float = RESEND_S, bind: str = "127.0.0.1"):
        if not 0 < frame_rate_hz <= 0xFFFF:
            raise ValueError(f"frame rate must be 1..65535 Hz, found {frame_rate_hz}")
        self.addr = addr
        self.frame_rate_hz = int(frame_rate_hz)
        self.resend_s = resend_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind, 0))
        self.sock.setblocking(False)
        self.decoder = JsonDecoder()
        self.armed = False
        self.frame_count = 0
        self.sent_actuators = 0
        self.resends = 0
        self._packet: bytes | None = None
        self._sent_wall = -math.inf

    @property
    def local_address(self) -> tuple[str, int]:
        """Our (host, port): the source address the backend replies to."""
        return self.sock.getsockname()

    # --- receiving ---------------------------------------------------------------------------
    def poll(self, timeout_s: float) -> list[Received]:
        """Wait up to timeout_s [s] for replies, then decode everything queued. Sends the first
        (motors-off) packet when none went out yet, and resends the last one when it is due."""
        self.resend_actuators()
        out: list[Received] = []
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):
            return out
        while ready:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # ICMP port unreachable: the backend is not up (yet)
                self.decoder.count(f"receive: {type(e).__name__}")
                break
            lines = [ln for ln in data.split(b"\n") if ln.strip()]
            if not lines:
                self.decoder.count("JSON: empty datagram")
            for line in lines:
                out += self.decoder.decode_line(line)
        return out

    # --- sending -----------------------------------------------------------------------------
    def send_actuators(self, t_s: float, controls: np.ndarray) -> None:
        """A new frame for the reply stamped t_s [s]: controls (16,) normalised [0, 1] by channel."""
        self.frame_count += 1
        pwm = pwm_from_controls(controls[:N_CHANNELS]) if self.armed else [PWM_OFF_US] * N_CHANNELS
        self._send(pack_servo(self.frame_rate_hz, self.frame_count, pwm))
        self.sent_actuators += 1

    def resend_actuators(self) -> None:
        """Send the last packet again (same frame_count) if it went unanswered for resend_s; the
        first call sends frame 0 with motors off, which makes the backend answer."""
        if self._packet is None:
            self._send(pack_servo(self.frame_rate_hz, self.frame_count, [PWM_OFF_US] * N_CHANNELS))
        elif time.monotonic() - self._sent_wall >= self.resend_s:
            self._send(self._packet)
            self.resends += 1

    def _send(self, packet: bytes) -> None:
        self._packet, self._sent_wall = packet, time.monotonic()
        try:
            self.sock.sendto(packet, self.addr)
        except OSError as e:  # e.g. an earlier ICMP unreachable reported here: retried on resend
            self.decoder.count(f"send: {type(e).__name__}")

    def heartbeat_if_due(self, sim_time_s: float | None) -> None:
        """No heartbeat in the JSON protocol (the backend only steps on servo frames)."""

    def send_heartbeat(self) -> None:
        """No heartbeat in the JSON protocol: disarming takes effect with the next frame."""

    def request_state_stream(self, rate_hz: float) -> None:
        """Every reply carries the full state: nothing to request."""

    def send_statustext(self, text: str, severity: int) -> None:
        """No text channel to the backend: log it."""
        log.log(logging.WARNING if severity <= 4 else logging.INFO, "%s", text)

    def close(self) -> None:
        self.sock.close()
