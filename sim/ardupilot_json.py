"""The built-in SITL as an ArduPilot JSON physics backend (ArduPilot SITL ``--model JSON``): the
same Plant and sensor maths as sim/px4_sim.py, behind ArduPilot's libraries/SITL/SIM_JSON.

The backend binds a UDP port (127.0.0.1:9002 by default) and only answers: each servo packet
``struct.pack('<HHI16H', 18458, frame_rate, frame_count, *pwm)`` (or the 32-channel form, magic
29569) gets one reply to its source address. Per packet:
  new frame_count (greater than the last)  apply the PWM (1000..2000 us -> command 0..1, the
                                           vehicle's thrust curve, channel = motors[].output),
                                           advance the physics 1 / frame_rate [s], reply;
  the same frame_count                     a resend (our reply was lost): reply again, no step;
  a smaller frame_count                    the autopilot restarted: reset the plant to its
                                           initial state and time 0, then step as for a new one.
The physics runs at frame_rate * n Hz, the smallest n with frame_rate * n >= min_physics_rate_hz.
The reply is one compact JSON object framed as "\\n" + json + "\\n" (ArduPilot's reader skips
``"key":`` and expects the value right after it, so no spaces), all in MAVLink/ArduPilot frames
via rossgc_mav/frames.py: ``timestamp`` [s] simulated time, ``imu.gyro`` [rad/s, body FRD],
``imu.accel_body`` [m/s^2 specific force, body FRD], ``position`` [m, NED from the start point],
``velocity`` [m/s, NED], ``quaternion`` [w, x, y, z] body FRD -> NED and ``attitude`` [roll,
pitch, yaw rad] (older ArduPilot builds read only the latter). Malformed packets are counted and
dropped. No sensor noise by default: ArduPilot's SITL adds its own (SIM_ACC_RND, SIM_GYR_RND ...).
The ground is compliant by default (sim/contact.py): touch-down and the ground's reaction reach
``imu.accel_body`` as the plant's velocity change, which ArduPilot's EKF needs to keep its
altitude through a landing; ``contact=None`` is the rigid ground of the ideal plant.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import select
import socket
import threading
from dataclasses import dataclass

import numpy as np

from rossgc_mav.core import frames
from rossgc_mav.links.ardupilot_wire import DEFAULT_PORT, PWM_FULL_US, PWM_OFF_US, encode_reply, unpack_servo
from rossgc_mav.core.vehicle import Vehicle

from .contact import GroundContact
from .plant import AlphaSpec, Plant, TruthState
from .profile import sim_streams
from .sensors import SensorModel, SensorNoise
from .threaded import ThreadedSim
from .wind import Wind, WindSpec

__all__ = ["ArduPilotJsonSim", "JsonSimStats"]

log = logging.getLogger(__name__)

_MAX_DATAGRAMS_PER_PUMP = 256


@dataclass(frozen=True)
class JsonSimStats:
    """Counters of one backend (monotonic over its life; time_s restarts at a reset)."""

    time_s: float  # simulated, since the last reset
    frames: int  # new frames stepped
    resends: int  # repeated frame_count answered without a step
    resets: int  # decreasing frame_count
    missed_frames: int  # gaps in frame_count
    malformed: int  # datagrams that were not a servo packet
    replies: int  # sent (or tried)
    peer: tuple[str, int] | None  # source of the last good packet
    frame_rate_hz: int | None  # of the last packet
    physics_rate_hz: float


class ArduPilotJsonSim(ThreadedSim):
    """Plant + sensors behind ArduPilot's JSON SITL protocol on one UDP socket.

    Use ``run(duration_s)`` (blocking), ``pump(timeout_s)`` (handle what is queued), or
    ``start_thread()`` / ``stop()``; read ``truth``, ``truth_log()`` and ``stats()`` from any
    thread; ``error`` holds what ended a crashed thread. Drive it from one thread at a time.
    ``contact`` and ``wind`` are the plant's ground and air (sim/contact.py, sim/wind.py; the
    wind drawn from its own stream of ``seed``).
    """

    THREAD_NAME = "ardupilot-json"

    def __init__(self, vehicle: Vehicle, addr: tuple[str, int] = ("127.0.0.1", DEFAULT_PORT), *,
                 seed: int | None = None, alpha: AlphaSpec = AlphaSpec(), alpha_model: str | None = None,
                 min_physics_rate_hz: float = 1000.0, motor_lag: bool = True, ground_z_m: float | None = 0.0,
                 initial_state=None, initial_thrusts_N=None, noise: SensorNoise = SensorNoise.none(),
                 history_s: float = 120.0, log_rate_hz: float = 250.0,
                 contact: GroundContact | None = GroundContact(), wind: WindSpec | None = None):
        rng = sim_streams(seed)
        self._plant_kw = dict(alpha=alpha, alpha_model=alpha_model, motor_lag=motor_lag, ground_z_m=ground_z_m,
                              initial_state=initial_state, initial_thrusts_N=initial_thrusts_N, rng=rng["plant"],
                              contact=contact, wind=Wind(wind, rng["wind"]) if wind else None)
        self.vehicle = vehicle
        self.min_physics_rate_hz = min_physics_rate_hz
        self.sensors = SensorModel(vehicle.gravity_m_s2, noise=noise, rng=rng["sensors"])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(addr)
        self.sock.setblocking(False)

        self._lock = threading.Lock()
        ThreadedSim.__init__(self)
        self._frame_rate: int | None = None
        self._steps_per_frame = 1
        self._time0 = 0.0  # simulated time at which the current plant started (frame-rate changes)
        self._last_count: int | None = None
        self._last_reply = b""
        self._peer: tuple[str, int] | None = None
        self._c = dict(frames=0, resends=0, resets=0, missed_frames=0, malformed=0, replies=0)
        self._log_period_s = 1.0 / log_rate_hz
        self._log: collections.deque[TruthState] = collections.deque(maxlen=max(1, round(history_s * log_rate_hz)) + 1)
        self._new_plant(min_physics_rate_hz, None)

    # --- public API ---------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); pass port 0 to the constructor for a free one."""
        return self.sock.getsockname()

    def stats(self) -> JsonSimStats:
        with self._lock:
            c = dict(self._c)
        return JsonSimStats(time_s=self._truth.time_s, peer=self._peer, frame_rate_hz=self._frame_rate,
                            physics_rate_hz=1.0 / self.plant.dt_s, **c)

    def run(self, duration_s: float | None = None) -> JsonSimStats:
        """Answer packets until duration_s of simulated time has passed (None: until stop())."""
        while not self._stop.is_set() and (duration_s is None or self._truth.time_s < duration_s - 1e-9):
            self.pump(0.1)
        return self.stats()

    def pump(self, timeout_s: float) -> None:
        """Wait up to timeout_s [s] for packets, then handle everything queued."""
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout_s))
        except (OSError, ValueError):  # socket closed under us
            return
        for _ in range(_MAX_DATAGRAMS_PER_PUMP if ready else 0):
            try:
                data, src = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # ICMP unreachable from a vanished autopilot
                log.debug("recv failed: %s", e)
                break
            self._on_datagram(data, src)

    def _close_io(self) -> None:
        self.sock.close()

    # --- protocol -----------------------------------------------------------------------------
    def _on_datagram(self, data: bytes, src: tuple[str, int]) -> None:
        try:
            pkt = unpack_servo(data)
        except ValueError as e:
            log.debug("dropped datagram from %s: %s", src, e)
            with self._lock:
                self._c["malformed"] += 1
            return
        self._peer = src
        last = self._last_count
        if last is not None and pkt.frame_count == last:
            with self._lock:
                self._c["resends"] += 1
            if self._last_reply:
                self._reply(self._last_reply, src)
            return
        if last is not None and pkt.frame_count < last:
            log.info("frame_count %d after %d: the autopilot restarted, resetting the plant", pkt.frame_count, last)
            self._reset()
        elif last is not None and pkt.frame_count > last + 1:
            with self._lock:
                self._c["missed_frames"] += pkt.frame_count - last - 1
        self._last_count = pkt.frame_count
        if pkt.frame_rate_hz != self._frame_rate:
            self._set_frame_rate(pkt.frame_rate_hz)
        # 1000..2000 us -> 0..1 per channel (0 us on channels ArduPilot does not drive -> off)
        self.plant.set_controls((np.asarray(pkt.pwm_us, dtype=float) - PWM_OFF_US) / (PWM_FULL_US - PWM_OFF_US))
        self.plant.advance(self._steps_per_frame)
        self._record(self._plant_truth())
        try:
            self._last_reply = encode_reply(self._reply_fields(self._truth))
        except ValueError as e:  # a non-finite state: nothing ArduPilot could use
            log.error("not replying to frame %d: %s", pkt.frame_count, e)
            self._last_reply = b""
            return
        with self._lock:
            self._c["frames"] += 1
        self._reply(self._last_reply, src)

    def _reply(self, buf: bytes, dst: tuple[str, int]) -> None:
        with self._lock:
            self._c["replies"] += 1  # counted first: a reader that has the reply sees the count
        try:
            self.sock.sendto(buf, dst)
        except OSError as e:  # the autopilot went away: it resends when it comes back
            log.debug("send to %s failed: %s", dst, e)

    def _reply_fields(self, truth: TruthState) -> dict:
        pos, euler, vel, _ = frames.state_to_ned(truth.state)
        imu = self.sensors.imu(truth)  # gyro and specific force (FRD) as HIL_SENSOR carries them
        return {"timestamp": truth.time_s,
                "imu": {"gyro": imu.gyro_frd_rad_s.tolist(), "accel_body": imu.accel_frd_m_s2.tolist()},
                "position": pos.tolist(), "velocity": vel.tolist(),
                "quaternion": frames.quat_from_euler(*euler).tolist(), "attitude": euler.tolist()}

    # --- plant --------------------------------------------------------------------------------
    def _new_plant(self, rate_hz: float, keep: TruthState | None) -> None:
        """A plant at rate_hz; from the initial state (keep None) or continuing keep's state."""
        kw = dict(self._plant_kw)
        if keep is not None:
            kw.update(initial_state=keep.state, initial_thrusts_N=keep.thrusts_N)
        self.plant = Plant(self.vehicle, rate_hz=rate_hz, **kw)
        self._record(self._plant_truth())

    def _set_frame_rate(self, frame_rate_hz: int) -> None:
        n = max(1, math.ceil(self.min_physics_rate_hz / frame_rate_hz - 1e-9))
        now = self._truth
        self._time0 = now.time_s
        self._new_plant(frame_rate_hz * n, now)
        self._frame_rate, self._steps_per_frame = frame_rate_hz, n
        log.info("frame rate %d Hz: physics %d Hz, %d step(s) per frame", frame_rate_hz, frame_rate_hz * n, n)

    def _reset(self) -> None:
        with self._lock:
            self._c["resets"] += 1
            self._log.clear()
        self._time0 = 0.0
        self._new_plant(1.0 / self.plant.dt_s, None)

    def _plant_truth(self) -> TruthState:
        t = self.plant.truth()
        return dataclasses.replace(t, time_s=self._time0 + t.time_s) if self._time0 else t

    def _record(self, truth: TruthState) -> None:
        with self._lock:
            self._truth = truth
            if not self._log or truth.time_s - self._log[-1].time_s >= self._log_period_s - 1e-9:
                self._log.append(truth)
