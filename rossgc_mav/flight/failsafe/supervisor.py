"""The failsafe (rossgc_mav/failsafe.py, pure) in the running loop: what it reads, what it changes.

Each control step :meth:`FailsafeSupervisor.step` feeds the failsafe the data age (sensor time
since the previous control step: one step per IMU/state sample, so lost samples age it; slower
streams such as GPS count through the estimate's health, which needs GPS <= 0.5 s old), the
estimate's health, the ground-station link age (with a GCS face), armed and landed; it
announces every transition, and applies the decision:
- ``allow_nn`` False: the loop flies PD only;
- with the GCS commander (``CommandedReference``): the decision's command (Hold, Land, RTL,
  Disarm) goes to the commander, which then owns the reference;
- without it: HOLD / LAND replace the reference by :func:`failsafe.failsafe_reference` (hold
  where the vehicle was when the hold began, then descend), DISARM turns the motors off.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rossgc_mav.flight.failsafe.policy import Action, Failsafe, FailsafeConfig, FailsafeDecision, FailsafeInputs, failsafe_reference
from rossgc_mav.flight.messages import ReferenceSample

__all__ = ["FailsafeStep", "FailsafeSupervisor"]


@dataclass(frozen=True)
class FailsafeStep:
    decision: FailsafeDecision
    reference: ReferenceSample | None  # replaces the loop's reference when set


class FailsafeSupervisor:
    """Parameters
    ----------
    link : simulator link (``armed`` is cleared on DISARM).
    commanded : optional CommandedReference (GCS mode): commands go to its commander.
    ground_z_m : ground height in the paper frame [m] (the failsafe descent's floor).
    """

    def __init__(self, link, *, commanded=None, config: FailsafeConfig = FailsafeConfig(), ground_z_m: float = 0.0):
        self.failsafe = Failsafe(config)
        self.link, self.commanded, self.ground_z_m = link, commanded, ground_z_m
        self._hold_state: np.ndarray | None = None
        self._last_action = Action.NONE
        self._seen_healthy = False
        self._t_prev: float | None = None

    def step(self, t_s: float, est, announce) -> FailsafeStep:
        c = self.commanded
        if c is not None:
            face = c.face
            gcs_age = None if face.last_heard_s is None else face._clock() - face.last_heard_s
            armed = bool(c.last is not None and c.last.armed)
            landed = c.last is None or c.last.landed_state == "ON_GROUND"
        else:  # armed from the start: supervise once the estimate has converged (a start is no failure)
            self._seen_healthy = self._seen_healthy or est.healthy
            gcs_age, armed, landed = None, bool(self.link.armed) and self._seen_healthy, False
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
            self.link.armed = False
        if d.action in (Action.HOLD, Action.LAND) and self._hold_state is not None:
            return FailsafeStep(d, ReferenceSample(t_s, failsafe_reference(d, self._hold_state, self.ground_z_m),
                                                   0.0, False))
        return FailsafeStep(d, None)
