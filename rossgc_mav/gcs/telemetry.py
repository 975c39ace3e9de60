"""What the vehicle tells ground stations: the :class:`Telemetry` of one control step and one
builder per outgoing message, shaped as PX4 SITL sends them.

We are HEARTBEAT type MAV_TYPE_QUADROTOR, autopilot MAV_AUTOPILOT_PX4 (12), with PX4 custom modes
(custom_mode = main << 16 | sub << 24, :data:`PX4_MODES`), so that MAVSDK and QGroundControl use
their PX4 code paths.

Frames: Telemetry holds the paper frame (world NWU, body FLU); every message is NED / FRD
(converted by rossgc_mav.core.frames), positions global via rossgc_mav.core.geodetic.
Builders are pure: ``builder(encoder, tel, ctx) -> message``, nothing is sent here.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.frames import FLIP, quat_from_euler, state_to_ned
from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight.commander import CommanderOutput

__all__ = ["Telemetry", "StreamContext", "PX4_MODES", "Builder", "BUILDERS", "heartbeat", "sys_status", "extended_sys_state",
           "attitude", "attitude_quaternion", "local_position_ned", "global_position_int", "vfr_hud",
           "home_position", "estimator_status", "mission_current", "autopilot_version"]

# commander mode -> PX4 (main mode, sub mode); custom_mode = main << 16 | sub << 24
PX4_MODES = {
    "HOLD": (4, 3),  # AUTO.LOITER
    "TAKEOFF": (4, 2),  # AUTO.TAKEOFF
    "LAND": (4, 6),  # AUTO.LAND
    "MISSION": (4, 4),  # AUTO.MISSION
    "RTL": (4, 5),  # AUTO.RTL
    "OFFBOARD": (6, 0),
}

_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
            | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_AHRS)
_PREARM = mav.MAV_SYS_STATUS_PREARM_CHECK
_ESTIMATOR_OK = (mav.ESTIMATOR_ATTITUDE | mav.ESTIMATOR_VELOCITY_HORIZ | mav.ESTIMATOR_VELOCITY_VERT
                 | mav.ESTIMATOR_POS_HORIZ_REL | mav.ESTIMATOR_POS_HORIZ_ABS | mav.ESTIMATOR_POS_VERT_ABS)
_LANDED = {"ON_GROUND": mav.MAV_LANDED_STATE_ON_GROUND, "TAKEOFF": mav.MAV_LANDED_STATE_TAKEOFF,
           "IN_AIR": mav.MAV_LANDED_STATE_IN_AIR, "LANDING": mav.MAV_LANDED_STATE_LANDING}
_CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                 | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
_VERSION = (0, 1, 0)  # rossgc-mav version, in AUTOPILOT_VERSION (PX4 encoding, type 255 = release)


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
class StreamContext:
    """What a builder needs besides the Telemetry."""
    system_id: int  # ours (AUTOPILOT_VERSION uid)
    origin: GeoOrigin  # where local NWU [m] is 0, for global positions
    mission_count: int  # items of the accepted mission (MISSION_CURRENT total)


# --- builders, one per message; ``o`` is the link's pymavlink encoder --------------------------------
def heartbeat(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """Type, PX4 custom mode (an unknown mode reads AUTO.LOITER), armed flag, CRITICAL when armed
    with an unhealthy estimator."""
    main, sub = PX4_MODES.get(tel.mode, PX4_MODES["HOLD"])
    base = (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mav.MAV_MODE_FLAG_GUIDED_ENABLED | (mav.MAV_MODE_FLAG_AUTO_ENABLED if main == 4 else 0)
            | (mav.MAV_MODE_FLAG_SAFETY_ARMED if tel.armed else 0))
    status = (mav.MAV_STATE_CRITICAL if tel.armed and not tel.estimator_healthy
              else mav.MAV_STATE_ACTIVE if tel.armed else mav.MAV_STATE_STANDBY)
    return o.heartbeat_encode(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, main << 16 | sub << 24, status)


def sys_status(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """Sensors healthy iff the estimator is; PREARM_CHECK healthy iff arming would be accepted
    (MAVSDK's health and is_armable); battery [mV, %] or unknown."""
    health = (_SENSORS if tel.estimator_healthy else 0) | (
        _PREARM if tel.estimator_healthy and tel.certificate_ok else 0)
    mv = int(tel.battery_voltage_v * 1000) if math.isfinite(tel.battery_voltage_v) else 0xFFFF
    return o.sys_status_encode(_SENSORS | _PREARM, _SENSORS | _PREARM, health, 0, mv, -1,
                               tel.battery_remaining_pct, 0, 0, 0, 0, 0, 0)


def extended_sys_state(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """The commander's landed state."""
    return o.extended_sys_state_encode(mav.MAV_VTOL_STATE_UNDEFINED, _LANDED[tel.landed_state])


def attitude(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """Roll, pitch, yaw [rad] and body rates [rad/s], NED / FRD."""
    _, euler, _, rates = state_to_ned(tel.state)
    return o.attitude_encode(_time_boot_ms(tel), *map(float, euler), *map(float, rates))


def attitude_quaternion(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """Attitude quaternion (w, x, y, z; body FRD to NED) and body rates [rad/s]."""
    _, euler, _, rates = state_to_ned(tel.state)
    return o.attitude_quaternion_encode(_time_boot_ms(tel), *map(float, quat_from_euler(*euler)),
                                        *map(float, rates))


def local_position_ned(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """Position [m] and velocity [m/s], local NED."""
    pos, _, vel, _ = state_to_ned(tel.state)
    return o.local_position_ned_encode(_time_boot_ms(tel), *map(float, pos), *map(float, vel))


def global_position_int(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """lat/lon [deg 1e7], AMSL and above-home altitude [mm], NED velocity [cm/s], heading [cdeg]."""
    _, euler, vel, _ = state_to_ned(tel.state)
    return o.global_position_int_encode(
        _time_boot_ms(tel), *_global_int(ctx.origin, tel.state[0:3]),
        int(round((tel.state[2] - tel.home_m[2]) * 1000)), *(int(round(v * 100)) for v in vel),
        int(round(math.degrees(euler[2]) % 360.0 * 100)) % 36000)


def vfr_hud(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """Ground speed (also as airspeed) [m/s], heading [deg], AMSL altitude [m], climb rate [m/s]."""
    _, euler, vel, _ = state_to_ned(tel.state)
    _, _, alt = ctx.origin.to_global(tel.state[0:3])
    speed = float(np.hypot(vel[0], vel[1]))
    return o.vfr_hud_encode(speed, speed, int(math.degrees(euler[2]) % 360.0), 0, float(alt), float(-vel[2]))


def home_position(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """Home, global [deg 1e7, mm AMSL] and local NED [m]."""
    hx, hy, hz = (float(v) for v in FLIP * np.asarray(tel.home_m))
    return o.home_position_encode(*_global_int(ctx.origin, tel.home_m), hx, hy, hz, [1.0, 0.0, 0.0, 0.0],
                                  0.0, 0.0, 0.0)


def estimator_status(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """1-sigma horizontal and vertical position accuracy [m]; the solution flags iff healthy.
    Needs ``tel.state_std``."""
    flags = _ESTIMATOR_OK if tel.estimator_healthy else 0
    std = np.asarray(tel.state_std, float)
    return o.estimator_status_encode(int(tel.time_s * 1e6), flags, 0, 0, 0, 0, 0, 0,
                                     float(np.hypot(std[0], std[1])), float(std[2]))


def mission_current(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """The item flown (0 before the first), the mission's length, active iff in MISSION mode."""
    state = mav.MISSION_STATE_ACTIVE if tel.mode == "MISSION" else mav.MISSION_STATE_NOT_STARTED
    return o.mission_current_encode(max(tel.mission_current, 0), ctx.mission_count, state)


def autopilot_version(o: mav.MAVLink, tel: Telemetry | None, ctx: StreamContext):
    """Capabilities and version (sent only when asked for; ``tel`` is not used and may be None)."""
    major, minor, patch = _VERSION
    sw = major << 24 | minor << 16 | patch << 8 | 255
    return o.autopilot_version_encode(_CAPABILITIES, sw, 0, 0, 0, b"rossgc\0\0", [0] * 8, [0] * 8, 0, 0,
                                      ctx.system_id)


Builder = Callable[[mav.MAVLink, Telemetry, StreamContext], mav.MAVLink_message]
BUILDERS: dict[str, Builder] = {
    "HEARTBEAT": heartbeat, "SYS_STATUS": sys_status, "EXTENDED_SYS_STATE": extended_sys_state,
    "ATTITUDE": attitude, "ATTITUDE_QUATERNION": attitude_quaternion, "LOCAL_POSITION_NED": local_position_ned,
    "GLOBAL_POSITION_INT": global_position_int, "VFR_HUD": vfr_hud, "HOME_POSITION": home_position,
    "ESTIMATOR_STATUS": estimator_status, "MISSION_CURRENT": mission_current,
    "AUTOPILOT_VERSION": autopilot_version,
}


def _time_boot_ms(tel: Telemetry) -> int:
    return int(tel.time_s * 1000) & 0xFFFFFFFF  # uint32 wraps after 49.7 days


def _global_int(origin: GeoOrigin, local_m) -> tuple[int, int, int]:
    """lat, lon [deg 1e7] and AMSL altitude [mm] of a local NWU position [m]."""
    lat, lon, alt = origin.to_global(local_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000))
