"""The GCS face as the service's reference source: ground stations and APIs (MAVSDK, QGroundControl,
MAVProxy) arm, take off, land, fly setpoints and missions, and the control loop follows.

A control step has two halves (rossgc_mav.flight.ports: Reference, AfterSend):
- :meth:`CommandedReference.sample_for`, inside the timed sensor -> actuator window: the commander
  (rossgc_mav/flight/commander.py, pure) runs on the loop's estimate and land detection
  (:meth:`CommandedReference.on_landing`, given by the loop before) with the commands received after
  the previous step and the failsafe's, asks the arming arbiter for its armed state, and returns its
  reference. When the arbiter has disarmed the link under an armed commander (a crash cut), the
  commander is disarmed too (a forced Disarm among the failsafe's commands);
- :meth:`CommandedReference.after_send`, once the actuator command is out: the socket work of the
  GCS face (rossgc_mav/gcs/face.py) - answers to those commands, announcements, telemetry, and the
  poll for new commands. A command therefore takes effect at the step after it was received.

Telemetry's estimator health is the estimate's own while armed; disarmed, it also needs the
commander's convergence check (so that a ground station's "armable" means arming is accepted).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.commanded import CommanderSeat
from rossgc_mav.flight.commander import (CommanderConfig, CommanderInputs, CommanderOutput, Disarm, Goto, Hold, Land,
                                         ReturnToLaunch, SetMode, Takeoff)
from rossgc_mav.flight.scripted import FlightScript
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.telemetry import Telemetry
from rossgc_mav.flight.messages import Estimate, ReferenceSample, StepRecord

__all__ = ["CommandedReference", "TAKEOVER"]

TAKEOVER = (Takeoff, Land, Hold, ReturnToLaunch, SetMode, Goto, Disarm)  # a ground station's: ends a script


class CommandedReference(CommanderSeat):
    """Parameters
    ----------
    face : GcsFace (already bound).
    arming : the simulator link's arming arbiter; it is asked for the commander's armed state every
        step (disarmed = motors off).
    certificate_ok : a verified certificate is loaded (arming needs it).
    config : the commander's parameters (PX4 names), default CommanderConfig().
    script : optional flight from the ground (flight.scripted.FlightScript: ``rossgc serve --setpoint``
        / ``--trajectory`` with the face on): its commands go first each step; a ground station's
        HOLD, LAND, RTL, mode change, goto, takeoff or disarm, once accepted, takes over from it.
    """

    def __init__(self, face: GcsFace, arming: ArmingArbiter, *, certificate_ok: bool,
                 config: CommanderConfig | None = None, script: FlightScript | None = None):
        super().__init__(arming, certificate_ok=certificate_ok, config=config)
        self.face, self.script = face, script
        self._received: tuple = ()  # commands of the face's last poll, for the next step
        self._unsent: tuple[CommanderOutput, CommanderInputs] | None = None  # a step whose answers are due

    @property
    def governor(self):
        """The script's path governor, if any (the stack binds a lifted certificate's state to it)."""
        return None if self.script is None else self.script.governor

    def sample_for(self, t_s: float, est: Estimate) -> ReferenceSample:
        """The commander's reference (12,) for the loop's Estimate at t_s [s] (state, health and
        covariance are used even while unhealthy: arming checks and telemetry need them)."""
        received, self._received = self._received, ()
        scripted, sample = ((), None) if self.script is None or self.script.done else \
            self.script.commands(t_s, est, self.last)
        out, inputs = self._update(t_s, est, scripted + received)
        k = len(scripted)
        if self.script is not None:
            self.script.react(t_s, scripted, out.verdicts[:k], out)
            taken = next((c for c, v in zip(received, out.verdicts[k:]) if v.accepted and isinstance(c, TAKEOVER)), None)
            if taken is not None:
                self.script.hand_over(t_s, f"ground station {type(taken).__name__}")
        self._unsent = (replace(out, verdicts=out.verdicts[k:]), inputs)  # the face answers its own
        lam, done = (0.0, False) if sample is None else (sample.lam, sample.done)
        return ReferenceSample(t_s, np.asarray(out.reference, dtype=float), lam, done)

    def after_send(self, rec: StepRecord) -> None:
        """The face's socket work, off the sensor -> actuator window: answer the step's commands,
        announce its events, publish telemetry, then poll for the commands of the next step."""
        if self._unsent is not None:
            out, inputs = self._unsent
            self._unsent = None
            self.face.answer(out.verdicts)  # (the failsafe's own commands get no verdict, no ACK)
            for e in out.events:
                self.face.announce(e, mav.MAV_SEVERITY_CRITICAL if e in out.critical_events else mav.MAV_SEVERITY_INFO)
            healthy = inputs.estimator_healthy and (out.armed or out.estimate_converged)
            self.face.publish(Telemetry.from_commander(out, inputs.state, healthy, self.certificate_ok,
                                                       state_std=inputs.state_std, thrust_N=rec.control.thrust_N))
        self._received = self.face.poll()  # (the face drops, and counts, commands never answered)

    @property
    def last_heard_s(self) -> float | None:
        """Wall clock [s] (the face's) of the last message a ground station sent, None before any."""
        return self.face.last_heard_s

    def close(self) -> None:
        self.face.close()

