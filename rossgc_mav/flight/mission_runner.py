"""Mission runner: the commander's MISSION mode (rossgc_mav/flight/commander.py), item by item.

Missions (:class:`~rossgc_mav.flight.commander.MissionUploaded` of mission item commands: MissionWaypoint,
MissionTakeoff, MissionLand, MissionReturn, MissionLoiter, MissionDelay, MissionSpeed, MissionJump,
MissionSetHome) are flown item by item, DO_JUMP loops unrolled (:func:`flatten_mission`). Positions are flown in
stretches from rest to rest: straight legs cruising at the mission speed (MPC_XY_CRUISE until a
MissionSpeed) between quintic speed ramps within MPC_ACC_HOR and MPC_JERK_AUTO, the corner at a
fly-through waypoint blended inside the two legs within its acceptance radius (rossgc_mav/flight/mission_legs.py);
a stretch ends at a stop (a waypoint with a hold time, a takeoff, loiter or landing, or the last position before a
delay, a return or the end), which counts once the vehicle is within the acceptance radius, then
after its hold. Armed on the ground, a mission climbs vertically first (to its first position's
altitude, at least 1 m; PX4: MIS_TAKEOFF_ALT). Every item is reported reached (``mission_reached_now``,
the DO_* items too); a return item ends the mission and hands over to RTL (then LAND and the disarm),
a landing item ends it at the touchdown. ``mission_state`` is PX4's MISSION_CURRENT state: NOT_STARTED,
ACTIVE, PAUSED (another mode took over: MISSION goes on with the current item), COMPLETE (MISSION
starts it again). The failsafe's Pause holds a mission, and Resume flies its current item again from
where the vehicle is.

Frames as the commander's: positions NWU (z up) [m], yaw [rad] about +z, times [s] on the commander's clock.
The runner owns the mission state; what it flies with (the reference, the mode, home, the parameters) is the
commander's, reached through :class:`MissionHost`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

from rossgc_mav.core.frames import wrap_pi
from rossgc_mav.flight.geofence import Geofence
from rossgc_mav.flight.mission_items import (POSITION_ITEMS, MissionDelay, MissionJump, MissionLand, MissionLoiter,
                                             MissionReturn, MissionSetHome, MissionSpeed, MissionTakeoff,
                                             MissionWaypoint, flatten_mission)
from rossgc_mav.flight.mission_legs import (LegTarget, Legs, MISSION_MIN_CLIMB_M, SIGMA_ACC, YAW_RATE_RAD_S, smoothstep,
                                          speed_after)

if TYPE_CHECKING:  # annotations only: the commander imports this module
    from rossgc_mav.flight.commander import CommanderConfig, MissionUploaded

__all__ = ["MissionHost", "MissionRunner", "MIN_LEG_M"]

MIN_LEG_M = 0.2  # a climb or descent shorter than this is no leg of its own (a mission's first climb, an RTL's) [m]


class MissionHost(Protocol):
    """The commander's services a mission flies with (rossgc_mav/flight/commander.py)."""
    config: CommanderConfig  # the parameters in effect
    home_m: np.ndarray  # (3,) NWU [m]; a DO_SET_HOME item moves it
    yaw_rad: float  # the reference heading [rad]; the mission turns it
    mode: str  # the commander's mode (MODES); the mission sets MISSION and, at its end, HOLD

    @property
    def landed(self) -> bool:
        """The land detector says landed at this step."""

    def ref_pos_m(self, t_s: float) -> np.ndarray:
        """(3,) NWU [m]: the reference position at t_s [s]."""

    def fly(self, legs: Legs, speed_m_s: float) -> None:
        """Make ``legs`` the reference's move (peak speed ``speed_m_s`` [m/s]), at the current heading."""

    def hold(self, pos_m: np.ndarray) -> None:
        """No move: the reference stands at ``pos_m`` (3,) NWU [m]."""

    def enter_land(self, s: np.ndarray) -> None:
        """LAND from the vehicle's state ``s`` (12,)."""

    def rtl(self, t_s: float, s: np.ndarray) -> None:
        """RTL from t_s [s] and the vehicle's state ``s`` (12,)."""


@dataclass
class _MissionRun:
    """A mission being flown (mutable, the runner's own): where it is in the flown order and what it does."""
    flown: tuple  # the items in the order flown (flatten_mission)
    speed_m_s: float | None  # in effect (None: MPC_XY_CRUISE)
    pc: int = 0  # index in ``flown`` of the first item not yet done
    phase: str = "plan"  # plan | fly (a stretch) | wait (at its stop, for the vehicle) | hold | loiter | land | done
    climbed: bool = False  # the stretch just flown was the climb of a mission started on the ground
    from_vehicle: bool = False  # the next stretch starts where the vehicle is (a resume), not at the reference
    legs: Legs | None = None  # the stretch being flown (phase fly)
    schedule: list = field(default_factory=list)  # (time [s], flown index): items done on the way
    stop: int = -1  # flown index of the stretch's stop (-1: the climb, no item)
    stop_pos_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hold_until_s: float = 0.0
    stretch: list = field(default_factory=list)  # flown index of each target of the stretch (None: the climb)
    yaw_next: int = 0  # the stretch's next target whose heading change is still to come
    yaw: list = field(default_factory=list)  # (t_a, t_b, psi_a, psi_b) [s, rad]: heading changes under way
    finished: bool = False


class MissionRunner:
    """The uploaded mission and its flight: upload, start, interrupt, resume, ``track`` once per step, and the
    progress for the commander's output (item seqs; -1: none). Not thread-safe, as the commander."""

    def __init__(self, host: MissionHost):
        self._host = host
        self._mission: MissionUploaded | None = None
        self._run: _MissionRun | None = None  # the mission being flown (or interrupted, or finished)
        self.count = 0  # items of the mission, up to its highest seq (0: no mission)
        self.current_seq = -1  # item seq being flown to / next
        self.reached_seq = -1  # last item seq reached
        self.reached_now: list[int] = []  # item seqs reached at this step, in order

    # --- the commander's calls ------------------------------------------------------------------------------
    def new_step(self):
        """A step begins: no item reached at it yet."""
        self.reached_now = []

    def upload(self, mission: MissionUploaded, events) -> str:
        """Take ``mission`` (replacing the one there, not started): why it is refused, or ""."""
        program = mission.program()
        try:
            flatten_mission(program)
        except ValueError as e:
            return str(e)
        self._mission, self._run, self.reached_seq = mission, None, -1
        self.current_seq = program[0].seq if program else -1
        self.count = max((it.seq for it in program), default=-1) + 1
        events.append(f"mission of {len(program)} items accepted")
        return ""

    def clear(self):
        self._mission, self._run, self.current_seq, self.reached_seq, self.count = None, None, -1, -1, 0

    def cannot_start(self, fence: Geofence, s) -> str:
        """Why MISSION is refused, or "": no mission, or (PX4's feasibility check) the first position item whose
        position (from home, for the relative altitudes; NaN x, y from the vehicle's ``s`` (12,)) breaches
        ``fence``."""
        if self._mission is None or not self._mission.program():
            return "mission denied: no mission uploaded"
        home = self._host.home_m
        for it in self._mission.program():
            if isinstance(it, POSITION_ITEMS):
                if why := fence.breach(_item_pos(it, home, s[0:3]), home):
                    return f"mission denied: item {it.seq} outside geofence: {why}"
        return ""

    def start(self, t, s):
        """MISSION at t [s]: go on with an interrupted mission from its current item (PX4's resume), else fly it
        from its first item; the legs are planned at this step's ``track``."""
        host, run = self._host, self._run
        if host.mode == "MISSION" and run is not None and not run.finished:
            return  # already flying it
        if run is None or run.finished:
            self._run = _MissionRun(flatten_mission(self._mission.program()), self._mission.initial_speed_m_s())
            self.reached_seq, self.current_seq = -1, self._run.flown[0].seq
        else:
            run.phase = "plan"
        host.hold(s[0:3].copy() if host.mode == "LAND" else host.ref_pos_m(t))
        host.mode = "MISSION"

    def interrupt(self):
        """The mission stops (a pause): at its resume, the current item is flown again from the vehicle."""
        if self._run is not None and not self._run.finished:
            self._run.phase = "plan"

    def resume(self):
        """MISSION again after a pause: the current item from where the vehicle is (nothing when none is left)."""
        run = self._run
        if run is None or run.finished:
            return
        run.phase, run.from_vehicle = "plan", True
        self._host.mode = "MISSION"

    def state(self) -> str:
        """MISSION_STATES: PX4's MISSION_CURRENT mission_state (paused: interrupted by another mode)."""
        run, mode = self._run, self._host.mode
        if self._mission is None:
            return "NONE"
        if run is None:
            return "NOT_STARTED"
        if run.finished:
            return "COMPLETE"
        return "ACTIVE" if mode == "MISSION" or (run.phase == "land" and mode == "LAND") else "PAUSED"

    def track(self, t, s, events):
        """One step at t [s], vehicle state ``s`` (12,): items done on the way, the stop (wait until the vehicle
        is within the acceptance radius, hold, land), then the next stretch of legs; a landing item ends at
        touchdown. Nothing without a started mission."""
        run, host = self._run, self._host
        if run is None:
            return
        if run.phase == "land":
            if host.mode != "LAND":
                run.phase = "plan"  # the landing was interrupted: fly the landing item again on resume
            elif host.landed:
                self._done(s, events, run.stop)
                self._end(t, events, "mission finished: landed")
            return
        if host.mode != "MISSION" or run.finished:
            return
        run.yaw = [seg for seg in run.yaw if seg[1] > t - 1.0]
        host.yaw_rad = self._yaw(t)
        for _ in range(len(run.flown) + 3):  # items that take no time are done in this step
            if run.phase == "plan":
                self._plan(t, s, events)
                if host.mode != "MISSION" or run.finished:
                    return
            if run.phase == "fly":
                legs = run.legs
                while run.schedule and legs.reach_s(run.schedule[0][0]) <= t:
                    self._done(s, events, run.schedule.pop(0)[1])
                while run.yaw_next < len(run.stretch) and legs.start_s(run.yaw_next) <= t:
                    self._turn(legs, run.yaw_next)  # a heading to turn to on this leg
                    run.yaw_next += 1
                host.yaw_rad = self._yaw(t)
                if t < legs.end_s:
                    return
                run.phase = "wait"
            if run.phase == "wait":
                if not self._at_stop(s) or any(tb > t for _, tb, _, _ in run.yaw):
                    return  # (a stop waits for its heading too)
                it = run.flown[run.stop] if run.stop >= 0 else None
                if it is None:
                    run.climbed, run.phase = True, "plan"
                    continue
                if isinstance(it, MissionLand):
                    host.enter_land(s)
                    run.phase = "land"
                    return
                if isinstance(it, MissionLoiter) and not math.isfinite(it.time_s):
                    run.phase = "loiter"  # unlimited: never reached
                    return
                hold = it.hold_s if isinstance(it, MissionWaypoint) else it.time_s if isinstance(it, MissionLoiter) else 0.0
                run.phase, run.hold_until_s = "hold", t + (hold or 0.0)
            if run.phase == "hold":
                if t < run.hold_until_s:
                    return
                self._done(s, events, run.stop)
                run.phase = "plan"
                continue
            return

    # --- the flight -----------------------------------------------------------------------------------------
    def _at_stop(self, s) -> bool:
        """The vehicle is close enough to the stretch's stop: within the item's acceptance radius (3-D), or
        for the climb of a mission started on the ground, within takeoff_reached_m of its altitude."""
        run = self._run
        if run.stop < 0:
            return abs(s[2] - run.stop_pos_m[2]) <= self._host.config.takeoff_reached_m
        return bool(np.linalg.norm(s[0:3] - run.stop_pos_m) <= run.flown[run.stop].acceptance_m)

    def _plan(self, t, s, events):
        """From the current item: do the items that take no time, then plan the next stretch (the legs to the
        next stop: a waypoint with a hold, a takeoff, loiter or landing, or the last position before an item
        that is no position) as the host's move, or hold for a delay, or hand over to the RTL, or end."""
        run, host = self._run, self._host
        start = s[0:3].copy() if run.from_vehicle else host.ref_pos_m(t)
        run.from_vehicle = False
        just_climbed, run.climbed = run.climbed, False
        flown = run.flown
        while run.pc < len(flown) and isinstance(flown[run.pc], (MissionSpeed, MissionJump, MissionSetHome)):
            self._done(s, events, run.pc)
        if run.pc >= len(flown):
            self._end(t, events, "mission finished")
            return
        it = flown[run.pc]
        host.hold(start)
        if isinstance(it, MissionReturn):
            self._done(s, events, run.pc)
            self._end(t, events, "mission finished: returning to launch", hold=False)
            host.rtl(t, s)
            return
        if isinstance(it, MissionDelay):
            run.stop, run.phase, run.hold_until_s = run.pc, "hold", t + it.delay_s
            return
        if host.landed and not just_climbed:
            if isinstance(it, MissionLand):  # on the ground already
                self._done(s, events, run.pc)
                self._end(t, events, "mission finished: landed")
                return
            z = _item_pos(it, host.home_m, start)[2]
            if not isinstance(it, MissionTakeoff):
                z = max(z, start[2] + MISSION_MIN_CLIMB_M)
            if z - start[2] > MIN_LEG_M:  # climb where the vehicle is first, then fly
                run.stop, run.stop_pos_m = -1, np.array([start[0], start[1], z])
                self._fly(t, start, [(LegTarget(run.stop_pos_m, self._speed(run.speed_m_s), 0.0), None)], [])
                return
        targets, schedule, home, speed = [], [], host.home_m.copy(), run.speed_m_s
        here = start
        for j in range(run.pc, len(flown)):
            it = flown[j]
            if isinstance(it, (MissionSpeed, MissionJump)) or (isinstance(it, MissionSetHome) and it.pos_m is not None):
                schedule.append((len(targets) - 1, j))  # done when the target before it is reached
                if isinstance(it, MissionSpeed):
                    speed = speed_after(speed, it)
                elif isinstance(it, MissionSetHome):
                    home = np.asarray(it.pos_m, float)
                continue
            if not isinstance(it, POSITION_ITEMS):
                break  # a delay, a return, or a home where the vehicle will be: the stretch stops before it
            here = _item_pos(it, home, here)
            through = isinstance(it, MissionWaypoint) and it.hold_s is None
            targets.append((LegTarget(here, self._speed(speed), it.acceptance_m if through else 0.0), j))
            if not through:
                break
        targets[-1] = (dataclasses.replace(targets[-1][0], corner_m=0.0), targets[-1][1])  # the stretch ends at rest
        run.stop, run.stop_pos_m = targets[-1][1], targets[-1][0].pos_m
        self._fly(t, start, targets, [(k, j) for k, j in schedule if k < len(targets) - 1])

    def _fly(self, t, start, targets, schedule):
        """Fly ``targets`` [(LegTarget, flown index or None)] from ``start`` (3,) NWU [m] at t [s]; ``schedule``:
        (target index, flown index) of the items done when that target is reached (the stop's own are done
        after the stop)."""
        run, c = self._run, self._host.config
        run.legs = Legs(start, [g for g, _ in targets], t, c.acc_hor_m_s2, c.jerk_auto_m_s3, c.max_climb_m_s,
                        c.max_descent_m_s)
        self._host.fly(run.legs, max(g.speed_m_s for g, _ in targets))
        done = [(k, j) for k, (_, j) in enumerate(targets[:-1])] + list(schedule)
        run.schedule = sorted(done, key=lambda x: x[1])  # in flown order (their reach times follow it)
        run.stretch, run.yaw_next, run.phase = [j for _, j in targets], 0, "fly"

    def _turn(self, legs: Legs, k: int):
        """The heading change of the stretch's target k (if it has a yaw): a smoothstep from where the last
        one ends, over its leg, at most MPC_YAWRAUTO_MAX."""
        run = self._run
        j = run.stretch[k]
        want = getattr(run.flown[j], "yaw_rad", None) if j is not None else None
        if want is None or not math.isfinite(want):
            return
        psi = run.yaw[-1][3] if run.yaw else self._host.yaw_rad
        ta = max(legs.start_s(k), run.yaw[-1][1] if run.yaw else -math.inf)
        dpsi = wrap_pi(want - psi)
        tb = ta + max(legs.reach_s(k) - legs.start_s(k), SIGMA_ACC * abs(dpsi) / YAW_RATE_RAD_S, 1e-3)
        run.yaw.append((ta, tb, psi, psi + dpsi))

    def _yaw(self, t) -> float:
        """The heading [rad] of the stretch at t [s]: its yaw changes, each a smoothstep."""
        psi = self._host.yaw_rad
        for ta, tb, pa, pb in self._run.yaw:
            if t >= ta:
                psi = pa + (pb - pa) * smoothstep((t - ta) / (tb - ta))
        return psi

    def _speed(self, speed) -> float:
        """The cruise speed [m/s] for the mission's ``speed`` (None: MPC_XY_CRUISE), at most MPC_XY_VEL_MAX."""
        c = self._host.config
        return min(speed or c.cruise_speed_m_s, c.max_speed_m_s)

    def _done(self, s, events, k: int):
        """Flown item k is done: reached (reported), its effect applied, and the next is the current."""
        run = self._run
        it = run.flown[k]
        if isinstance(it, MissionSpeed):
            run.speed_m_s = speed_after(run.speed_m_s, it)
        elif isinstance(it, MissionSetHome):
            self._host.home_m = np.asarray(it.pos_m, float).copy() if it.pos_m is not None else s[0:3].copy()
            events.append("home set")
        run.pc = k + 1
        self.reached_seq = it.seq
        self.reached_now.append(it.seq)
        events.append(f"reached mission item {it.seq}")
        if run.pc < len(run.flown):
            self.current_seq = run.flown[run.pc].seq

    def _end(self, t, events, why: str, hold: bool = True):
        """The mission is finished at t [s]: HOLD at the reference (unless a return or landing flies on)."""
        run, host = self._run, self._host
        run.finished, run.phase, run.schedule = True, "done", []
        events.append(why)
        if hold and host.mode == "MISSION":
            host.hold(host.ref_pos_m(t))
            host.mode = "HOLD"


def _item_pos(it, home, here) -> np.ndarray:
    """(3,) NWU [m] of a position item: NaN x, y are ``here``'s; a landing at ``here``'s altitude; an altitude
    above home on ``home``."""
    p = np.asarray(it.pos_m, float).copy()
    here = np.asarray(here, float)
    p[0:2] = np.where(np.isfinite(p[0:2]), p[0:2], here[0:2])
    if isinstance(it, MissionLand):
        p[2] = here[2]
    elif getattr(it, "above_home", False):
        p[2] += home[2]
    return p
