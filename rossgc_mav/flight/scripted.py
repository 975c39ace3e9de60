"""A whole flight with no ground station, from the ground as PX4 SITL starts: the service's own
pilot drives the :class:`~rossgc_mav.flight.commander.Commander` the way a ground station would.

Phases (:attr:`ScriptedFlight.phase`, each start time in :attr:`ScriptedFlight.times`):
  preflight  disarmed, motors off; once the estimate passes the commander's arming checks
             (healthy and converged: never before the first GPS fix) it arms and takes off
  takeoff    the commander's TAKEOFF to ``plan.takeoff_alt_m`` above home (None: no takeoff, the
             path starts from where the vehicle is)
  hover      HOLD at the takeoff point for ``plan.hover_s``
  path       the path (a PathReference in world coordinates, optionally governed) flown as offboard
             setpoints, one per step, until :meth:`ScriptedFlight.finish` (or its end with
             ``plan.land_at_end``): through the commander's setpoint shaper, except a governed path
             (the certified governor has the last word: it already moves the setpoint only as far as
             keeps V <= fraction * c)
  landing    LAND; the land detector disarms after touchdown (COM_DISARM_LAND)
  landed     disarmed after the landing
  aborted    disarmed by anything else (a crash cut, a failsafe's disarm)
  handed over  a ground station took over (GCS mode: its HOLD, LAND, RTL, mode, goto or disarm)
Without a path it takes off, hovers and holds until finished.

It is the service's commanded reference (rossgc_mav.flight.ports.GcsReference): the failsafe's
commands (Pause, Resume, Land ...) go to its commander as in GCS mode, and a LAND stays a LAND.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.commanded import CommanderSeat
from rossgc_mav.flight.commander import Arm, CommanderConfig, CommanderOutput, Land, SetMode, Setpoint, Takeoff
from rossgc_mav.flight.messages import Estimate, ReferenceSample, StepRecord
from rossgc_mav.flight.reference import Governor, PathReference

__all__ = ["FlightPlan", "FlightScript", "PHASES", "ScriptedFlight"]

PHASES = ("preflight", "takeoff", "hover", "path", "landing", "landed", "aborted", "handed over")
_SEVERITY_INFO, _SEVERITY_WARNING = 6, 4


@dataclass(frozen=True)
class FlightPlan:
    takeoff_alt_m: float | None = 2.0  # above home [m]; None: no takeoff
    hover_s: float = 3.0  # held at the takeoff point before the path [s]
    land_at_end: bool = False  # land by itself at the path's end (else: at finish())

    def __post_init__(self):
        alt = self.takeoff_alt_m
        if alt is not None and not (math.isfinite(alt) and 0.0 < alt <= 100.0):
            raise ValueError(f"takeoff altitude must lie in (0, 100] m, found {self.takeoff_alt_m}")
        if not (math.isfinite(self.hover_s) and self.hover_s >= 0.0):
            raise ValueError(f"hover time must be >= 0 s, found {self.hover_s}")


class FlightScript:
    """The pilot of a flight from the ground (module docstring): which commands to give the commander
    at each step and what its answers mean. Run by :class:`ScriptedFlight` (no ground station) or by
    GCS mode's CommandedReference (gcs/reference.py), where a ground station's HOLD, LAND, RTL, mode
    change, goto or disarm takes the vehicle over (:meth:`hand_over`: the script gives no more commands).

    ``on_event`` ((t_s, text, MAV_SEVERITY) -> None), set by the stack to the loop's ``event`` (the
    flight log and STATUSTEXT), gets the commander's events and the phase changes.
    """

    def __init__(self, path: PathReference | None = None, plan: FlightPlan = FlightPlan()):
        self.path, self.plan = path, plan
        self.on_event: Callable[[float, str, int], None] | None = None
        self.phase = "preflight"
        self.times: dict[str, float] = {}  # phase -> the time it started [s]
        self.events: list[tuple[float, str]] = []
        self._finish = False
        self._denied = ""  # the last arming denial announced

    @property
    def governor(self) -> Governor | None:
        """The path's governor (the stack binds a lifted certificate's state to it)."""
        return None if self.path is None else self.path.governor

    def finish(self) -> None:
        """End the path: land at the next step (or, still on the ground, never take off)."""
        self._finish = True

    @property
    def done(self) -> bool:
        return self.phase in ("landed", "aborted", "handed over")

    def hand_over(self, t: float, why: str) -> None:
        """A ground station took over: no more commands from the script."""
        if not self.done:
            self._enter(t, "handed over")
            self._say(t, f"scripted flight handed over: {why}", _SEVERITY_INFO)

    def commands(self, t: float, est: Estimate, last: CommanderOutput | None) -> tuple[tuple, ReferenceSample | None]:
        """The commands of this step (``last``: the commander's previous output), and the path's sample
        when it is flying."""
        if self.phase == "preflight":
            if self._finish or last is None or not last.estimate_converged:
                return (), None
            alt = self.plan.takeoff_alt_m
            return ((Arm(),) if alt is None else (Arm(), Takeoff(alt))), None
        if self.phase == "takeoff" and last.mode == "HOLD":
            self._enter(t, "hover")
        if self.phase == "hover" and t - self.times["hover"] >= self.plan.hover_s:
            if self.path is None:
                return (), None
            self._enter(t, "path")
            return self._fly_path(t, est, first=True)
        if self.phase == "path":
            return self._fly_path(t, est, first=False)
        if self.phase == "hover" and self._finish:
            self._enter(t, "landing")
            return (Land(),), None
        return (), None

    def _fly_path(self, t: float, est: Estimate, first: bool) -> tuple[tuple, ReferenceSample | None]:
        sample = self.path.sample_for(t, est)
        if self._finish or (self.plan.land_at_end and sample.done):
            self._enter(t, "landing")
            return (Land(),), sample
        sp = Setpoint(tuple(float(x) for x in sample.state[0:3]), float(sample.state[5]),
                      governed=self.path.governor is not None)  # a governed path: the governor's word is last
        return ((sp, SetMode("OFFBOARD")) if first else (sp,)), sample

    def react(self, t: float, commands: tuple, verdicts: tuple, out: CommanderOutput) -> None:
        """Phase changes and announcements from the commander's answer (``verdicts``: the script's
        commands' own, in order)."""
        for e in out.events:
            self._say(t, e, _SEVERITY_INFO)
        for c, v in zip(commands, verdicts):
            if isinstance(c, Arm) and v.accepted:
                self._enter(t, "hover" if self.plan.takeoff_alt_m is None else "takeoff")
            elif not v.accepted and v.reason != self._denied:
                self._denied = v.reason
                self._say(t, v.reason, _SEVERITY_WARNING)
        if self.phase not in ("preflight", "landed", "aborted", "handed over") and not out.armed:
            self._enter(t, "landed" if self.phase == "landing" else "aborted")

    def _enter(self, t: float, phase: str) -> None:
        self.phase = phase
        self.times.setdefault(phase, t)
        self._say(t, f"scripted flight: {phase}", _SEVERITY_INFO)

    def _say(self, t: float, text: str, severity: int) -> None:
        self.events.append((t, text))
        if self.on_event is not None:
            self.on_event(t, text, severity)


class ScriptedFlight(FlightScript, CommanderSeat):
    """A :class:`FlightScript` flown with no ground station: its own commander seat.

    Parameters
    ----------
    arming : the link's arming arbiter (asked for the commander's armed state every step).
    path, plan : the script's (:class:`FlightScript`).
    certificate_ok : a verified certificate is loaded (the commander's arming check).
    config : the commander's parameters (PX4 names).
    """

    def __init__(self, arming: ArmingArbiter, path: PathReference | None = None, plan: FlightPlan = FlightPlan(), *,
                 certificate_ok: bool, config: CommanderConfig | None = None):
        FlightScript.__init__(self, path, plan)
        CommanderSeat.__init__(self, arming, certificate_ok=certificate_ok, config=config)

    def sample_for(self, t_s: float, est: Estimate) -> ReferenceSample:
        """The commander's reference for this step, after the script's commands."""
        commands, sample = self.commands(t_s, est, self.last)
        out, _ = self._update(t_s, est, commands)
        self.react(t_s, commands, out.verdicts, out)
        lam, done = (0.0, False) if sample is None else (sample.lam, sample.done)
        return ReferenceSample(t_s, np.asarray(out.reference, dtype=float), lam, done)

    def after_send(self, rec: StepRecord) -> None:
        """Nothing to exchange: the script's commands are decided inside the step."""

    @property
    def last_heard_s(self) -> float | None:
        return None  # no ground station: no GCS-loss failsafe
