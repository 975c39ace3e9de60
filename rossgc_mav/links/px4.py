"""Autopilot side of the PX4 simulator protocol (what PX4 itself speaks to jMAVSim / Gazebo):
the only module of the service that touches MAVLink.

Out: HEARTBEAT (armed = MAV_MODE_FLAG_SAFETY_ARMED 128 in base_mode), HIL_ACTUATOR_CONTROLS
(controls[motor.output] = normalised command in [0, 1], mode 128 when armed, flags bit 0 =
lockstep, time_usec = the sensor time it answers), COMMAND_LONG SET_MESSAGE_INTERVAL (511) for
HIL_STATE_QUATERNION (115) when that source is chosen, STATUSTEXT for monitor events.
In: HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION (and ODOMETRY, ATTITUDE, LOCAL_POSITION_NED from
other peers), decoded by :class:`Decoder` into the estimator's frozen measurements in the paper
frame (world NWU z up, body FLU) through rossgc_mav/frames.py.

Nothing here assumes the simulator is ours: motor channels and thrust curve come from the vehicle
file, the geodetic origin (home) is the first valid fix unless given. Malformed, non-finite,
out-of-range or time-reversed messages are counted in ``Decoder.drops`` and dropped (a stream
that restarted is followed after TIME_RESYNC_N samples; a single forged jump ahead is ignored).
A dropped HIL_SENSOR is still handed on, as kind "dropped_imu" with its time: a lockstep
simulator waits for an answer to every sample (the FlightService gives it one).

HIL_STATE_QUATERNION ``alt`` [mm]: AMSL in the MAVLink definition, but jMAVSim sends its local NED
z there. ``state_alt`` says which: "amsl", "ned-z-mm" (altitude AMSL = home altitude - alt, the home
being the simulator's origin: the first fix or --home; a state message waits for a home), or
"auto" (default): decided once, at the first state message that tells them apart, against R = the
latest HIL_GPS altitude, else the home altitude: "amsl" when |alt - R| <= STATE_ALT_TOL_M and
"ned-z-mm" when |home altitude - alt - R| <= STATE_ALT_TOL_M, if exactly one holds (on the ground at
the origin: alt near R, or alt near 0 while R is hundreds of metres AMSL). Until then, and with no
home (or fix) yet, state messages are dropped and counted ("alt convention undecided"); a site
within STATE_ALT_TOL_M of sea level cannot be told apart on the ground: give it explicitly.

Sockets: "udpout:" binds ``bind`` (loopback by default; pymavlink would leave the port to its
first send, on every interface), "udpin:" binds the address it names, "tcp:" is a client (it
listens on nothing). The simulator closing a TCP link sets ``Px4Link.closed`` (no reconnect
attempts: they would block the loop for seconds).

Geodetic -> local: rossgc_mav/geodetic.py (tangent plane at home).
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.flight.messages import GpsMeasurement, ImuMeasurement, StateMeasurement
from rossgc_mav.core.frames import FLIP, dcm_from_quat, euler_from_quat
from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.links.plausibility import ALT_RANGE_M, MAX_ACCEL_M_S2, MAX_GYRO_RAD_S, MAX_MAG_GAUSS, MAX_RANGE_M, MAX_SPEED_M_S
from rossgc_mav.links.polling import wait_readable
from rossgc_mav.core.vehicle import N_STATE

__all__ = ["Decoder", "Px4Link", "Received", "MAV_MODE_FLAG_SAFETY_ARMED", "MAV_MODE_FLAG_HIL_ENABLED",
           "STATE_ALT_MODES", "STATE_ALT_TOL_M"]

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_HIL_ENABLED = 32
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP = 1
_MSG_ID_HIL_STATE_QUATERNION = 115
_MAV_CMD_SET_MESSAGE_INTERVAL = 511
_MAV_TYPE_QUADROTOR = 2
_MAV_AUTOPILOT_GENERIC = 0
_MAV_STATE_ACTIVE = 4
_MAV_FRAME_LOCAL_NED, _MAV_FRAME_BODY_FRD = 1, 12

_FIX_3D = 3
MAX_TIME_S = 2.0 ** 53 * 1e-6  # time_usec beyond 2^53 is not exact as a float (and 285 years of uptime)
TIME_JUMP_S = 1.0  # a forward jump larger than this needs a confirming sample
TIME_RESYNC_N = 10  # consecutive samples that make a step back in time a new timeline
# HIL_SENSOR.fields_updated bits
_MAG_BITS, _PRESSURE_ALT_BIT = 0x1C0, 1 << 11
STATE_ALT_MODES = ("auto", "amsl", "ned-z-mm")  # what HIL_STATE_QUATERNION.alt holds (module docstring)
STATE_ALT_TOL_M = 10.0  # "auto": how close [m] a reading must match one convention (and not the other)

# noise assumed for state messages that carry none [pos m, angle rad, vel m/s, rate rad/s]
_STATE_STD = np.repeat([0.02, 0.005, 0.02, 0.005], 3)


@dataclass(frozen=True)
class Received:
    """One decoded message: kind "imu" | "gps" | "state" | "duplicate_imu" | "dropped_imu" | "other"."""

    kind: str
    data: ImuMeasurement | GpsMeasurement | StateMeasurement | None
    msg: object  # the pymavlink message (for raw logging)
    sample_t_s: float = 0.0  # "dropped_imu": the sample's time [s], which its answer carries


def _finite(*xs) -> bool:
    return all(math.isfinite(x) for x in xs)


class Decoder:
    """MAVLink message -> paper-frame measurement. Pure (no sockets); counts every drop.
    ``state_alt``: one of STATE_ALT_MODES; "auto" becomes the detected one (module docstring)."""

    def __init__(self, home: GeoOrigin | None = None, state_alt: str = "auto"):
        if state_alt not in STATE_ALT_MODES:
            raise ValueError(f"state_alt must be one of {', '.join(STATE_ALT_MODES)}, found {state_alt!r}")
        self.home = home
        self.state_alt = state_alt
        self._gps_alt_m: float | None = None  # altitude AMSL of the latest HIL_GPS fix [m]
        self.drops: dict[str, int] = {}
        self._last_t: dict[str, float] = {}
        self._back: dict[str, tuple[int, float]] = {}  # run of samples behind the last accepted one
        self._ahead: dict[str, float] = {}  # unconfirmed jump ahead

    def count(self, why: str) -> None:
        """Count one dropped message (or datagram) under the reason ``why``."""
        self.drops[why] = self.drops.get(why, 0) + 1

    def _drop(self, why: str) -> Received:
        self.count(why)
        return Received("dropped", None, None)

    def _drop_sample(self, why: str, t_s: float, msg) -> Received:
        """Count a dropped sensor sample of time t_s [s] that a lockstep simulator still waits on."""
        self.count(why)
        return Received("dropped_imu", None, msg, t_s)

    def _time_ok(self, kind: str, t_s: float, allow_equal: bool = False) -> str:
        """"" if t_s moves this stream forward, else why not: "out of range", "duplicate",
        "backwards", "jump ahead". A jump of more than TIME_JUMP_S ahead is taken only once the
        next sample confirms it (one forged future stamp cannot lock the real stream out); a
        stream that went back in time is followed once TIME_RESYNC_N consecutive samples agree
        (the simulator restarted)."""
        if not 0.0 <= t_s <= MAX_TIME_S:
            return "out of range"
        last = self._last_t.get(kind)
        if last is not None:
            if t_s == last and not allow_equal:
                return "duplicate"
            if t_s < last:
                n, prev = self._back.get(kind, (0, -math.inf))
                n = n + 1 if prev < t_s <= prev + TIME_JUMP_S else 1
                if n < TIME_RESYNC_N:
                    self._back[kind] = (n, t_s)
                    return "backwards"
                self.count(f"{kind}: time reset (followed the new timeline)")
            elif t_s > last + TIME_JUMP_S:
                ahead = self._ahead.get(kind)
                if ahead is None or not ahead < t_s <= ahead + TIME_JUMP_S:
                    self._ahead[kind] = t_s
                    return "jump ahead"
        self._last_t[kind] = t_s
        self._back.pop(kind, None)
        self._ahead.pop(kind, None)
        return ""

    def _home_for(self, lat_deg: float, lon_deg: float, alt_m: float) -> GeoOrigin:
        if self.home is None:
            self.home = GeoOrigin(lat_deg, lon_deg, alt_m)
        return self.home

    def decode(self, msg) -> Received:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return self._drop("BAD_DATA")
        fn = _DECODERS.get(kind)
        if fn is None:
            return Received("other", None, msg)
        try:
            return fn(self, msg)
        except (TypeError, ValueError, OverflowError, AttributeError) as e:
            return self._drop(f"{kind}: {type(e).__name__}")

    # --- per message ------------------------------------------------------------------------
    def _hil_sensor(self, m) -> Received:
        acc = (m.xacc, m.yacc, m.zacc)
        gyr = (m.xgyro, m.ygyro, m.zgyro)
        t = m.time_usec * 1e-6
        if not _finite(*acc, *gyr) or max(map(abs, acc)) > MAX_ACCEL_M_S2 or max(map(abs, gyr)) > MAX_GYRO_RAD_S:
            return self._drop_sample("HIL_SENSOR: IMU out of range", t, m)
        why = self._time_ok("imu", t)
        if why == "duplicate":
            return Received("duplicate_imu", None, m)
        if why:
            return self._drop_sample(f"HIL_SENSOR: time {why}", t, m)
        mag = None
        magv = (m.xmag, m.ymag, m.zmag)
        if m.fields_updated & _MAG_BITS and _finite(*magv) and max(map(abs, magv)) <= MAX_MAG_GAUSS:
            mag = FLIP * np.array(magv, dtype=float)
        baro = None
        if m.fields_updated & _PRESSURE_ALT_BIT and _finite(m.pressure_alt) and \
                ALT_RANGE_M[0] < m.pressure_alt < ALT_RANGE_M[1]:
            baro = float(m.pressure_alt)
        return Received("imu", ImuMeasurement(t_s=t, gyro_rad_s=FLIP * np.array(gyr, dtype=float),
                                              specific_force_m_s2=FLIP * np.array(acc, dtype=float),
                                              mag_gauss=mag, baro_alt_m=baro), m)

    def _geodetic(self, lat_e7: int, lon_e7: int, alt: float):
        """Local paper-frame position [m] of lat/lon [1e-7 deg] and alt [m AMSL]; None when out of range."""
        lat, lon = lat_e7 * 1e-7, lon_e7 * 1e-7
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and ALT_RANGE_M[0] < alt < ALT_RANGE_M[1]):
            return None
        pos = self._home_for(lat, lon, alt).to_local(lat, lon, alt)
        return pos if np.abs(pos).max() <= MAX_RANGE_M else None

    def _hil_gps(self, m) -> Received:
        if m.fix_type < _FIX_3D:
            return self._drop("HIL_GPS: no 3D fix")
        vel = FLIP * np.array([m.vn, m.ve, m.vd], dtype=float) * 0.01
        if np.abs(vel).max() > MAX_SPEED_M_S:
            return self._drop("HIL_GPS: velocity out of range")
        pos = self._geodetic(m.lat, m.lon, m.alt * 1e-3)
        if pos is None:
            return self._drop("HIL_GPS: position out of range")
        t = m.time_usec * 1e-6
        why = self._time_ok("gps", t)
        if why:
            return self._drop(f"HIL_GPS: time {why}")
        self._gps_alt_m = m.alt * 1e-3
        # eph/epv: PX4 reads them as metres * 100 (65535 = unknown); floor 0.1 m
        h = 0.01 * m.eph if 0 < m.eph < 65535 else 1.0
        v = 0.01 * m.epv if 0 < m.epv < 65535 else 2.0
        return Received("gps", GpsMeasurement(t_s=t, pos_m=pos, vel_m_s=vel, pos_std_m=(max(h, 0.1), max(v, 0.1))), m)

    def _state(self, kind: str, t: float, pos, quat, vel_ned, rates_frd, m) -> Received:
        q = np.asarray(quat, dtype=float)
        vel = FLIP * np.asarray(vel_ned, dtype=float)
        rates = FLIP * np.asarray(rates_frd, dtype=float)
        if not (np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 0.1):
            return self._drop(f"{kind}: quaternion not unit")
        if not (np.all(np.isfinite(vel)) and np.all(np.isfinite(rates))) or np.abs(vel).max() > MAX_SPEED_M_S \
                or np.abs(rates).max() > MAX_GYRO_RAD_S:
            return self._drop(f"{kind}: velocity or rate out of range")
        why = self._time_ok("state", t)
        if why:
            return self._drop(f"{kind}: time {why}")
        values = np.concatenate([pos, FLIP * euler_from_quat(q), vel, rates])
        return Received("state", StateMeasurement(t_s=t, index=np.arange(N_STATE), values=values, std=_STATE_STD), m)

    def _hil_state_quaternion(self, m) -> Received:
        alt = self._state_altitude(m.alt * 1e-3)
        if alt is None:
            return self._drop("HIL_STATE_QUATERNION: alt convention undecided (waits for a fix or --state-alt)")
        pos = self._geodetic(m.lat, m.lon, alt)
        if pos is None:
            return self._drop("HIL_STATE_QUATERNION: position out of range")
        return self._state("HIL_STATE_QUATERNION", m.time_usec * 1e-6, pos, m.attitude_quaternion,
                           np.array([m.vx, m.vy, m.vz], dtype=float) * 0.01,
                           (m.rollspeed, m.pitchspeed, m.yawspeed), m)

    def _state_altitude(self, alt_m: float) -> float | None:
        """Altitude AMSL [m] of HIL_STATE_QUATERNION.alt read as alt_m [m] under ``state_alt``
        ("auto" decided here when it can be); None while undecided or, for "ned-z-mm", without a home."""
        if self.state_alt == "auto" and self.home is not None:
            ref = self.home.alt_m if self._gps_alt_m is None else self._gps_alt_m
            amsl = abs(alt_m - ref) <= STATE_ALT_TOL_M
            if amsl != (abs(self.home.alt_m - alt_m - ref) <= STATE_ALT_TOL_M):
                self.state_alt = "amsl" if amsl else "ned-z-mm"
        if self.state_alt == "amsl":
            return alt_m
        if self.state_alt == "ned-z-mm" and self.home is not None:
            return self.home.alt_m - alt_m
        return None

    def _odometry(self, m) -> Received:
        if m.frame_id != _MAV_FRAME_LOCAL_NED or m.child_frame_id != _MAV_FRAME_BODY_FRD:
            return self._drop("ODOMETRY: frames other than LOCAL_NED / BODY_FRD")
        ned = np.array([m.x, m.y, m.z], dtype=float)
        if not np.all(np.isfinite(ned)) or np.abs(ned).max() > MAX_RANGE_M:
            return self._drop("ODOMETRY: position out of range")
        # velocity is in the child (body FRD) frame: rotate to NED with the attitude
        q = np.asarray(m.q, dtype=float)
        if not (np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 0.1):
            return self._drop("ODOMETRY: quaternion not unit")
        vel_ned = dcm_from_quat(q / np.linalg.norm(q)) @ np.array([m.vx, m.vy, m.vz], dtype=float)
        return self._state("ODOMETRY", m.time_usec * 1e-6, FLIP * ned, q, vel_ned,
                           (m.rollspeed, m.pitchspeed, m.yawspeed), m)

    def _attitude(self, m) -> Received:
        v = np.array([m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed], dtype=float)
        return self._partial_state("ATTITUDE", "attitude", m, v, (3, 4, 5, 9, 10, 11), 2 * math.pi, MAX_GYRO_RAD_S)

    def _local_position_ned(self, m) -> Received:
        v = np.array([m.x, m.y, m.z, m.vx, m.vy, m.vz], dtype=float)
        return self._partial_state("LOCAL_POSITION_NED", "local_position", m, v, (0, 1, 2, 6, 7, 8), MAX_RANGE_M,
                                   MAX_SPEED_M_S)

    def _partial_state(self, kind: str, stream: str, m, v: np.ndarray, index: tuple, lim_first: float,
                       lim_second: float) -> Received:
        """Six NED/FRD components v (two triples, limited by lim_first / lim_second) of the state
        entries ``index``, stamped by time_boot_ms."""
        if not np.all(np.isfinite(v)) or np.abs(v[:3]).max() > lim_first or np.abs(v[3:]).max() > lim_second:
            return self._drop(f"{kind}: out of range")
        t = m.time_boot_ms * 1e-3
        if self._time_ok(stream, t):
            return self._drop(f"{kind}: time not increasing")
        idx = np.array(index)
        return Received("state", StateMeasurement(t_s=t, index=idx, values=np.tile(FLIP, 2) * v, std=_STATE_STD[idx]),
                        m)


_DECODERS = {"HIL_SENSOR": Decoder._hil_sensor, "HIL_GPS": Decoder._hil_gps,
             "HIL_STATE_QUATERNION": Decoder._hil_state_quaternion, "ODOMETRY": Decoder._odometry,
             "ATTITUDE": Decoder._attitude, "LOCAL_POSITION_NED": Decoder._local_position_ned}


def _datagram_parser() -> mavlink2.MAVLink:
    p = mavlink2.MAVLink(None)
    p.robust_parsing = True
    return p


class Px4Link:
    """MAVLink connection to a simulator speaking the PX4 simulator protocol.

    Parameters
    ----------
    url : pymavlink connection string, e.g. "udpout:127.0.0.1:14560" (the simulator binds 14560).
    lockstep : set bit 0 of HIL_ACTUATOR_CONTROLS.flags.
    home : geodetic origin; None = the first valid fix.
    state_alt : what HIL_STATE_QUATERNION.alt holds, one of STATE_ALT_MODES (module docstring).
    bind : local address of a "udpout:" socket (module docstring: Sockets).
    spin_s : busy-poll window [s] of ``poll`` (rossgc_mav/polling.py): only for a simulator in
        another process, where it saves the CPU wake-up on every lockstep hand-off.
    """

    def __init__(self, url: str, *, lockstep: bool = True, home: GeoOrigin | None = None, state_alt: str = "auto",
                 bind: str = "127.0.0.1", system_id: int = 1, component_id: int = 1, spin_s: float = 0.0):
        os.environ.setdefault("MAVLINK20", "1")  # the simulator protocol needs MAVLink 2 (ODOMETRY, v2 peers)
        from pymavlink import mavutil  # imported here: the env var selects the wire protocol

        self.url = url
        self.decoder = Decoder(home, state_alt)
        self.conn = mavutil.mavlink_connection(url, source_system=system_id, source_component=component_id,
                                               dialect="common")
        self.conn.robust_parsing = True
        self._udp = isinstance(self.conn, mavutil.mavudp)
        self.closed = False  # the simulator closed the (TCP) link
        if self._udp and not self.conn.udp_server:
            self.conn.port.bind((bind, 0))
        elif isinstance(self.conn, mavutil.mavtcp):  # pymavlink would print and try to reconnect
            self.conn.handle_eof = self.conn.handle_disconnect = self._peer_closed
        self._parser = _datagram_parser()
        self.lockstep = lockstep
        self.spin_s = spin_s
        self.armed = False
        self.sent_actuators = 0
        self._last_hb_wall = -math.inf
        self._last_hb_sim: float | None = None
        self._last_controls: tuple | None = None

    # --- receiving ---------------------------------------------------------------------------
    def poll(self, timeout_s: float) -> list[Received]:
        """Wait up to timeout_s [s] for traffic, then decode everything queued ([] once closed)."""
        out = []
        if self.closed or not wait_readable([self.conn.fd], timeout_s, self.spin_s):
            return out
        for msg in self._datagram_messages() if self._udp else self._stream_messages():
            r = self.decoder.decode(msg)
            if r.kind != "dropped":
                out.append(r)
        return out

    def _datagram_messages(self):
        """UDP: each datagram holds whole messages; after a malformed one the parser is replaced
        (a bad datagram cannot swallow the next one)."""
        while True:
            try:
                data = self.conn.recv()
            except OSError as e:  # e.g. ICMP port unreachable: the simulator is not up yet
                self.decoder.count(f"receive: {type(e).__name__}")
                return
            if not data:
                return
            try:
                msgs = self._parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - pymavlink raises assorted errors on garbage
                msgs = None
            good = [m for m in msgs or () if m.get_type() != "BAD_DATA"]
            if msgs is None or self._parser.buf_len() > 0 or len(good) < len(msgs) or not good:
                self.decoder.count("malformed datagram")
                self._parser = _datagram_parser()  # the next datagram starts afresh
            yield from good

    def _stream_messages(self):
        while not self.closed:
            try:
                msg = self.conn.recv_msg()
            except (OSError, ValueError, TypeError) as e:
                self.decoder.count(f"receive: {type(e).__name__}")
                return
            if msg is None:
                return
            yield msg

    def _peer_closed(self) -> None:
        """pymavlink's TCP end-of-stream / reset hook: the simulator went away."""
        self.closed = True

    # --- sending -----------------------------------------------------------------------------
    def heartbeat_if_due(self, sim_time_s: float | None) -> None:
        """HEARTBEAT at 1 Hz of wall time and of simulated time (lockstep runs far faster than real time)."""
        now = time.monotonic()
        sim_due = sim_time_s is not None and (self._last_hb_sim is None or sim_time_s - self._last_hb_sim >= 1.0)
        if now - self._last_hb_wall >= 1.0 or sim_due:
            self.send_heartbeat()
            self._last_hb_wall = now
            if sim_time_s is not None:
                self._last_hb_sim = sim_time_s

    def send_heartbeat(self) -> None:
        mode = MAV_MODE_FLAG_HIL_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.conn.mav.heartbeat_send(_MAV_TYPE_QUADROTOR, _MAV_AUTOPILOT_GENERIC, mode, 0, _MAV_STATE_ACTIVE)

    def send_actuators(self, t_s: float, controls: np.ndarray) -> None:
        """HIL_ACTUATOR_CONTROLS for sensor time t_s [s]; controls (16,) normalised [0, 1]."""
        mode = MAV_MODE_FLAG_HIL_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        flags = HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if self.lockstep else 0
        t_us = min(max(round(t_s * 1e6), 0), 2 ** 64 - 1)  # uint64 field
        self._last_controls = (t_us, [float(c) for c in controls], mode, flags)
        self.conn.mav.hil_actuator_controls_send(*self._last_controls)
        self.sent_actuators += 1

    def resend_actuators(self) -> None:
        """Answer a re-sent HIL_SENSOR (our reply was lost) with the last actuator message."""
        if self._last_controls is not None:
            self.conn.mav.hil_actuator_controls_send(*self._last_controls)

    def request_state_stream(self, rate_hz: float) -> None:
        """SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION (the simulator's ground truth)."""
        self.conn.mav.command_long_send(1, 0, _MAV_CMD_SET_MESSAGE_INTERVAL, 0, _MSG_ID_HIL_STATE_QUATERNION,
                                        1e6 / rate_hz, 0, 0, 0, 0, 0)

    def send_statustext(self, text: str, severity: int) -> None:
        self.conn.mav.statustext_send(severity, text.encode("ascii", "replace")[:50])

    def close(self) -> None:
        self.conn.close()
