"""The commander's mission items (its form of the MAVLink mission; rossgc_mav/gcs/mission.py decodes
them) and the unrolling of DO_JUMP loops into the order they are flown."""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["POSITION_ITEMS", "MissionWaypoint", "MissionTakeoff", "MissionLand", "MissionReturn", "MissionLoiter",
           "MissionDelay", "MissionSpeed", "MissionJump", "MissionSetHome", "MissionItemCommand", "MISSION_STATES",
           "MAX_FLOWN_ITEMS", "flatten_mission"]

# pos_m: NWU [m]; an x or y of NaN: where the vehicle is when the item is flown; above_home: pos_m[2] is
# above home, resolved against the home when the item is flown (DO_SET_HOME moves it). yaw_rad: the heading
# [rad] to turn to on the way (None: keep). acceptance_m: the vehicle must come this close [m] (3-D) for a
# stop to count as reached.
@dataclass(frozen=True)
class MissionWaypoint:
    """NAV_WAYPOINT: fly to pos_m. hold_s None: fly through (the corner is cut inside the legs, within
    acceptance_m of the waypoint); a number: stop there (at rest) and hold this long [s]."""
    seq: int
    pos_m: tuple[float, float, float]
    hold_s: float | None = None
    acceptance_m: float = 1.0
    yaw_rad: float | None = None
    above_home: bool = False


@dataclass(frozen=True)
class MissionTakeoff:
    """NAV_TAKEOFF: on the ground, climb vertically to pos_m's altitude, then fly to its x, y; in the
    air, a stop at pos_m."""
    seq: int
    pos_m: tuple[float, float, float]
    acceptance_m: float = 1.0
    yaw_rad: float | None = None
    above_home: bool = False


@dataclass(frozen=True)
class MissionLand:
    """NAV_LAND: fly to pos_m's x, y at the altitude flown (pos_m[2] is not used), then LAND; reached at
    the touchdown (the land detector's), after which the commander disarms as after any landing."""
    seq: int
    pos_m: tuple[float, float, float]
    acceptance_m: float = 1.0
    yaw_rad: float | None = None


@dataclass(frozen=True)
class MissionReturn:
    """NAV_RETURN_TO_LAUNCH: the mission ends (reached, finished) and the commander's RTL flies home and
    lands (mode RTL, then LAND)."""
    seq: int


@dataclass(frozen=True)
class MissionLoiter:
    """NAV_LOITER_TIME / NAV_LOITER_UNLIM: stop at pos_m and hover time_s [s] (inf: until another
    command; the item is never reached, as PX4's)."""
    seq: int
    pos_m: tuple[float, float, float]
    time_s: float = math.inf
    acceptance_m: float = 1.0
    yaw_rad: float | None = None
    above_home: bool = False


@dataclass(frozen=True)
class MissionDelay:
    """NAV_DELAY: stop where the mission is and wait delay_s [s]."""
    seq: int
    delay_s: float


@dataclass(frozen=True)
class MissionSpeed:
    """DO_CHANGE_SPEED: the legs after it are flown at speed_m_s [m/s] (None: MPC_XY_CRUISE again; NaN:
    no change), at most MPC_XY_VEL_MAX."""
    seq: int
    speed_m_s: float | None


@dataclass(frozen=True)
class MissionJump:
    """DO_JUMP: go back (or on) to item target_seq, repeat times (then go on past the jump)."""
    seq: int
    target_seq: int
    repeat: int


@dataclass(frozen=True)
class MissionSetHome:
    """DO_SET_HOME: home is pos_m (NWU [m]), or None: where the vehicle is when the item is flown."""
    seq: int
    pos_m: tuple[float, float, float] | None = None


MissionItemCommand = (MissionWaypoint | MissionTakeoff | MissionLand | MissionReturn | MissionLoiter | MissionDelay
                      | MissionSpeed | MissionJump | MissionSetHome)
POSITION_ITEMS = (MissionWaypoint, MissionTakeoff, MissionLand, MissionLoiter)
MISSION_STATES = ("NONE", "NOT_STARTED", "ACTIVE", "PAUSED", "COMPLETE")  # MAVLink MISSION_STATE, PX4's use
MAX_FLOWN_ITEMS = 10000  # a mission whose DO_JUMP loops fly more items than this is refused


def flatten_mission(items, max_items: int = MAX_FLOWN_ITEMS) -> tuple:
    """The items in the order they are flown: DO_JUMP loops unrolled as PX4 runs them (each jump counts
    its own repeats and is passed by once they are used up; the jump item itself stays in the order).
    ValueError (naming the item) for a jump to a missing item or more than ``max_items`` flown items."""
    index = {it.seq: k for k, it in enumerate(items)}
    counts: dict[int, int] = {}
    flown, k, jumped = [], 0, None
    while k < len(items):
        it = items[k]
        flown.append(it)
        if len(flown) > max_items:
            raise ValueError(f"mission item {jumped.seq}: DO_JUMP loops fly more than {max_items} items")
        if isinstance(it, MissionJump):
            if it.target_seq not in index:
                raise ValueError(f"mission item {it.seq}: DO_JUMP to item {it.target_seq}, not in the mission")
            if counts.get(k, 0) < it.repeat:
                counts[k], jumped = counts.get(k, 0) + 1, it
                k = index[it.target_seq]
                continue
        k += 1
    return tuple(flown)
