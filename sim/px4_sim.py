"""Simulator side of the PX4 simulator protocol, as jMAVSim ``-udp 14560`` (default) or the
TCP 4560 layout of Gazebo classic / jMAVSim ``-tcp`` speaks it.

The simulator binds a UDP port (127.0.0.1:14560 by default) and waits for the autopilot's
HEARTBEAT. The first sender of a heartbeat becomes the peer; the simulator adopts its system id
(component 51, like jMAVSim) and streams to it:
  HIL_SENSOR at the sensor rate (250 Hz), HIL_GPS at 10 Hz, and HIL_STATE_QUATERNION once asked
  with COMMAND_LONG MAV_CMD_SET_MESSAGE_INTERVAL (511), param1 = 115 (answered with COMMAND_ACK).
It consumes HIL_ACTUATOR_CONTROLS: controls[output] in [0, 1]; armed = MAV_MODE_FLAG_SAFETY_ARMED
(128) in ``mode``; bit 0 of ``flags`` = the autopilot runs lockstep. An actuator message or a
heartbeat without the armed flag zeroes the motors. Streaming stops (and the motors stop) about
3 s after the peer's last heartbeat; a later heartbeat, from any address, starts a new session.
With transport="tcp" the simulator listens (127.0.0.1:4560 in PX4's layout) and the autopilot
connects as the client; closing the connection ends the session like a heartbeat timeout.

Modes:
  lockstep  send HIL_SENSOR for simulated time t, wait for HIL_ACTUATOR_CONTROLS whose time_usec
            is >= t (or 0 = not stamped), advance one sensor period of physics, repeat: as fast as
            the peer answers. The pending HIL_SENSOR is re-sent every 0.5 s while unanswered.
  realtime  physics runs at wall-clock pace (also without a peer); actuator messages apply on
            arrival.
GPS and ground truth for time t go out before HIL_SENSOR for t, so a lockstep peer has them when
it steps. All time_usec are simulated time. Malformed datagrams are counted and dropped.

Delays (sim/profile.py; both zero by default): with ``actuation_delay_s`` a command answering the
sensors of time t starts acting at t + the delay, rounded to sensor periods (jMAVSim: two control
periods), the latest actuator message of each period entering the queue (one without the armed
flag as a zero command); a heartbeat without the armed flag or the session's end stops the motors
at once and drops what is queued. With
``gps_delay_s`` each HIL_GPS describes the state that long before its time_usec, which is its
send time (as jMAVSim stamps it).

First fix (``gps_first_fix_s``, zero by default): no HIL_GPS goes out before that simulated time,
as jMAVSim sends none before its GPS start time (a real receiver needs seconds to its first fix;
jMAVSim's first fix comes after about 9.5 s). The autopilot has only the IMU, baro and
magnetometer until then.
"""
from __future__ import annotations

import collections
import gc
import logging
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.core import geomag
from rossgc_mav.core.actuators import N_CHANNELS
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN, GeoOrigin
from rossgc_mav.links.polling import wait_readable
from rossgc_mav.core.vehicle import Vehicle

from .plant import AlphaSpec, Plant, TruthLog, TruthState
from .profile import IDEAL, SimProfile, sim_streams
from .sensor_errors import SensorDrift, rotate_declination
from .sensors import SensorModel, SensorNoise
from .threaded import ThreadedSim
from .wind import Wind

__all__ = ["Px4Sim", "SimStats", "Transport", "TruthLog", "SIM_COMPONENT_ID"]

log = logging.getLogger(__name__)

SIM_COMPONENT_ID = 51  # jMAVSim's HIL component
MAV_MODE_FLAG_SAFETY_ARMED = 128
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP = 1
RESEND_S = 0.5
_MAX_DATAGRAMS_PER_PUMP = 256
_STREAMS = {mavlink2.MAVLINK_MSG_ID_HIL_GPS: "gps", mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: "state"}
_MOTORS_OFF = [0.0] * N_CHANNELS  # the controls of a disarmed actuator message


@dataclass(frozen=True)
class SimStats:
    """Counters of one simulator (monotonic over its life)."""

    time_s: float  # simulated
    sensor_sent: int
    gps_sent: int
    state_sent: int
    actuator_received: int
    heartbeats: int
    malformed: int  # datagrams (UDP) or byte runs (TCP) that were not valid MAVLink
    foreign: int  # datagrams from an address other than the peer
    lockstep_steps: int  # sensor periods advanced on an actuator reply
    late_periods: int  # real time: periods sent more than one period after they were due (plant fell behind)
    peer: tuple[str, int] | None
    peer_sysid: int | None
    armed: bool
    peer_lockstep: bool  # bit 0 of the last HIL_ACTUATOR_CONTROLS.flags


@dataclass(frozen=True)
class Transport:
    """Where the autopilot reaches the simulator, and how (module docstring).

    ``kind`` "udp": bind ``addr`` and stream to the first heartbeat's sender (jMAVSim ``-udp``);
    "tcp": listen on ``addr`` and serve the client that connects (PX4's 4560 layout). Port 0
    binds a free port (read it back from ``Px4Sim.address``).
    """

    addr: tuple[str, int] = ("127.0.0.1", 14560)
    kind: str = "udp"

    def __post_init__(self):
        if self.kind not in ("udp", "tcp"):
            raise ValueError(f"transport must be udp or tcp, found {self.kind!r}")

    def open(self) -> "_UdpLink | _TcpLink":
        """Bind the socket (and listen, for TCP)."""
        return _UdpLink(self.addr) if self.kind == "udp" else _TcpLink(self.addr)


def _parser() -> mavlink2.MAVLink:
    p = mavlink2.MAVLink(None)
    p.robust_parsing = True  # bad bytes come back as BAD_DATA messages instead of exceptions
    return p


def _parse(parser: mavlink2.MAVLink, data: bytes) -> tuple[list, int]:
    """(good messages, number of bad chunks) of data fed to parser."""
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception as e:  # noqa: BLE001 - pymavlink raises assorted errors on garbage
        log.debug("undecodable bytes: %s", e)
        return [], 1
    good = [m for m in msgs if m.get_type() != "BAD_DATA"]
    return good, len(msgs) - len(good)


class _UdpLink:
    """Bound UDP socket; the peer is the address of the first heartbeat's sender."""

    def __init__(self, addr: tuple[str, int]):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(addr)
        self.sock.setblocking(False)
        self.peer: tuple[str, int] | None = None
        self._parser = _parser()

    def sockets(self) -> list[socket.socket]:
        return [self.sock]

    def read(self, ready: list) -> list[tuple[list, int, tuple[str, int]]]:
        """(good messages, bad chunks, source) per queued datagram."""
        out = []
        for _ in range(_MAX_DATAGRAMS_PER_PUMP):  # bounded: a flood cannot starve the physics
            try:
                data, src = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:  # e.g. ICMP port unreachable from a vanished peer
                log.debug("recv failed: %s", e)
                break
            good, bad = _parse(self._parser, data)
            left = self._parser.buf_len() > 0
            if bad or left:  # a bad datagram cannot poison the next: start the next one afresh
                self._parser = _parser()
            out.append((good, bad + (not good and not bad) + left, src))
        return out

    def write(self, buf: bytes) -> None:
        if self.peer is not None:
            try:
                self.sock.sendto(buf, self.peer)
            except OSError as e:  # peer vanished (ICMP unreachable): keep simulating
                log.debug("send to %s failed: %s", self.peer, e)

    def close(self) -> None:
        self.sock.close()


class _TcpLink:
    """Listening TCP socket (PX4's 4560 layout): the autopilot connects as the client. One
    client at a time; a new connection replaces the old one (an autopilot restart)."""

    def __init__(self, addr: tuple[str, int]):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(addr)
        self.sock.listen(1)
        self.sock.setblocking(False)
        self.conn: socket.socket | None = None
        self.conn_addr: tuple[str, int] | None = None
        self.peer: tuple[str, int] | None = None
        self._parser = _parser()

    def sockets(self) -> list[socket.socket]:
        return [self.sock] + ([self.conn] if self.conn is not None else [])

    def read(self, ready: list) -> list[tuple[list, int, tuple[str, int]]]:
        if self.sock in ready:
            try:
                conn, src = self.sock.accept()
            except OSError as e:
                log.debug("accept failed: %s", e)
            else:
                self._drop()
                conn.settimeout(1.0)  # bounded sendall; recv only runs when select says readable
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.conn, self.conn_addr, self._parser = conn, src, _parser()
                log.info("TCP client %s:%d connected", *src)
                return []
        if self.conn is None or self.conn not in ready:
            return []
        try:
            data = self.conn.recv(65536)
        except OSError as e:
            log.info("TCP client lost: %s", e)
            data = b""
        if not data:
            self._drop()
            return []
        good, bad = _parse(self._parser, data)
        return [(good, bad, self.conn_addr)]

    def write(self, buf: bytes) -> None:
        if self.peer is not None and self.conn is not None:
            try:
                self.conn.sendall(buf)
            except OSError as e:
                log.info("TCP send failed, dropping client: %s", e)
                self._drop()

    def _drop(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.conn = self.conn_addr = self.peer = None

    def close(self) -> None:
        self._drop()
        self.sock.close()


class Px4Sim(ThreadedSim):
    """The built-in SITL: plant + sensors + PX4 simulator protocol on one socket.

    Build it from its parts, ``Px4Sim(plant, sensors, Transport(addr, "udp"), lockstep=...)``,
    or from a vehicle with :meth:`for_vehicle`. Use ``run(duration_s)`` (blocking),
    ``step_once()`` (one sensor period), or ``start_thread()`` / ``stop()``; read ``truth``
    (latest TruthState), ``truth_log()``, ``truth_at(t)`` and ``stats()`` from any thread;
    ``error`` holds what ended a crashed thread. Drive it from one thread at a time (either the
    started thread or your own calls).

    Parameters
    ----------
    plant : Plant
        The physics; advanced ``round(physics rate / sensor_rate_hz)`` steps per sensor period.
    sensors : SensorModel
        Turns the plant's truth into HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION contents.
    transport : Transport
        Socket kind and address.
    lockstep : bool
        True: wait for the autopilot's actuator reply each sensor period; False: real time.
    sensor_rate_hz, gps_rate_hz : float
        HIL_SENSOR and default HIL_GPS rates [Hz].
    heartbeat_timeout_s : float
        Wall time without a peer heartbeat that ends a session [s].
    history_s : float
        Simulated time of truth kept for ``truth_log`` / ``truth_at`` [s].
    spin_s : float
        > 0 busy-polls this long [s] (rossgc_mav/links/polling.py): only when the autopilot is
        another process.
    actuation_delay_s, gps_delay_s : float
        Simulated time [s] between the state a command answers and its first period acting, and
        the age of the state a GPS fix describes (module docstring); rounded to sensor periods.
    gps_first_fix_s : float
        Simulated time [s] of the first HIL_GPS (module docstring); 0: from the start.
    """

    THREAD_NAME = "px4-sim"

    def __init__(self, plant: Plant, sensors: SensorModel, transport: Transport = Transport(), *,
                 lockstep: bool = True, sensor_rate_hz: float = 250.0, gps_rate_hz: float = 10.0,
                 heartbeat_timeout_s: float = 3.0, history_s: float = 600.0, spin_s: float = 0.0,
                 actuation_delay_s: float = 0.0, gps_delay_s: float = 0.0, gps_first_fix_s: float = 0.0):
        self.plant = plant
        self.sensors = sensors
        self.steps_per_sensor = max(1, round(1.0 / plant.dt_s / sensor_rate_hz))
        self.sensor_period_s = self.steps_per_sensor * self.plant.dt_s
        for name, v in (("actuation_delay_s", actuation_delay_s), ("gps_delay_s", gps_delay_s),
                        ("gps_first_fix_s", gps_first_fix_s)):
            if not (np.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0 s, found {v!r}")
        self.actuation_delay_periods = round(actuation_delay_s / self.sensor_period_s)
        self.gps_delay_periods = round(gps_delay_s / self.sensor_period_s)
        self.gps_first_fix_s = float(gps_first_fix_s)  # no HIL_GPS before this simulated time [s]
        # HIL_ACTUATOR_CONTROLS.controls waiting to act, oldest first (None: no new command that
        # period), and the latest command of the period under way
        self._commands: collections.deque[list | None] = collections.deque([None] * self.actuation_delay_periods)
        self._latest: list | None = None
        self.lockstep = lockstep
        # lockstep: busy-poll this long for the reply (rossgc_mav/polling.py); real time: poll
        # through the last spin_s before each period is due
        self.spin_s = spin_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        # seconds between messages of each optional stream; None = not streamed
        self._default_interval_s = {"gps": 1.0 / gps_rate_hz, "state": 1.0 / 50.0}
        self._intervals_s = {"gps": self._default_interval_s["gps"], "state": None}
        self._next_send_s = {"gps": 0.0, "state": 0.0}

        self._link = transport.open()
        self._mav = mavlink2.MAVLink(self._link, srcSystem=1, srcComponent=SIM_COMPONENT_ID)

        self._lock = threading.Lock()
        ThreadedSim.__init__(self)
        self._peer_sysid: int | None = None
        self._last_hb_wall = -np.inf
        self._armed = False
        self._peer_lockstep = False
        self._pending_us: int | None = None  # time_usec of the unanswered HIL_SENSOR (lockstep)
        self._pending_buf = b""
        self._pending_wall = 0.0
        self._answered = False
        self._rt_anchor: tuple[float, float] | None = None  # (wall, sim) for realtime pacing
        self._c = dict(sensor_sent=0, gps_sent=0, state_sent=0, actuator_received=0, heartbeats=0,
                       malformed=0, foreign=0, lockstep_steps=0, late_periods=0)
        self._truth = self.plant.truth()
        # truth at every sensor period, the last history_s simulated seconds
        self._log: collections.deque[TruthState] = collections.deque(
            [self._truth], maxlen=max(1, round(history_s / self.sensor_period_s), self.gps_delay_periods) + 1)

    @classmethod
    def for_vehicle(cls, vehicle: Vehicle, addr: tuple[str, int] = ("127.0.0.1", 14560), *, transport: str = "udp",
                    seed: int | None = None, physics_rate_hz: float = 1000.0, alpha: AlphaSpec = AlphaSpec(),
                    alpha_model: str | None = None, motor_lag: bool = True, ground_z_m: float | None = 0.0,
                    initial_state=None, initial_thrusts_N=None, noise: SensorNoise = SensorNoise(),
                    home: GeoOrigin = PX4_SITL_ORIGIN, earth_field_ned_gauss=None, profile: SimProfile = IDEAL,
                    **options) -> "Px4Sim":
        """Build the plant, the sensors and the transport of one vehicle.

        Parameters
        ----------
        vehicle : Vehicle
            The airframe simulated.
        addr : (str, int)
            Address to bind (UDP) or listen on (TCP); port 0: a free one.
        transport : {"udp", "tcp"}
            See :class:`Transport`.
        seed : int, optional
            Seeds the plant's alpha draws, the sensor noise and each of the profile's random
            effects (independent streams: sim.profile.sim_streams).
        physics_rate_hz, alpha, alpha_model, motor_lag, ground_z_m, initial_state, initial_thrusts_N
            :class:`~sim.plant.Plant` options (rate [Hz], ground height [m] or None for no
            ground, state (12,) in paper frame, motor thrusts (4,) [N]).
        noise, home, earth_field_ned_gauss
            :class:`~sim.sensors.SensorModel` options; field (3,) NED [gauss], None: the World
            Magnetic Model at ``home`` (rossgc_mav/core/geomag.py); the profile's declination
            offset turns either.
        profile : SimProfile
            The imperfections (sim/profile.py): ``IDEAL`` (default) or ``REALISTIC``, or a variant.
        **options
            The simulator's own keyword options (``lockstep``, ``sensor_rate_hz``, ...).

        Returns
        -------
        Px4Sim
            Bound and ready to ``run`` or ``start_thread``.
        """
        rng = sim_streams(seed)
        plant = Plant(vehicle, rate_hz=physics_rate_hz, alpha=alpha, alpha_model=alpha_model, motor_lag=motor_lag,
                      ground_z_m=ground_z_m, initial_state=initial_state, initial_thrusts_N=initial_thrusts_N,
                      rng=rng["plant"], wind=Wind(profile.wind, rng["wind"]) if profile.wind else None,
                      contact=profile.ground_contact)
        field = geomag.earth_field_ned_gauss(home) if earth_field_ned_gauss is None else earth_field_ned_gauss
        offset = profile.magnetic_offset_rad(rng["magnetic"])
        sensors = SensorModel(vehicle.gravity_m_s2, noise=noise, home=home, rng=rng["sensors"],
                              earth_field_ned_gauss=rotate_declination(field, offset) if offset else field,
                              drift=SensorDrift(profile.sensor_errors, rng["sensor_drift"])
                              if profile.sensor_errors else None)
        return cls(plant, sensors, Transport(addr, transport), actuation_delay_s=profile.actuation_delay_s(vehicle),
                   gps_delay_s=profile.gps_delay_s, gps_first_fix_s=profile.gps_first_fix_s, **options)

    # --- public API ---------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); port 0 in the transport binds a free one."""
        return self._link.sock.getsockname()

    def truth_at(self, time_s: float) -> TruthState:
        """Logged truth nearest to simulated time_s (within the kept history)."""
        with self._lock:
            rows = list(self._log)
        i = round((time_s - rows[0].time_s) / self.sensor_period_s)
        return rows[int(np.clip(i, 0, len(rows) - 1))]

    def stats(self) -> SimStats:
        with self._lock:
            c = dict(self._c)
        return SimStats(time_s=self._truth.time_s, peer=self._link.peer, peer_sysid=self._peer_sysid,
                        armed=self._armed, peer_lockstep=self._peer_lockstep, **c)

    def step_once(self, timeout_s: float = 1.0) -> bool:
        """Advance one sensor period. Lockstep: send sensors, wait up to timeout_s (wall) for
        the actuator reply. Realtime: wait until the period is due. False if nothing advanced."""
        deadline = time.monotonic() + timeout_s
        return self._lockstep_step(deadline) if self.lockstep else self._realtime_step(deadline)

    def run(self, duration_s: float | None = None, wall_timeout_s: float | None = None) -> SimStats:
        """Simulate duration_s (None: until stop()) or until wall_timeout_s has passed."""
        end_s = None if duration_s is None else self.plant.time_s + duration_s - 0.5 * self.sensor_period_s
        wall_end = None if wall_timeout_s is None else time.monotonic() + wall_timeout_s
        gc.freeze()  # the start-up heap is never garbage: a full collection of it stalls a period
        while not self._stop.is_set() and (end_s is None or self.plant.time_s < end_s):
            if wall_end is not None and time.monotonic() >= wall_end:
                break
            self.step_once(timeout_s=0.1)
        return self.stats()

    def _close_io(self) -> None:
        self._link.close()

    # --- stepping -----------------------------------------------------------------------------
    def _lockstep_step(self, deadline: float) -> bool:
        while not self._answered:
            now = time.monotonic()
            if not self._peer_alive(now):
                self._pending_us = None
            elif self._pending_us is None:
                self._send_outputs()
            elif now - self._pending_wall > RESEND_S:
                self._link.write(self._pending_buf)
                self._pending_wall = now
            if now >= deadline:
                return False
            self._pump(min(deadline - now, RESEND_S), self.spin_s)
        self._answered = False
        self._pending_us = None
        self._advance()
        with self._lock:
            self._c["lockstep_steps"] += 1
        return True

    def _realtime_step(self, deadline: float) -> bool:
        now = time.monotonic()
        if self._rt_anchor is None or now - self._due_wall() > 0.25:  # start, or fell behind: re-anchor
            self._rt_anchor = (now, self.plant.time_s)
        due = self._due_wall()
        while (now := time.monotonic()) < due:
            if now >= deadline:
                return False
            # sleep, but poll through the last spin_s before the period is due (a wake-up from
            # sleep is late by up to a few hundred us here: samples would bunch up)
            self._pump(max(0.0, min(due, deadline) - now - self.spin_s))
        self._pump(0.0)
        self._advance()
        if time.monotonic() - due > self.sensor_period_s:
            with self._lock:
                self._c["late_periods"] += 1
        if self._peer_alive(time.monotonic()):
            self._send_outputs()
        return True

    def _due_wall(self) -> float:
        wall0, sim0 = self._rt_anchor
        return wall0 + (self.plant.time_s + self.sensor_period_s - sim0)

    def _advance(self) -> None:
        self._commands.append(self._latest)
        self._latest = None
        due = self._commands.popleft()
        if due is not None:
            self.plant.set_controls(due)
        self.plant.advance(self.steps_per_sensor)
        truth = self.plant.truth()
        with self._lock:
            self._truth = truth
            self._log.append(truth)

    def _peer_alive(self, now: float) -> bool:
        if self._link.peer is None:
            if self._peer_sysid is not None:  # the transport lost it (TCP closed)
                self._end_session("connection closed")
            return False
        if now - self._last_hb_wall <= self.heartbeat_timeout_s:
            return True
        self._end_session(f"no heartbeat for {now - self._last_hb_wall:.1f} s")
        return False

    def _end_session(self, why: str) -> None:
        log.warning("autopilot (system %s) gone: %s; streaming stopped, motors off", self._peer_sysid, why)
        self._link.peer = None
        self._peer_sysid = None
        self._pending_us = None
        self._disarm()

    # --- sending ------------------------------------------------------------------------------
    def _send_outputs(self) -> None:
        truth = self._truth
        t_us = round(truth.time_s * 1e6)
        if truth.time_s >= self.gps_first_fix_s - 1e-9 and self._due("gps", truth.time_s):
            self._send_gps(t_us, truth)
        if self._due("state", truth.time_s):
            self._send_state(t_us, truth)
        s = self.sensors.imu(truth)
        msg = self._mav.hil_sensor_encode(
            t_us, *map(float, s.accel_frd_m_s2), *map(float, s.gyro_frd_rad_s), *map(float, s.mag_frd_gauss),
            float(s.abs_pressure_hPa), 0.0, float(s.pressure_alt_m), float(s.temperature_degC), s.fields_updated, 0)
        self._pending_buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        self._link.write(self._pending_buf)
        self._pending_us, self._pending_wall = t_us, time.monotonic()
        with self._lock:
            self._c["sensor_sent"] += 1

    def _due(self, stream: str, time_s: float) -> bool:
        interval = self._intervals_s[stream]
        if interval is None or time_s < self._next_send_s[stream] - 1e-9:
            return False
        late = time_s - self._next_send_s[stream] >= self.sensor_period_s - 1e-9  # e.g. just enabled
        self._next_send_s[stream] = (time_s if late else self._next_send_s[stream]) + interval
        return True

    def _send_gps(self, t_us: int, truth: TruthState) -> None:
        if self.gps_delay_periods:  # the state gps_delay_s ago (or the oldest kept), stamped now
            truth = self._log[-1 - min(self.gps_delay_periods, len(self._log) - 1)]
        g = self.sensors.gps(truth)
        self._mav.send(self._mav.hil_gps_encode(t_us, g.fix_type, g.lat_degE7, g.lon_degE7, g.alt_mm, g.eph_cm,
                                                g.epv_cm, g.vel_cm_s, *g.vel_ned_cm_s, g.cog_cdeg,
                                                g.satellites_visible, 0, 0))
        with self._lock:
            self._c["gps_sent"] += 1

    def _send_state(self, t_us: int, truth: TruthState) -> None:
        g = self.sensors.ground_truth(truth)
        self._mav.send(self._mav.hil_state_quaternion_encode(
            t_us, [float(x) for x in g.quaternion], *map(float, g.rates_frd_rad_s), g.lat_degE7, g.lon_degE7,
            g.alt_mm, *g.vel_ned_cm_s, g.ground_speed_cm_s, g.ground_speed_cm_s, *g.accel_frd_mG))
        with self._lock:
            self._c["state_sent"] += 1

    # --- receiving ----------------------------------------------------------------------------
    def _pump(self, timeout_s: float, spin_s: float = 0.0) -> None:
        """Wait up to timeout_s for input, then handle everything that is queued."""
        ready = wait_readable(self._link.sockets(), timeout_s, spin_s)
        if ready:
            for good, bad, src in self._link.read(ready):
                self._on_input(good, bad, src)

    def _on_input(self, good: list, bad: int, src: tuple[str, int]) -> None:
        if bad:
            with self._lock:
                self._c["malformed"] += bad
        if self._link.peer is None:
            if not any(m.get_type() == "HEARTBEAT" for m in good):
                if good:
                    with self._lock:
                        self._c["foreign"] += 1
                return
            self._link.peer = src
            self._pending_us = None
            log.info("autopilot at %s:%d", *src)
        elif src != self._link.peer:
            with self._lock:
                self._c["foreign"] += 1
            return
        for m in good:
            try:
                self._on_message(m)
            except (ValueError, TypeError) as e:  # a decodable message with unusable content
                log.warning("dropped %s from %s: %s", m.get_type(), src, e)
                with self._lock:
                    self._c["malformed"] += 1

    def _on_message(self, m) -> None:
        kind = m.get_type()
        if kind == "HEARTBEAT":
            self._last_hb_wall = time.monotonic()
            if self._peer_sysid != m.get_srcSystem():
                self._peer_sysid = self._mav.srcSystem = m.get_srcSystem()
            if not m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED:
                self._disarm()
            with self._lock:
                self._c["heartbeats"] += 1
        elif kind == "HIL_ACTUATOR_CONTROLS":
            self._peer_lockstep = bool(m.flags & HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)
            self._armed = bool(m.mode & MAV_MODE_FLAG_SAFETY_ARMED)
            self._latest = m.controls if self._armed else _MOTORS_OFF
            if self._pending_us is not None and (m.time_usec == 0 or m.time_usec >= self._pending_us):
                self._answered = True
            with self._lock:
                self._c["actuator_received"] += 1
        elif kind == "COMMAND_LONG":
            self._on_command(m)

    def _disarm(self) -> None:
        """Motors off now, whatever commands were waiting."""
        self._armed = False
        self._latest = None
        self._commands = collections.deque([None] * self.actuation_delay_periods)
        self.plant.stop_motors()

    def _on_command(self, m) -> None:
        result = mavlink2.MAV_RESULT_UNSUPPORTED
        if m.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            name = _STREAMS.get(int(m.param1))
            result = mavlink2.MAV_RESULT_DENIED
            if name is not None:
                interval_us = m.param2
                if interval_us < 0:
                    self._intervals_s[name] = None
                else:
                    self._intervals_s[name] = interval_us * 1e-6 if interval_us > 0 else self._default_interval_s[name]
                    self._next_send_s[name] = self._truth.time_s
                result = mavlink2.MAV_RESULT_ACCEPTED
        self._mav.send(self._mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
