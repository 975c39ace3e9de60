"""Rate-limited telemetry streams: which message is due, at what interval, and the answer to a
request for one message (MAV_CMD_REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL).

Default intervals are PX4's normal-mode UDP rates, roughly (:data:`STREAM_INTERVALS_S`), plus
ODOMETRY at 10 Hz (PX4 streams it on its onboard link, where MAVSDK connects); rates are limited on
the owner's clock, so a fake clock gives exact counts. AUTOPILOT_VERSION and PROTOCOL_VERSION are
sent only when asked for.
"""
from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.gcs.extra_messages import EXTRA_MESSAGES
from rossgc_mav.gcs.telemetry import BUILDERS, NEEDS_NO_TELEMETRY, StreamContext, Telemetry
from rossgc_mav.gcs.transport import Transport

__all__ = ["STREAM_INTERVALS_S", "MESSAGE_NAMES", "TelemetryStreams"]

# default stream intervals [s], in sending order
STREAM_INTERVALS_S = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 1.0, "ATTITUDE": 0.05,
    "ATTITUDE_QUATERNION": 0.1, "LOCAL_POSITION_NED": 0.1, "GLOBAL_POSITION_INT": 0.1,
    "VFR_HUD": 0.25, "HOME_POSITION": 2.0, "MISSION_CURRENT": 1.0, "ESTIMATOR_STATUS": 1.0,
    "GPS_RAW_INT": 1.0, "BATTERY_STATUS": 2.0, "ALTITUDE": 1.0, "ODOMETRY": 0.1, "GPS_GLOBAL_ORIGIN": 10.0,
}
# MAVLink message id -> name, for each message we can build
MESSAGE_NAMES = {msg_id: cls.msgname for msg_id, cls in (*mav.mavlink_map.items(), *EXTRA_MESSAGES.items())
                 if cls.msgname in BUILDERS}
_MIN_INTERVAL_S = 0.01  # cap requested rates at 100 Hz


class TelemetryStreams:
    """The streams of one link.

    Parameters
    ----------
    link : where streams are broadcast and requested messages sent.
    system_id : ours (AUTOPILOT_VERSION).
    origin : geodetic origin of the local frame.
    mission_count : the accepted mission's length now (MISSION_CURRENT; no mission, no stream).
    """

    def __init__(self, link: Transport, system_id: int, origin: GeoOrigin, mission_count: Callable[[], int]):
        self._link, self._system_id, self._origin, self._mission_count = link, system_id, origin, mission_count
        self._intervals: dict[str, float | None] = dict(STREAM_INTERVALS_S)  # None: stream off
        self._due = {name: 0.0 for name in self._intervals}  # clock time [s] each is next sent
        self.latest: Telemetry | None = None  # the last published, None before the first

    def publish(self, tel: Telemetry, now: float) -> None:
        """Remember ``tel`` and broadcast whichever streams are due at clock time ``now`` [s]."""
        self.latest = tel
        for name, interval in self._intervals.items():
            if interval is None or now < self._due[name]:
                continue
            self._due[name] = now + interval
            if (name == "MISSION_CURRENT" and not self._mission_count()) or not _has_data(name, tel):
                continue  # nothing to say yet; the slot passes all the same
            self._link.broadcast(self._build(name, tel))

    def set_interval(self, name: str | None, interval_us: float) -> int:
        """SET_MESSAGE_INTERVAL for stream ``name``: interval [us], 0 the default, < 0 off; a
        MAV_RESULT. The stream is sent at the next publish."""
        if name not in self._intervals:
            return mav.MAV_RESULT_UNSUPPORTED
        self._intervals[name] = (None if interval_us < 0 else STREAM_INTERVALS_S[name] if interval_us == 0
                                 else max(interval_us * 1e-6, _MIN_INTERVAL_S))
        self._due[name] = 0.0
        return mav.MAV_RESULT_ACCEPTED

    def interval_us(self, name: str | None) -> int:
        """GET_MESSAGE_INTERVAL for ``name``: its stream interval [us], -1 while the stream is off, 0
        for a message that is not streamed (sent on request, or unknown), as MESSAGE_INTERVAL says."""
        if name not in self._intervals:
            return 0
        interval = self._intervals[name]
        return -1 if interval is None else int(round(interval * 1e6))

    def request(self, name: str | None, addr) -> int:
        """Send message ``name`` to ``addr`` now; a MAV_RESULT (telemetry needs a first publish)."""
        if name is None:
            return mav.MAV_RESULT_UNSUPPORTED
        if name not in NEEDS_NO_TELEMETRY and (self.latest is None or not _has_data(name, self.latest)):
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        self._link.send(self._build(name, self.latest), addr)
        return mav.MAV_RESULT_ACCEPTED

    def _build(self, name: str, tel: Telemetry | None):
        return BUILDERS[name](self._link.encoder, tel, StreamContext(self._system_id, self._origin,
                                                                     self._mission_count()))


def _has_data(name: str, tel: Telemetry) -> bool:
    """Whether ``tel`` holds what the builder of ``name`` needs."""
    if name == "ESTIMATOR_STATUS":
        return tel.state_std is not None
    if name == "BATTERY_STATUS":
        return tel.battery is not None
    return True
