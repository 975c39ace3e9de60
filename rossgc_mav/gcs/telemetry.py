"""What the vehicle tells ground stations: the :class:`Telemetry` of one control step and one
builder per outgoing message, shaped as PX4 SITL sends them.

We are HEARTBEAT type MAV_TYPE_QUADROTOR, autopilot MAV_AUTOPILOT_PX4 (12), with PX4 custom modes
(custom_mode = main << 16 | sub << 24, :data:`PX4_MODES`), so that MAVSDK and QGroundControl use
their PX4 code paths.

Frames: Telemetry holds the paper frame (world NWU, body FLU); every message is NED / FRD
(converted by rossgc_mav.core.frames), positions global via rossgc_mav.core.geodetic.
Builders are pure: ``builder(encoder, tel, ctx) -> message``, nothing is sent here.

Where PX4 sends a sensor's own reading, we send the estimate's (there is no other source at this
layer): GPS_RAW_INT carries the estimated position and velocity with the estimate's 1-sigma as the
accuracies, a 3D fix while the estimate is healthy, and DOP and satellite count unknown (UINT16_MAX,
UINT8_MAX) since the link does not pass them on; ALTITUDE's monotonic (barometric in PX4) altitude is
the estimated AMSL one. The battery is the face's simulated pack (rossgc_mav.gcs.battery).
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.frames import FLIP, dcm_from_quat, quat_from_euler, state_to_ned
from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight.commander import CommanderOutput
from rossgc_mav.gcs.battery import BatteryState
from rossgc_mav.gcs.battery_failsafe import arm_refusal
from rossgc_mav.gcs.extra_messages import MAVLink_protocol_version_message

__all__ = ["Telemetry", "StreamContext", "PX4_MODES", "Builder", "BUILDERS", "heartbeat", "sys_status", "extended_sys_state",
           "attitude", "attitude_quaternion", "local_position_ned", "global_position_int", "vfr_hud",
           "home_position", "estimator_status", "mission_current", "autopilot_version", "gps_raw_int",
           "battery_status", "odometry", "altitude", "gps_global_origin", "protocol_version", "NEEDS_NO_TELEMETRY"]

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
                 | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                 | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
_VERSION = (0, 1, 0)  # rossgc-mav version, in AUTOPILOT_VERSION (PX4 encoding, type 255 = release)
_BATTERY = mav.MAV_SYS_STATUS_SENSOR_BATTERY
_CHARGE_STATE = {"OK": mav.MAV_BATTERY_CHARGE_STATE_OK, "LOW": mav.MAV_BATTERY_CHARGE_STATE_LOW,
                 "CRITICAL": mav.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                 "EMERGENCY": mav.MAV_BATTERY_CHARGE_STATE_EMERGENCY}
_MAVLINK_VERSIONS = (200, 100, 200)  # PROTOCOL_VERSION: MAVLink 2 now, 1 to 2 understood (100 x major + minor)
_U8_UNKNOWN, _U16_UNKNOWN, _I16_UNKNOWN = 0xFF, 0xFFFF, 0x7FFF
# ODOMETRY covariances: indices of the diagonal in a 6 x 6 upper-right triangle, row-major (21 entries)
_URT = [(i, j) for i in range(6) for j in range(i, 6)]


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
    mission_current: int = -1
    mission_reached: int = -1
    mission_state: str = "NONE"  # commander.MISSION_STATES (MISSION_CURRENT's mission_state)
    mission_reached_now: tuple[int, ...] = ()  # item seqs reached at this step (MISSION_ITEM_REACHED each)
    thrust_N: np.ndarray | None = None  # (n_rotors,) rotor thrusts sent at this step [N] (the step record's
    # control.thrust_N; zeros with the motors off); None: not known, the battery sees the avionics only
    battery: BatteryState | None = None  # None: GcsFace.publish fills in its simulated pack

    @classmethod
    def from_commander(cls, out: CommanderOutput, state, estimator_healthy: bool, certificate_ok: bool,
                       state_std=None, thrust_N=None) -> "Telemetry":
        return cls(time_s=out.time_s, state=np.asarray(state, float), armed=out.armed, mode=out.mode,
                   landed_state=out.landed_state, estimator_healthy=estimator_healthy,
                   certificate_ok=certificate_ok, home_m=out.home_m, state_std=state_std,
                   mission_current=out.mission_current, mission_reached=out.mission_reached,
                   mission_state=out.mission_state, mission_reached_now=out.mission_reached_now,
                   thrust_N=None if thrust_N is None else np.asarray(thrust_N, float))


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
    (MAVSDK's health and is_armable: not on a CRITICAL or EMERGENCY pack, as PX4's battery prearm
    check); the battery [mV, cA, %] (healthy while its charge is not low), or unknown without one."""
    b = tel.battery
    present = _SENSORS | _PREARM | (_BATTERY if b is not None else 0)
    pack_ok = b is None or not arm_refusal(b.warning)
    health = (_SENSORS if tel.estimator_healthy else 0) | (
        _PREARM if tel.estimator_healthy and tel.certificate_ok and pack_ok else 0) | (
        _BATTERY if b is not None and b.warning == "OK" else 0)
    mv, ca, pct = (_U16_UNKNOWN, -1, -1) if b is None else (_millivolts(b), _centiamps(b), b.remaining_pct)
    return o.sys_status_encode(present, present, health, 0, mv, ca, pct, 0, 0, 0, 0, 0, 0)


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


_MISSION_STATE = {"NONE": mav.MISSION_STATE_NO_MISSION, "NOT_STARTED": mav.MISSION_STATE_NOT_STARTED,
                  "ACTIVE": mav.MISSION_STATE_ACTIVE, "PAUSED": mav.MISSION_STATE_PAUSED,
                  "COMPLETE": mav.MISSION_STATE_COMPLETE}


def mission_current(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """The item flown (0 before the first), the mission's length and its state as PX4 reports it: not
    started, active (flown in MISSION, or its landing), paused (another mode took over), complete (all
    items done: MAVSDK's is_mission_finished); no mission: NO_MISSION."""
    state = _MISSION_STATE.get(tel.mission_state, mav.MISSION_STATE_UNKNOWN)
    return o.mission_current_encode(max(tel.mission_current, 0), ctx.mission_count, state)


def gps_raw_int(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """GPS_RAW_INT as PX4 sends it, from the estimate (module docstring): fix type (3D while the
    estimate is healthy, else none), lat/lon [deg 1e7], AMSL altitude [mm] (also as the ellipsoid
    altitude, as PX4 SITL does), ground speed [cm/s], course over ground [cdeg], DOP and satellites
    unknown, the estimate's 1-sigma as position [mm] and speed [mm/s] accuracy (0: unknown)."""
    _, _, vel, _ = state_to_ned(tel.state)
    lat, lon, alt = _global_int(ctx.origin, tel.state[0:3])
    fix = mav.GPS_FIX_TYPE_3D_FIX if tel.estimator_healthy else mav.GPS_FIX_TYPE_NO_FIX
    speed = float(np.hypot(vel[0], vel[1]))
    cog = int(round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 100)) % 36000
    h_acc = v_acc = vel_acc = 0
    if tel.state_std is not None:
        std = np.asarray(tel.state_std, float)
        h_acc, v_acc, vel_acc = (_u32(1000.0 * x) for x in (np.hypot(std[0], std[1]), std[2], np.hypot(std[6], std[7])))
    return o.gps_raw_int_encode(int(tel.time_s * 1e6), fix, lat, lon, alt, _U16_UNKNOWN, _U16_UNKNOWN,
                                min(int(round(speed * 100)), _U16_UNKNOWN - 1), cog, _U8_UNKNOWN, alt,
                                h_acc, v_acc, vel_acc, 0, 0)


def battery_status(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """BATTERY_STATUS as PX4 sends it for a power module (cell voltages unknown: the pack voltage in
    the first slot [mV]), current [cA], charge drawn [mAh] and energy [hJ], remaining [%], the charge
    state by BAT_*_THR. Needs ``tel.battery``."""
    b = tel.battery
    voltages = [_millivolts(b)] + [_U16_UNKNOWN] * 9
    return o.battery_status_encode(0, mav.MAV_BATTERY_FUNCTION_ALL, mav.MAV_BATTERY_TYPE_LIPO, _I16_UNKNOWN,
                                   voltages, _centiamps(b), _i32(b.consumed_mah), _i32(b.energy_j / 100.0),
                                   b.remaining_pct, 0, _CHARGE_STATE[b.warning], [0, 0, 0, 0],
                                   mav.MAV_BATTERY_MODE_UNKNOWN, 0)


def odometry(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """ODOMETRY as PX4 sends its estimate: pose in MAV_FRAME_LOCAL_NED (position [m], quaternion body
    FRD -> NED), twist in MAV_FRAME_BODY_FRD (velocity [m/s] rotated into the body, body rates
    [rad/s]); covariances from the estimate's 1-sigma (velocity's rotated into the body), NaN when
    unknown."""
    pos, euler, vel, rates = state_to_ned(tel.state)
    q = quat_from_euler(*map(float, euler))
    R = dcm_from_quat(q)  # body FRD -> NED
    v_body = R.T @ vel
    if tel.state_std is None or not np.all(np.isfinite(tel.state_std)):  # not known (yet)
        pose_cov = vel_cov = [math.nan] * 21
    else:
        var = np.asarray(tel.state_std, float) ** 2
        pose = np.diag(var[0:6])
        twist = np.zeros((6, 6))
        twist[:3, :3] = R.T @ np.diag(var[6:9]) @ R
        twist[3:, 3:] = np.diag(var[9:12])
        pose_cov, vel_cov = ([float(c[i, j]) for i, j in _URT] for c in (pose, twist))
    return o.odometry_encode(int(tel.time_s * 1e6), mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD,
                             *map(float, pos), [float(x) for x in q], *map(float, v_body), *map(float, rates),
                             pose_cov, vel_cov, 0, mav.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)


def altitude(o: mav.MAVLink, tel: Telemetry, ctx: StreamContext):
    """ALTITUDE [m]: monotonic and AMSL (both the estimate's AMSL altitude), local (up, from the local
    origin), relative (above home); terrain and bottom clearance unknown (NaN), as PX4 without a
    range finder."""
    _, _, alt = ctx.origin.to_global(tel.state[0:3])
    return o.altitude_encode(int(tel.time_s * 1e6), float(alt), float(alt), float(tel.state[2]),
                             float(tel.state[2] - tel.home_m[2]), math.nan, math.nan)


def gps_global_origin(o: mav.MAVLink, tel: Telemetry | None, ctx: StreamContext):
    """The local frame's geodetic origin: lat/lon [deg 1e7], AMSL altitude [mm] (``tel`` may be None)."""
    lat, lon, alt = _global_int(ctx.origin, np.zeros(3))
    return o.gps_global_origin_encode(lat, lon, alt, 0 if tel is None else int(tel.time_s * 1e6))


def protocol_version(o: mav.MAVLink, tel: Telemetry | None, ctx: StreamContext):
    """MAVLink 2 (versions 1 to 2 understood); the spec and library hashes are not known (zeros).
    ``tel`` is not used and may be None."""
    return MAVLink_protocol_version_message(*_MAVLINK_VERSIONS, [0] * 8, [0] * 8)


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
    "AUTOPILOT_VERSION": autopilot_version, "GPS_RAW_INT": gps_raw_int, "BATTERY_STATUS": battery_status,
    "ODOMETRY": odometry, "ALTITUDE": altitude, "GPS_GLOBAL_ORIGIN": gps_global_origin,
    "PROTOCOL_VERSION": protocol_version,
}
# messages a builder makes without a Telemetry (``tel`` None): sent on request before the first publish
NEEDS_NO_TELEMETRY = frozenset({"AUTOPILOT_VERSION", "GPS_GLOBAL_ORIGIN", "PROTOCOL_VERSION"})


def _time_boot_ms(tel: Telemetry) -> int:
    return int(tel.time_s * 1000) & 0xFFFFFFFF  # uint32 wraps after 49.7 days


def _millivolts(b: BatteryState) -> int:
    return min(max(int(round(b.voltage_v * 1000)), 0), _U16_UNKNOWN - 1)


def _centiamps(b: BatteryState) -> int:
    return min(max(int(round(b.current_a * 100)), 0), _I16_UNKNOWN)


def _i32(x: float) -> int:
    return min(max(int(round(x)), 0), 0x7FFFFFFF)


def _u32(x: float) -> int:
    return min(max(int(round(x)), 0), 0xFFFFFFFF) if math.isfinite(x) else 0


def _global_int(origin: GeoOrigin, local_m) -> tuple[int, int, int]:
    """lat, lon [deg 1e7] and AMSL altitude [mm] of a local NWU position [m]."""
    lat, lon, alt = origin.to_global(local_m)
    return int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000))
