"""The failsafe (rossgc_mav/failsafe.py, pure) in the running loop: what it reads, what it changes.

Each control step :meth:`FailsafeSupervisor.step` feeds the failsafe the data age (sensor time
since the previous control step: one step per IMU/state sample, so lost samples age it; slower
streams such as GPS count through the estimate's health, which needs GPS <= 0.5 s old), the
estimate's health, the ground-station link age (with a GCS face: its wall clock, ``clock``,
minus the last time a ground station was heard), armed and landed (the commander's landed state;
without a commander the land detector's, given by :meth:`FailsafeSupervisor.on_landing` before
each step); it announces every transition, and applies the decision:
- ``allow_nn`` False: the loop flies PD only;
- with the GCS commander (``CommandedReference``): the decision's command (Pause, Resume, Hold,
  Land, RTL, Disarm) goes to the commander, which then owns the reference (and asks for the disarm);
- without it: HOLD / LAND replace the reference by :func:`failsafe.failsafe_reference` (hold
  where the vehicle was when the hold began, then descend), DISARM asks the arming arbiter to
  turn the motors off.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.failsafe.policy import Action, Failsafe, FailsafeConfig, FailsafeDecision, FailsafeInputs, failsafe_reference
from rossgc_mav.flight.land_detector import LandDetection
from rossgc_mav.flight.messages import Estimate, ReferenceSample
from rossgc_mav.flight.ports import Announce, GcsCommands

__all__ = ["FailsafeStep", "FailsafeSupervisor"]


@dataclass(frozen=True)
class FailsafeStep:
    decision: FailsafeDecision
    reference: ReferenceSample | None  # replaces the loop's reference when set


class FailsafeSupervisor:
    """Parameters
    ----------
    arming : the link's arming arbiter (asked to disarm on DISARM without a commander; its state is
        the failsafe's ``armed`` input then).
    commanded : optional GCS commander (gcs.reference.CommandedReference, GCS mode): commands go to it.
    config : the failsafe's thresholds and GCS-loss action.
    ground_z_m : ground height in the paper frame [m] (the failsafe descent's floor).
    clock : () -> wall-clock time [s] on which ``commanded.last_heard_s`` is stamped (the GCS face's
        clock: time.monotonic unless a test gives the face another).
    """

    def __init__(self, arming: ArmingArbiter, *, commanded: GcsCommands | None = None,
                 config: FailsafeConfig = FailsafeConfig(), ground_z_m: float = 0.0,
                 clock: Callable[[], float] = time.monotonic):
        self.failsafe = Failsafe(config)
        self.arming, self.commanded, self.ground_z_m, self.clock = arming, commanded, ground_z_m, clock
        self._hold_state: np.ndarray | None = None
        self._last_action = Action.NONE
        self._seen_healthy = False
        self._landed = False  # the land detector's, without a commander
        self._t_prev: float | None = None

    def on_landing(self, detection: LandDetection) -> None:
        """This step's land detection (the failsafe's ``landed`` without a commander)."""
        self._landed = detection.landed

    def step(self, t_s: float, est: Estimate, announce: Announce) -> FailsafeStep:
        """The failsafe's decision for the control step at t_s [s] on the estimate ``est``; every
        transition goes to ``announce(t_s, text, severity)``."""
        c = self.commanded
        if c is not None:
            gcs_age = None if c.last_heard_s is None else self.clock() - c.last_heard_s
            armed, landed = c.armed, c.landed
        else:  # armed from the start: supervise once the estimate has converged (a start is no failure)
            self._seen_healthy = self._seen_healthy or est.healthy
            gcs_age, armed, landed = None, self.arming.armed and self._seen_healthy, self._landed
        age = 0.0 if self._t_prev is None else max(0.0, t_s - self._t_prev)
        self._t_prev = t_s
        d = self.failsafe.update(t_s, FailsafeInputs(age, est.healthy, gcs_age, armed, landed))
        for e in d.events:
            announce(t_s, e.text, e.severity)
        if d.action != self._last_action:  # hold where the vehicle is when an action begins
            self._hold_state = np.asarray(est.state, dtype=float).copy() if np.all(np.isfinite(est.state)) else None
            self._last_action = d.action
        if c is not None:
            if d.command is not None:
                c.inject(d.command)
            return FailsafeStep(d, None)
        if d.action == Action.DISARM:
            self.arming.request(False)
        if d.action in (Action.HOLD, Action.LAND) and self._hold_state is not None:
            return FailsafeStep(d, ReferenceSample(t_s, failsafe_reference(d, self._hold_state, self.ground_z_m),
                                                   0.0, False))
        return FailsafeStep(d, None)
