"""Flight commander: arming, takeoff, land, hold, return, offboard setpoints and missions.

Pure and clock-free: ``Commander.update(t_s, inputs) -> CommanderOutput`` with the time passed
in, so it is tested with a fake clock. Commands arrive as the typed dataclasses below (the GCS
face decodes MAVLink into them); each command gets a :class:`Verdict` in the output, in order.

Frames: every position is paper frame (world NWU, z up) [m], yaw psi [rad] about +z (NWU).
The reference is the (12,) state order x y z phi theta psi vx vy vz p q r; positions and
velocities come from minimum-snap moves (rossgc_mav.core.trajectory.min_snap) or, in missions, from
straight legs with smooth speed ramps (rossgc_mav.flight.mission_runner); velocities zeroed with
``velocity_feedforward=False``; angles other than yaw and body rates are 0 (no attitude feed-forward).

Modes (PX4 names, the GCS face maps them to PX4 custom modes):
    HOLD      hold the position reference (PX4 AUTO.LOITER); the mode while disarmed
    TAKEOFF   climb to home + takeoff altitude, then HOLD           (AUTO.TAKEOFF)
    LAND      descend at land speed until disarmed                  (AUTO.LAND)
    MISSION   fly the uploaded mission items, then HOLD             (AUTO.MISSION)
              (rossgc_mav.flight.mission_runner: how they are flown)
    RTL       climb to RTL_RETURN_ALT, go above home, descend to    (AUTO.RTL)
              RTL_DESCEND_ALT, hover RTL_LAND_DELAY, then LAND
    OFFBOARD  track Setpoint commands; HOLD if they stop            (OFFBOARD)
Arming is refused (with the reason) unless the estimate has converged (healthy for
``arm_converged_s`` with standard deviations below the ``arm_*_std`` limits), the vehicle is still
and the stability certificate is loaded and ok; force-arming does not skip these checks.

Landed or not comes from the land detector (rossgc_mav.flight.land_detector, ``inputs.landing``).
Armed on the ground before a flight, and in LAND, the reference presses down: it descends at land
speed, at most ``land_below_m`` below the estimate, which the land detector reads as a commanded
descent (the motors then idle on the ground, as PX4's). Landed for ``disarm_land_s`` after a flight
(PX4 COM_DISARM_LAND), or for ``auto_disarm_s`` after arming without one (COM_DISARM_PRFLT), disarms.

The failsafe's commands come separately (``inputs.failsafe``, no verdicts): its hold is a
:class:`Pause` (the active takeoff, move, mission, RTL or offboard flight stops where the vehicle
is) and :class:`Resume` flies it on from where the vehicle then is; a user command in between
cancels the pause. A landing is never replaced: during LAND the failsafe's Pause, Hold and RTL
are refused, and the descent goes on (PX4 does not leave a landing for a milder action).

Geofence (rossgc_mav.flight.geofence: the uploaded areas, :class:`FenceUploaded`, with GF_MAX_HOR_DIST and
GF_MAX_VER_DIST): gotos outside it are refused, and so are the start of a mission with a position outside
(PX4's feasibility check) and arming outside its areas while GF_ACTION is not 0. Armed in the air, a
breach's onset is announced ("geofence breached: ...") and GF_ACTION taken once (hold, return, land,
terminate: motors off); back inside for a second re-arms it. ``fence_breach`` says what is breached now.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from rossgc_mav.core.frames import wrap_pi
from rossgc_mav.core.trajectory import Trajectory, min_snap
from rossgc_mav.core.vehicle import N_STATE
from rossgc_mav.flight.geofence import Geofence, breach_response
from rossgc_mav.flight.land_detector import LandDetection
from rossgc_mav.flight.messages import Estimate
from rossgc_mav.flight.mission_items import (MAX_FLOWN_ITEMS, MISSION_STATES, MissionDelay, MissionItemCommand,
                                             MissionJump, MissionLand, MissionLoiter, MissionReturn, MissionSetHome,
                                             MissionSpeed, MissionTakeoff, MissionWaypoint, flatten_mission)
from rossgc_mav.flight.mission_legs import YAW_RATE_RAD_S, Legs
from rossgc_mav.flight.mission_runner import MIN_LEG_M, MissionRunner
from rossgc_mav.flight.shaper import SetpointShaper, ShaperLimits

__all__ = ["inputs_from_estimate", 
    "Arm", "Disarm", "Takeoff", "Land", "Hold", "ReturnToLaunch", "SetMode", "Setpoint", "Goto",
    "Pause", "Resume", "MissionUploaded", "MissionCleared", "SetParam", "Command", "Verdict", "CommanderConfig",
    "MissionWaypoint", "MissionTakeoff", "MissionLand", "MissionReturn", "MissionLoiter", "MissionDelay",
    "MissionSpeed", "MissionJump", "MissionSetHome", "MissionItemCommand", "flatten_mission", "MISSION_STATES",
    "MAX_FLOWN_ITEMS", "FenceUploaded", "FenceCleared",
    "CommanderInputs", "CommanderOutput", "Commander", "MODES", "LANDED_STATES",
]

MODES = ("HOLD", "TAKEOFF", "LAND", "MISSION", "RTL", "OFFBOARD")
LANDED_STATES = ("ON_GROUND", "TAKEOFF", "IN_AIR", "LANDING")


# --- commands (inputs) --------------------------------------------------------------------
@dataclass(frozen=True)
class Arm:
    force: bool = False  # PX4's 21196 magic; does not bypass the estimator/certificate checks


@dataclass(frozen=True)
class Disarm:
    force: bool = False  # allowed in the air only when forced (a kill)


@dataclass(frozen=True)
class Takeoff:
    alt_m: float | None = None  # above home [m]; None: config.takeoff_alt_m


@dataclass(frozen=True)
class Land:
    pass


@dataclass(frozen=True)
class Hold:
    pass


@dataclass(frozen=True)
class ReturnToLaunch:
    pass


@dataclass(frozen=True)
class SetMode:
    mode: str  # one of MODES


@dataclass(frozen=True)
class Setpoint:
    """Offboard setpoint, world NWU: a position [m] and/or a velocity [m/s] per axis (NaN entries, or
    vel_m_s None: not given; a given velocity wins over a position), a yaw [rad] or a yaw rate
    [rad/s] (None: keep). Flown through the setpoint shaper (rossgc_mav/flight/shaper.py)."""
    pos_m: tuple[float, float, float]
    yaw_rad: float | None = None
    vel_m_s: tuple[float, float, float] | None = None
    yaw_rate_rad_s: float | None = None
    pos_frame: str = "world"  # "world"; "offset": from the vehicle's position; "body": that, heading axes
    vel_frame: str = "world"  # "world" or "body" (heading axes: forward, left, up)
    governed: bool = False  # a position the service's certified governor already limits: flown as given
    # (the governor has the last word; the shaper would add velocities the governor did not judge)

    def in_world(self, state: np.ndarray) -> "Setpoint":
        """This setpoint with position and velocity in the world frame, for the vehicle's state (12,)."""
        if self.pos_frame == "world" and self.vel_frame == "world":
            return self
        c, s_ = math.cos(state[5]), math.sin(state[5])
        heading = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])  # heading axes -> world
        pos = np.asarray(self.pos_m, dtype=float)
        if self.pos_frame != "world":
            pos = state[0:3] + (heading @ pos if self.pos_frame == "body" else pos)
        vel = self.vel_m_s
        if vel is not None and self.vel_frame == "body":
            vel = tuple(heading @ np.asarray(vel, dtype=float))
        return dataclasses.replace(self, pos_m=tuple(pos), vel_m_s=vel, pos_frame="world", vel_frame="world")

    def problem(self) -> str:
        """Why it cannot be flown ("" when it can): every axis needs a finite position or velocity."""
        pos = np.asarray(self.pos_m, dtype=float).reshape(3)
        vel = np.full(3, np.nan) if self.vel_m_s is None else np.asarray(self.vel_m_s, dtype=float).reshape(3)
        if not np.all(np.isfinite(pos) | np.isfinite(vel)) or np.any(np.isinf(pos) | np.isinf(vel)):
            return "setpoint denied: not finite"
        return ""


@dataclass(frozen=True)
class Goto:
    """Fly to a position (NWU [m]) and hold there (MAV_CMD_DO_REPOSITION)."""
    pos_m: tuple[float, float, float]
    yaw_rad: float | None = None


@dataclass(frozen=True)
class Pause:
    """The failsafe's hold: stop where the vehicle is and keep the active flight to resume."""


@dataclass(frozen=True)
class Resume:
    """The failsafe's resume: fly the paused flight on from where the vehicle is."""


@dataclass(frozen=True)
class MissionUploaded:
    """A complete mission. ``items``: the mission items in seq order (MissionItemCommand), what is flown.
    ``waypoints_m`` (N, 3) NWU [m] and ``item_seq``: the positions the mission visits and their item seqs
    (relative altitudes resolved against the home at the upload; for display and downloads);
    ``speed_m_s``: the first DO_CHANGE_SPEED's speed [m/s] (None: none); ``land_at_end``: it ends with a
    landing (NAV_LAND or NAV_RETURN_TO_LAUNCH).

    Without ``items`` (a plain list of waypoints) the mission is: every waypoint a stop (hold 0 s), flown at
    ``speed_m_s`` (None: MPC_XY_CRUISE) from the start, and the last one a landing if ``land_at_end``."""
    waypoints_m: tuple[tuple[float, float, float], ...]
    item_seq: tuple[int, ...]
    speed_m_s: float | None = None
    land_at_end: bool = False
    items: tuple = ()

    def program(self) -> tuple:
        """The mission items (``items``, or the ones the plain waypoint list means)."""
        if self.items:
            return self.items
        steps = [MissionWaypoint(seq, tuple(map(float, p)), hold_s=0.0) for p, seq in zip(self.waypoints_m, self.item_seq)]
        if self.land_at_end and steps:
            steps[-1] = MissionLand(steps[-1].seq, steps[-1].pos_m)
        return tuple(steps)

    def initial_speed_m_s(self) -> float | None:
        """The speed the mission starts with [m/s] (None: MPC_XY_CRUISE)."""
        return None if self.items else self.speed_m_s


@dataclass(frozen=True)
class MissionCleared:
    pass


@dataclass(frozen=True)
class FenceUploaded:
    """The geofence's areas, uploaded (rossgc_mav.flight.geofence; its distance limits are the commander's
    GF_MAX_HOR_DIST / GF_MAX_VER_DIST, not this fence's)."""
    fence: Geofence


@dataclass(frozen=True)
class FenceCleared:
    pass


@dataclass(frozen=True)
class SetParam:
    name: str  # a key of CommanderConfig.PARAMS
    value: float


Command = (Arm | Disarm | Takeoff | Land | Hold | ReturnToLaunch | SetMode | Setpoint | Goto | Pause | Resume
           | MissionUploaded | MissionCleared | FenceUploaded | FenceCleared | SetParam)


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str = ""  # why it was denied (sent to the GCS as STATUSTEXT)


# --- configuration --------------------------------------------------------------------------
@dataclass(frozen=True)
class CommanderConfig:
    takeoff_alt_m: float = 2.5  # PX4 MIS_TAKEOFF_ALT default
    cruise_speed_m_s: float = 1.0  # peak speed of moves and missions
    land_speed_m_s: float = 0.5  # descent rate of the landing reference
    land_below_m: float = 0.3  # the landing reference stays at most this far below the estimate
    takeoff_reached_m: float = 0.3  # takeoff ends when this close to its target altitude
    offboard_timeout_s: float = 1.0  # no Setpoint for this long in OFFBOARD -> HOLD
    auto_disarm_s: float = 10.0  # PX4 COM_DISARM_PRFLT: armed and landed without a flight -> disarm [s]
    disarm_land_s: float = 2.0  # PX4 COM_DISARM_LAND: landed this long after a flight -> disarm [s]; <= 0: never
    min_move_s: float = 1.0  # shortest move duration
    velocity_feedforward: bool = True  # False: reference velocities 0 (a moving hover point); a landing
    # keeps its descent rate (the land detector reads it as the commanded descent)
    arm_converged_s: float = 1.0  # arming needs an estimate healthy this long [s] ...
    arm_pos_std_m: float = 0.5  # ... with position, ...
    arm_vel_std_m_s: float = 0.25  # ... velocity ...
    arm_att_std_rad: float = 0.05  # ... and attitude standard deviations at most these
    arm_max_speed_m_s: float = 0.25  # arming needs a vehicle slower than this
    # RTL (PX4's direct return): climb to rtl_return_alt_m above home when lower, fly above home,
    # descend to rtl_descend_alt_m above home when higher, hover rtl_land_delay_s, then LAND
    rtl_return_alt_m: float = 1.0  # PX4 RTL_RETURN_ALT (PX4's default 60 m; 1 m: the RTL as flown before)
    rtl_descend_alt_m: float = 30.0  # PX4 RTL_DESCEND_ALT [m above home]
    rtl_land_delay_s: float = 0.0  # PX4 RTL_LAND_DELAY [s]; -1: no landing, HOLD at the descend altitude
    max_speed_m_s: float = 12.0  # PX4 MPC_XY_VEL_MAX: cap on the peak speed of every move and mission
    max_climb_m_s: float = 3.0  # PX4 MPC_Z_VEL_MAX_UP: cap on the peak climb rate of a move [m/s]
    max_descent_m_s: float = 1.5  # PX4 MPC_Z_VEL_MAX_DN: cap on the peak descent rate of a move [m/s]
    acc_hor_m_s2: float = 3.0  # PX4 MPC_ACC_HOR: the setpoint shaper's horizontal acceleration limit
    tilt_max_deg: float = 45.0  # PX4 MPC_TILTMAX_AIR: caps the shaper's acceleration at g tan(tilt)
    jerk_auto_m_s3: float = 4.0  # PX4 MPC_JERK_AUTO: mission legs change speed within this jerk and MPC_ACC_HOR
    low_bat_action: int = 0  # PX4 COM_LOW_BAT_ACT: acted on by the GCS face's battery failsafe (gcs/battery_failsafe.py)
    max_hor_dist_m: float = 1000.0  # PX4 GF_MAX_HOR_DIST: farther targets from home refused; 0: no limit
    # (PX4's default is 0; 1 km here, so that a typo of 100 km is refused rather than flown); flying
    # farther breaches the geofence
    max_ver_dist_m: float = 0.0  # PX4 GF_MAX_VER_DIST: higher above home breaches the geofence; 0: no limit
    fence_action: int = 2  # PX4 GF_ACTION on a breach (geofence.FENCE_ACTIONS): 0 none, 1 warning, 2 hold,
    # 3 return, 4 terminate (motors off), 5 land

    # PX4 parameter name -> (field, min, max): the parameters the commander acts on; the GCS face serves
    # them over PARAM_* with the read-only ones (rossgc_mav/gcs/param_table.py: types, units, PX4 defaults).
    # Ranges: PX4's, except MIS_TAKEOFF_ALT, MPC_XY_CRUISE, MPC_LAND_SPEED, COM_DISARM_PRFLT (the ranges
    # they were flown with: PX4's MPC_XY_CRUISE >= 3 m/s and MPC_LAND_SPEED >= 0.6 m/s exclude the flown
    # defaults) and MPC_XY_VEL_MAX >= 0.1 (PX4: 0; a move needs a speed).
    PARAMS = {
        "MIS_TAKEOFF_ALT": ("takeoff_alt_m", 0.5, 50.0),
        "MPC_XY_CRUISE": ("cruise_speed_m_s", 0.1, 5.0),
        "MPC_LAND_SPEED": ("land_speed_m_s", 0.1, 2.0),
        "COM_DISARM_PRFLT": ("auto_disarm_s", 1.0, 60.0),
        "COM_DISARM_LAND": ("disarm_land_s", -1.0, 20.0),
        "COM_OF_LOSS_T": ("offboard_timeout_s", 0.0, 60.0),
        "RTL_RETURN_ALT": ("rtl_return_alt_m", 0.0, 150.0),
        "RTL_DESCEND_ALT": ("rtl_descend_alt_m", 2.0, 100.0),
        "RTL_LAND_DELAY": ("rtl_land_delay_s", -1.0, 300.0),
        "MPC_XY_VEL_MAX": ("max_speed_m_s", 0.1, 20.0),
        "MPC_Z_VEL_MAX_UP": ("max_climb_m_s", 0.5, 8.0),
        "MPC_Z_VEL_MAX_DN": ("max_descent_m_s", 0.5, 4.0),
        "MPC_ACC_HOR": ("acc_hor_m_s2", 2.0, 15.0),
        "MPC_TILTMAX_AIR": ("tilt_max_deg", 20.0, 89.0),
        "GF_MAX_HOR_DIST": ("max_hor_dist_m", 0.0, 10000.0),
        "MPC_JERK_AUTO": ("jerk_auto_m_s3", 1.0, 80.0),
        "GF_MAX_VER_DIST": ("max_ver_dist_m", 0.0, 10000.0),
        "GF_ACTION": ("fence_action", 0, 5),
        "COM_LOW_BAT_ACT": ("low_bat_action", 0.0, 3.0),
    }

    def shaper_limits(self) -> ShaperLimits:
        """The setpoint shaper's limits from these parameters."""
        return ShaperLimits(xy_vel_max_m_s=self.max_speed_m_s, z_vel_max_up_m_s=self.max_climb_m_s,
                            z_vel_max_dn_m_s=self.max_descent_m_s, acc_hor_m_s2=self.acc_hor_m_s2,
                            tilt_max_rad=math.radians(self.tilt_max_deg))

    def params(self) -> dict[str, float]:
        """The PX4-named parameters and their values."""
        return {name: float(getattr(self, f)) for name, (f, _, _) in self.PARAMS.items()}

    def with_param(self, name: str, value: float) -> "CommanderConfig":
        """A copy with parameter ``name`` set; ValueError naming it when unknown or out of range."""
        if name not in self.PARAMS:
            raise ValueError(f"unknown parameter {name!r}")
        f, lo, hi = self.PARAMS[name]
        if not (np.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{name} = {value:g} outside [{lo:g}, {hi:g}]")  # one STATUSTEXT (<= 50 chars)
        if isinstance(getattr(self, f), int):  # an enum (GF_ACTION)
            if not float(value).is_integer():
                raise ValueError(f"{name} is an integer, found {value:g}")
            return dataclasses.replace(self, **{f: int(value)})
        return dataclasses.replace(self, **{f: float(value)})


# --- inputs / outputs -------------------------------------------------------------------------
@dataclass(frozen=True)
class CommanderInputs:
    state: np.ndarray  # (12,) estimate, paper frame
    estimator_healthy: bool
    certificate_ok: bool
    commands: tuple = ()  # Command instances, answered in order by CommanderOutput.verdicts
    failsafe: tuple = ()  # the failsafe's commands (Pause, Resume, Hold, Land, RTL, Disarm): no verdicts
    state_std: np.ndarray | None = None  # (12,) standard deviations of the estimate; None: not known
    landing: LandDetection = field(kw_only=True)  # the land detector's output for this step


def inputs_from_estimate(est: Estimate, certificate_ok: bool, commands: tuple, failsafe: tuple,
                         landing: LandDetection) -> CommanderInputs:
    """The commander's inputs for the loop's Estimate: its state (zeros while not finite, before the
    filter converged), health and standard deviations (used even while unhealthy: the arming checks
    and telemetry need them)."""
    state = est.state if np.all(np.isfinite(est.state)) else np.zeros(N_STATE)
    std = np.sqrt(np.maximum(est.cov_diag, 0.0))
    return CommanderInputs(state, est.healthy, certificate_ok, tuple(commands), failsafe=tuple(failsafe),
                           state_std=std, landing=landing)


@dataclass(frozen=True)
class CommanderOutput:
    time_s: float
    armed: bool
    mode: str  # one of MODES
    landed_state: str  # one of LANDED_STATES
    reference: np.ndarray  # (12,) paper frame; equals the state while disarmed
    home_m: np.ndarray  # (3,) NWU, set at arming
    verdicts: tuple[Verdict, ...]  # one per input command
    events: tuple[str, ...]  # to announce (STATUSTEXT)
    mission_count: int  # mission items, up to the highest seq (0: no mission)
    mission_current: int  # item seq being flown to / next (-1: none)
    mission_reached: int  # last item seq reached (-1: none)
    estimate_converged: bool  # the estimate passes the arming checks (the GCS's prearm health)
    config: CommanderConfig = field(default_factory=CommanderConfig)
    mission_state: str = "NONE"  # one of MISSION_STATES (MISSION_CURRENT's mission_state)
    mission_reached_now: tuple[int, ...] = ()  # item seqs reached at this step, in order (MISSION_ITEM_REACHED)
    fence_breach: str = ""  # what the vehicle breaches of the geofence now ("": inside, or on the ground)
    critical_events: tuple[str, ...] = ()  # those of ``events`` a ground station must see at once (PX4 sends
    # them with mavlink_log_critical: a geofence breach and its action)


@dataclass(frozen=True)
class _Move:
    traj: Trajectory  # (a mission stretch: Legs, with the same sample / derivative / times_s)
    yaw_rad: float
    speed_m_s: float  # peak speed of each segment
    seqs: tuple[int, ...] = ()  # mission item seq per waypoint after the start point

    def ahead(self, t_s: float) -> tuple[list[np.ndarray], tuple[int, ...]]:
        """The waypoints not yet passed at t_s [s] (at least the last) and their mission seqs."""
        times = self.traj.times_s
        ks = [k for k in range(1, len(times)) if times[k] > t_s] or [len(times) - 1]
        return [self.traj.derivative(times[k], 0) for k in ks], tuple(self.seqs[k - 1] for k in ks if self.seqs)


@dataclass(frozen=True)
class _Paused:
    """A flight the failsafe paused: its mode, what follows its move, and the waypoints left."""
    mode: str
    after: str
    points: list
    seqs: tuple[int, ...]
    speed_m_s: float
    yaw_rad: float


_FENCE_REARM_S = 1.0  # back inside the geofence this long re-arms its breach action [s]
_FENCE_SAYS = {"warning": "", "hold": "; holding", "return": "; RTL", "land": "; landing"}  # the breach's event
_FENCE_EVENT = "geofence breached: "  # how a breach's event starts (CommanderOutput.critical_events)


_SEPTIC_PEAK_ACC = 7.5132  # peak acceleration of the 7th-order rest-to-rest polynomial, x distance / duration^2


def _move(start_m, points_m, t0: float, speed: float, min_s: float, yaw: float, seqs=(),
          climb: float = np.inf, descent: float = np.inf, stops: bool = False, hold_s: float = 0.0,
          acc: float = np.inf) -> _Move:
    """Rest-to-rest min-snap move through ``points_m``; each segment lasts long enough that a
    7th-order rest-to-rest polynomial peaks at ``speed`` (peak = 35/16 * distance / duration), its
    vertical part at ``climb`` up / ``descent`` down [m/s] and its acceleration at ``acc`` [m/s^2]
    (exact for rest-to-rest segments: a short move at a high speed would otherwise tilt beyond
    MPC_TILTMAX_AIR).
    ``stops``: at rest at every point (one rest-to-rest polynomial per segment, PX4's RTL legs), else
    passing through them; ``hold_s`` [s]: at rest at the last point this long before the move ends."""
    pts = np.vstack([np.asarray(start_m, float)[None], np.asarray(points_m, float)])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    dz = np.diff(pts[:, 2])
    dur = np.maximum.reduce([35.0 / 16.0 * seg / speed, 35.0 / 16.0 * np.maximum(dz, 0.0) / climb,
                             35.0 / 16.0 * np.maximum(-dz, 0.0) / descent, np.sqrt(_SEPTIC_PEAK_ACC * seg / acc),
                             np.full(len(seg), min_s)])
    times = t0 + np.concatenate([[0.0], np.cumsum(dur)])
    if stops or hold_s > 0.0:
        legs = [min_snap(pts[k:k + 2], times[k:k + 2]).coeffs for k in range(len(seg))] if stops \
            else [min_snap(pts, times).coeffs]
        if hold_s > 0.0:  # a constant last segment
            rest = np.zeros((1, 3, legs[0].shape[2]))
            rest[0, :, 0] = pts[-1]
            legs.append(rest)
            times = np.append(times, times[-1] + hold_s)
        traj = Trajectory(times_s=times, coeffs=np.concatenate(legs))
    else:
        traj = min_snap(pts, times)
    return _Move(traj, yaw, speed, tuple(seqs))


class Commander:
    """Mode state machine. Not thread-safe; call ``update`` from the control loop."""

    def __init__(self, config: CommanderConfig | None = None):
        self.config = config or CommanderConfig()
        self._armed = False
        self._mode = "HOLD"
        self._home = None  # (3,) set on the first update, then at each arming
        self._hold = np.zeros(3)  # position held in HOLD
        self._yaw = 0.0
        self._move: _Move | None = None
        self._land_ref_z = 0.0
        self._armed_at = 0.0
        self._airborne = False  # left the ground since arming (the land detector said so)
        self._landed_since: float | None = None
        self._healthy_since: float | None = None
        self._landing: LandDetection | None = None  # this step's land detection
        self._paused: _Paused | None = None
        self._setpoint: Setpoint | None = None
        self._shaper = SetpointShaper(self.config.shaper_limits())  # OFFBOARD's (reset on entering it)
        self._setpoint_t = -np.inf
        self._missions = MissionRunner(_MissionServices(self))  # the uploaded mission and its flight
        self._after_move = "HOLD"  # what a finished move turns into: HOLD or LAND
        self._last_t: float | None = None
        self._fence = Geofence()  # the uploaded areas (the limits: config)
        self._fence_breach = ""  # this step's breach ("": none)
        self._fence_tripped = False  # GF_ACTION taken for the breach under way
        self._fence_clear_since: float | None = None  # inside since [s] (None: breached)

    # --- public ---------------------------------------------------------------------------------
    def update(self, t_s: float, inputs: CommanderInputs) -> CommanderOutput:
        """Answer this step's commands, advance the mode machine and give the reference.

        Parameters
        ----------
        t_s : float
            Time of this step [s], any monotonic origin; a step back in time counts as dt = 0.
        inputs : CommanderInputs
            ``state`` (12,) estimate in paper frame (x y z [m] NWU, phi theta psi [rad],
            vx vy vz [m/s], p q r [rad/s]), its standard deviations (12,) in the same units,
            estimator and certificate health, the land detection of this step, the commands
            received since the last step (answered in order) and the failsafe's commands.

        Returns
        -------
        CommanderOutput
            Armed flag, mode, landed state, ``reference`` (12,) in the same state order and
            frame, ``home_m`` (3,) NWU [m], one :class:`Verdict` per received command, events to
            announce, the mission progress and whether the estimate would pass the arming checks.

        Raises
        ------
        ValueError
            ``inputs.state`` is not of shape (12,).
        """
        s = np.asarray(inputs.state, dtype=float)
        if s.shape != (N_STATE,):
            raise ValueError(f"CommanderInputs.state must have shape ({N_STATE},), found {s.shape}")
        dt = 0.0 if self._last_t is None else max(t_s - self._last_t, 0.0)
        self._last_t = t_s
        if self._home is None:
            self._home = s[0:3].copy()
            self._hold = s[0:3].copy()
            self._yaw = float(s[5])
        self._healthy_since = (t_s if self._healthy_since is None else self._healthy_since) \
            if inputs.estimator_healthy else None
        self._landing = inputs.landing
        events: list[str] = []
        self._missions.new_step()
        verdicts = tuple(self._handle(c, t_s, s, inputs, events) for c in inputs.commands)
        for c in inputs.failsafe:
            self._handle(c, t_s, s, inputs, events, from_failsafe=True)
        self._check_fence(t_s, s, events)
        ref = self._step(t_s, dt, s, events)
        return CommanderOutput(
            time_s=t_s, armed=self._armed, mode=self._mode, landed_state=self._landed_state(),
            reference=ref, home_m=self._home.copy(), verdicts=verdicts, events=tuple(events),
            mission_count=self._missions.count,
            mission_current=self._missions.current_seq, mission_reached=self._missions.reached_seq,
            estimate_converged=not self._not_converged(t_s, inputs), config=self.config,
            mission_state=self._missions.state(), mission_reached_now=tuple(self._missions.reached_now),
            fence_breach=self._fence_breach, critical_events=tuple(e for e in events if e.startswith(_FENCE_EVENT)))

    # --- commands -------------------------------------------------------------------------------
    def _handle(self, c, t: float, s: np.ndarray, inputs: CommanderInputs, events: list[str],
                from_failsafe: bool = False) -> Verdict:
        if isinstance(c, (Disarm, Takeoff, Land, Hold, ReturnToLaunch, Goto, SetMode)) and not from_failsafe:
            self._paused = None  # the user takes over from a failsafe pause
        if isinstance(c, Arm):
            return self._arm(t, s, inputs, events)
        if isinstance(c, Disarm):
            if not self._armed:
                return Verdict(True)
            if not c.force and not self._landing.landed:
                return Verdict(False, "disarm denied: in the air (land first, or force)")
            self._disarm(s, events, "disarmed" + (" (forced)" if c.force else ""))
            return Verdict(True)
        if isinstance(c, SetParam):
            try:
                self.config = self.config.with_param(c.name, c.value)
            except ValueError as e:
                return Verdict(False, str(e))
            return Verdict(True)
        if isinstance(c, MissionUploaded):
            if why := self._missions.upload(c, events):
                return Verdict(False, why)
            if self._mode == "MISSION":  # replaced in flight: the new one is flown from its start
                self._missions.start(t, s)
            return Verdict(True)
        if isinstance(c, (FenceUploaded, FenceCleared)):
            self._fence = c.fence if isinstance(c, FenceUploaded) else Geofence()
            return Verdict(True)
        if isinstance(c, MissionCleared):
            if self._mode == "MISSION":
                self._enter_hold(s)
            self._missions.clear()
            return Verdict(True)
        if isinstance(c, Setpoint):
            if c.pos_frame not in ("world", "offset", "body") or c.vel_frame not in ("world", "body"):
                return Verdict(False, f"setpoint denied: frames {c.pos_frame}/{c.vel_frame} not supported")
            c = c.in_world(s)
            why = c.problem() or self._too_far(c.pos_m, "setpoint") or \
                ("setpoint denied: a governed setpoint is a position" if c.governed and c.vel_m_s is not None else "")
            if why:
                return Verdict(False, why)
            self._setpoint, self._setpoint_t = c, t
            return Verdict(True)
        if not self._armed:
            if isinstance(c, (Hold, Land, Pause, Resume)) or (isinstance(c, SetMode) and c.mode in ("HOLD", "LAND")):
                return Verdict(True)  # nothing to do on the ground
            return Verdict(False, f"{_name(c)} denied: disarmed")
        if from_failsafe and self._mode == "LAND" and isinstance(c, (Pause, Hold, ReturnToLaunch)):
            events.append(f"landing goes on: failsafe {type(c).__name__} ignored")
            return Verdict(False, "landing")
        if isinstance(c, Pause):
            self._pause(t, s)
            return Verdict(True)
        if isinstance(c, Resume):
            self._resume(t, s)
            return Verdict(True)
        if isinstance(c, Takeoff):
            return self._takeoff(t, s, c.alt_m)
        if isinstance(c, Land):
            return self._enter_land(s)
        if isinstance(c, Hold):
            self._enter_hold(s)
            return Verdict(True)
        if isinstance(c, ReturnToLaunch):
            return self._rtl(t, s)
        if isinstance(c, Goto):
            if not np.all(np.isfinite(c.pos_m)):
                return Verdict(False, "goto denied: not finite")
            if why := self._geofence().breach(c.pos_m, self._home):
                return Verdict(False, f"goto denied: outside geofence: {why}")
            yaw = self._yaw if c.yaw_rad is None or not np.isfinite(c.yaw_rad) else float(c.yaw_rad)
            self._start_move(t, [c.pos_m], yaw, "HOLD")
            self._mode = "HOLD"  # PX4 flies DO_REPOSITION in AUTO.LOITER
            return Verdict(True)
        if isinstance(c, SetMode):
            return self._set_mode(t, s, c.mode)
        return Verdict(False, f"unknown command {c!r}")

    def _arm(self, t, s, inputs, events) -> Verdict:
        if self._armed:
            return Verdict(True)
        why = self._not_converged(t, inputs)
        if why:
            return Verdict(False, f"arming denied: {why}")
        if not inputs.certificate_ok:
            return Verdict(False, "arming denied: no valid stability certificate")
        if not np.linalg.norm(s[6:9]) <= self.config.arm_max_speed_m_s:
            return Verdict(False, "arming denied: vehicle is moving")
        if self.config.fence_action and (why := self._geofence().breach(s[0:3], s[0:3])):
            return Verdict(False, f"arming denied: outside geofence: {why}")  # PX4's geofence arming check
        self._armed, self._armed_at, self._airborne = True, t, False
        self._home = s[0:3].copy()
        self._yaw = float(s[5])
        self._enter_hold(s)
        self._land_ref_z = float(s[2])
        self._landed_since = None
        events.append("armed")
        return Verdict(True)

    def _not_converged(self, t, inputs: CommanderInputs) -> str:
        """Why the estimate fails the arming checks ("" when it passes): healthy for arm_converged_s
        and standard deviations of position, velocity and attitude at most their limits."""
        c = self.config
        if self._healthy_since is None:
            return "estimator not healthy"
        if t - self._healthy_since < c.arm_converged_s:
            return f"estimate converging ({t - self._healthy_since:.1f} of {c.arm_converged_s:g} s healthy)"
        std = inputs.state_std
        if std is None:
            return ""
        for name, sl, limit, unit in (("position", slice(0, 3), c.arm_pos_std_m, "m"),
                                      ("velocity", slice(6, 9), c.arm_vel_std_m_s, "m/s"),
                                      ("attitude", slice(3, 6), c.arm_att_std_rad, "rad")):
            worst = float(np.max(std[sl]))
            if not worst <= limit:
                return f"estimate not converged: {name} std {worst:.2f} {unit}"
        return ""

    def _disarm(self, s, events, why: str):
        self._armed = False
        self._move = None
        self._paused = None
        self._mode = "HOLD"
        self._hold = s[0:3].copy()
        events.append(why)

    def _takeoff(self, t, s, alt_m) -> Verdict:
        alt = self.config.takeoff_alt_m if alt_m is None or not np.isfinite(alt_m) else float(alt_m)
        if not 0.0 < alt <= 100.0:
            return Verdict(False, f"takeoff denied: altitude {alt} m outside (0, 100]")
        target = np.array([s[0], s[1], self._home[2] + alt])
        self._start_move(t, [target], self._yaw, "HOLD", start=s[0:3])
        self._mode = "TAKEOFF"
        return Verdict(True)

    def _rtl(self, t, s) -> Verdict:
        """PX4's direct return, each leg from rest to rest: climb where the vehicle is to RTL_RETURN_ALT
        above home (when lower), fly above home at that altitude (or the current one, when higher),
        descend to RTL_DESCEND_ALT above home (when higher), hover RTL_LAND_DELAY, then LAND (-1: HOLD)."""
        c, home, start = self.config, self._home, self._current_ref_pos(t)
        alt = max(float(s[2]), home[2] + c.rtl_return_alt_m)
        points = [[start[0], start[1], alt]] if alt - start[2] > MIN_LEG_M else []
        points.append([home[0], home[1], alt])
        if alt - home[2] > c.rtl_descend_alt_m + MIN_LEG_M:
            points.append([home[0], home[1], home[2] + c.rtl_descend_alt_m])
        delay = c.rtl_land_delay_s
        self._start_move(t, points, self._yaw, "HOLD" if delay < 0 else "LAND", start=start, stops=True,
                         hold_s=max(delay, 0.0))
        self._mode = "RTL"
        return Verdict(True)

    def _set_mode(self, t, s, mode: str) -> Verdict:
        if mode == "HOLD":
            self._enter_hold(s)
        elif mode == "LAND":
            return self._enter_land(s)
        elif mode == "TAKEOFF":
            return self._takeoff(t, s, None)
        elif mode == "RTL":
            return self._rtl(t, s)
        elif mode == "OFFBOARD":
            if self._setpoint is None or t - self._setpoint_t > self.config.offboard_timeout_s:
                return Verdict(False, "offboard denied: no recent setpoint (stream setpoints first)")
            self._enter_offboard(s)
        elif mode == "MISSION":
            if why := self._missions.cannot_start(self._geofence(), s):
                return Verdict(False, why)
            self._missions.start(t, s)
        else:
            return Verdict(False, f"mode {mode} not supported")
        return Verdict(True)

    def _pause(self, t, s):
        """Hold where the vehicle is; keep the active flight (a move, offboard, or the mission) to resume."""
        if self._paused is None and self._mode == "MISSION":
            self._paused = _Paused("MISSION", "HOLD", [], (), self.config.cruise_speed_m_s, self._yaw)
            self._missions.interrupt()
            self._enter_hold(s)
            return
        if self._paused is not None or (self._move is None and self._mode != "OFFBOARD"):
            return  # already paused, or holding anyway
        if self._move is None:
            self._paused = _Paused("OFFBOARD", self._after_move, [], (), self.config.cruise_speed_m_s, self._yaw)
        else:
            points, seqs = self._move.ahead(t)
            self._paused = _Paused(self._mode, self._after_move, points, seqs, self._move.speed_m_s,
                                   self._move.yaw_rad)
        self._enter_hold(s)

    def _resume(self, t, s):
        """Fly the paused flight on from the vehicle's position: the waypoints it had not passed."""
        p, self._paused = self._paused, None
        if p is None:
            return
        if p.mode == "MISSION":
            self._missions.resume()
            return
        if p.points:
            self._start_move(t, p.points, p.yaw_rad, p.after, start=s[0:3], seqs=p.seqs, speed=p.speed_m_s)
        if p.mode == "OFFBOARD":
            self._enter_offboard(s)
        else:
            self._mode = p.mode

    # --- per-step behaviour ---------------------------------------------------------------------
    def _step(self, t, dt, s, events) -> np.ndarray:
        if not self._armed:
            return s.copy()
        self._airborne = self._airborne or not self._landing.landed
        if self._auto_disarm(t, s, events):
            return s.copy()
        ref = np.zeros(N_STATE)
        offboard_vel = np.zeros(3)
        if self._mode == "OFFBOARD":
            if t - self._setpoint_t > self.config.offboard_timeout_s:
                events.append("offboard setpoints lost: holding")
                self._enter_hold(s)
            else:
                sp = self._setpoint
                if sp.governed:
                    self._hold = np.asarray(sp.pos_m, dtype=float)
                    self._shaper.reset(self._hold)
                else:
                    shaped = self._shaper.step(dt, sp.pos_m, sp.vel_m_s, speed_m_s=self.config.max_speed_m_s)
                    self._hold, offboard_vel = shaped[0:3], shaped[3:6]
                if sp.yaw_rate_rad_s is not None and np.isfinite(sp.yaw_rate_rad_s):
                    self._yaw += float(sp.yaw_rate_rad_s) * dt
                    ref[11] = float(sp.yaw_rate_rad_s)
                elif sp.yaw_rad is not None and np.isfinite(sp.yaw_rad):
                    # towards the asked heading at most MPC_YAWRAUTO_MAX (a yaw step with a move tilted 51 deg)
                    turn = float(np.clip(wrap_pi(float(sp.yaw_rad) - self._yaw), -YAW_RATE_RAD_S * dt,
                                         YAW_RATE_RAD_S * dt))
                    self._yaw += turn
                    ref[11] = turn / dt if dt > 0 else 0.0
        self._missions.track(t, s, events)  # MISSION: plans its legs (self._move), stops, holds, ends
        if self._move is not None:
            p, v, _ = self._move.traj.sample(t)
            ref[0:3], ref[6:9] = p, v
            ref[5] = self._move.yaw_rad
            if self._mode == "MISSION":
                ref[5] = self._yaw  # the mission's heading (MissionRunner.track)
            elif t >= self._move.traj.times_s[-1] and self._move_done(s):
                self._hold = self._move.traj.derivative(t, 0)
                self._move = None
                if self._mode == "TAKEOFF":
                    events.append("takeoff complete")
                if self._after_move == "LAND":
                    self._enter_land(s)
                else:
                    self._mode = "HOLD"
        if self._move is None and (self._mode == "LAND" or (self._mode == "HOLD" and not self._airborne)):
            # landing, or armed on the ground before a flight: press down (the land detector's descent)
            self._land_ref_z = max(self._land_ref_z - self.config.land_speed_m_s * dt, s[2] - self.config.land_below_m)
            ref[0:2], ref[2], ref[5] = self._hold[0:2], self._land_ref_z, wrap_pi(self._yaw)
            ref[8] = -self.config.land_speed_m_s
            return ref
        if self._move is None:
            ref[0:3], ref[5], ref[6:9] = self._hold, self._yaw, offboard_vel
        ref[5] = wrap_pi(ref[5])
        if not self.config.velocity_feedforward:
            ref[6:9] = 0.0
        return ref

    def _auto_disarm(self, t, s, events) -> bool:
        """Disarm once landed for disarm_land_s after a flight, or auto_disarm_s after arming without
        one (holding or landing, no move under way); True when it did."""
        if not self._landing.landed:
            self._landed_since = None
            return False
        self._landed_since = t if self._landed_since is None else self._landed_since
        c = self.config
        if self._airborne:
            if 0.0 < c.disarm_land_s <= t - self._landed_since:
                self._disarm(s, events, "landed, disarmed")
                return True
        elif self._mode in ("HOLD", "LAND") and self._move is None and t - self._armed_at > c.auto_disarm_s:
            self._disarm(s, events, "auto-disarmed: no takeoff")
            return True
        return False

    def _move_done(self, s) -> bool:
        """A takeoff waits until the climb is (nearly) done; other moves end on time."""
        if self._mode != "TAKEOFF":
            return True
        return abs(s[2] - self._move.traj.derivative(np.inf, 0)[2]) <= self.config.takeoff_reached_m

    def _start_move(self, t, points, yaw, after: str, start=None, seqs=(), speed=None, stops=False, hold_s=0.0):
        """Move from the current reference point (or ``start``) through ``points``, at ``speed`` (default
        MPC_XY_CRUISE), at most MPC_XY_VEL_MAX, climbing / descending at most MPC_Z_VEL_MAX_UP / _DN,
        accelerating at most as the setpoint shaper (MPC_ACC_HOR, g tan MPC_TILTMAX_AIR)."""
        c = self.config
        if start is None:
            start = self._current_ref_pos(t)
        self._move = _move(start, points, t, min(speed or c.cruise_speed_m_s, c.max_speed_m_s), c.min_move_s,
                           yaw, seqs, climb=c.max_climb_m_s, descent=c.max_descent_m_s, stops=stops, hold_s=hold_s,
                           acc=c.shaper_limits().acc_xy_m_s2)
        self._after_move = after

    def _current_ref_pos(self, t) -> np.ndarray:
        if self._move is not None:
            return self._move.traj.derivative(t, 0)
        if self._mode == "LAND":
            return np.array([self._hold[0], self._hold[1], self._land_ref_z])
        return self._hold.copy()

    def _enter_offboard(self, s):
        """OFFBOARD from the vehicle's position and velocity: the shaper starts there."""
        self._mode, self._move = "OFFBOARD", None
        self._shaper = SetpointShaper(self.config.shaper_limits())
        self._shaper.reset(s[0:3], s[6:9])

    def _too_far(self, pos_m, what: str) -> str:
        """Why a target is refused for its horizontal distance from home (GF_MAX_HOR_DIST), or ""."""
        limit = self.config.max_hor_dist_m
        d = float(np.hypot(*(np.asarray(pos_m, float)[0:2] - self._home[0:2]))) if self._home is not None else 0.0
        return f"{what} denied: {d:.0f} m from home > GF_MAX_HOR_DIST {limit:g}" if limit > 0 and d > limit else ""

    # --- geofence (rossgc_mav/flight/geofence.py) --------------------------------------------------------
    def _geofence(self) -> Geofence:
        """The uploaded areas with GF_MAX_HOR_DIST and GF_MAX_VER_DIST."""
        return self._fence.with_limits(self.config.max_hor_dist_m, self.config.max_ver_dist_m)

    def _check_fence(self, t, s, events):
        """PX4's geofence monitor: armed and in the air, a breach's onset is announced and GF_ACTION taken,
        once; inside again for _FENCE_REARM_S re-arms it (estimate noise at the boundary would otherwise
        repeat the action at every crossing)."""
        flying = self._armed and not self._landing.landed
        self._fence_breach = self._geofence().breach(s[0:3], self._home) if flying else ""
        if not self._fence_breach:
            self._fence_clear_since = t if self._fence_clear_since is None else self._fence_clear_since
            self._fence_tripped = self._fence_tripped and t - self._fence_clear_since < _FENCE_REARM_S
            return
        self._fence_clear_since = None
        if not self._fence_tripped:
            self._fence_tripped = True
            self._fence_act(t, s, events, f"{_FENCE_EVENT}{self._fence_breach}")

    def _fence_act(self, t, s, events, text: str):
        """GF_ACTION for a breach (geofence.breach_response: what, in this mode)."""
        action = breach_response(int(self.config.fence_action), self._mode)
        if action == "terminate":
            self._disarm(s, events, f"{text}; flight terminated")
            return
        if action == "hold":
            self._enter_hold(s)
        elif action == "return":
            self._rtl(t, s)
        elif action == "land":
            self._enter_land(s)
        if action in _FENCE_SAYS:
            self._paused = self._paused if action == "warning" else None  # the action replaces a failsafe pause
            events.append(text + _FENCE_SAYS[action])

    def _enter_hold(self, s):
        self._mode, self._move, self._hold = "HOLD", None, s[0:3].copy()

    def _enter_land(self, s) -> Verdict:
        self._land_ref_z = float(min(self._current_ref_pos(self._last_t)[2], s[2]))
        self._hold = np.array([s[0], s[1], self._land_ref_z])
        self._mode, self._move = "LAND", None
        return Verdict(True)

    def _landed_state(self) -> str:
        if not self._armed:
            return "ON_GROUND"
        if self._mode == "TAKEOFF":
            return "TAKEOFF"
        if self._mode == "LAND":
            return "ON_GROUND" if self._landing.landed else "LANDING"
        return "ON_GROUND" if self._landing.landed else "IN_AIR"


def _commander_attr(name: str) -> property:
    """The commander's attribute ``name``, read and written through its _MissionServices."""
    return property(lambda self: getattr(self._c, name), lambda self, value: setattr(self._c, name, value))


class _MissionServices:
    """The commander's services its mission runner flies with (mission_runner.MissionHost)."""
    config = property(lambda self: self._c.config)
    home_m = _commander_attr("_home")  # (3,) NWU [m]
    yaw_rad = _commander_attr("_yaw")  # [rad]
    mode = _commander_attr("_mode")
    landed = property(lambda self: self._c._landing.landed)

    def __init__(self, commander: Commander):
        self._c = commander

    def ref_pos_m(self, t_s: float) -> np.ndarray:
        return self._c._current_ref_pos(t_s)

    def fly(self, legs: Legs, speed_m_s: float):
        self._c._move = _Move(legs, self._c._yaw, speed_m_s)

    def hold(self, pos_m: np.ndarray):
        self._c._move, self._c._hold = None, pos_m

    def enter_land(self, s: np.ndarray):
        self._c._enter_land(s)

    def rtl(self, t_s: float, s: np.ndarray):
        self._c._rtl(t_s, s)


def _name(c) -> str:
    return type(c).__name__.lower() if not isinstance(c, SetMode) else f"mode {c.mode}"
