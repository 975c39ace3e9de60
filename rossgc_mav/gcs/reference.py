"""The GCS face as the service's reference source: ground stations and APIs (MAVSDK, QGroundControl,
MAVProxy) arm, take off, land, fly setpoints and missions, and the control loop follows.

Each control step :meth:`CommandedReference.sample_for` polls the GCS face (rossgc_mav/gcs.py), runs the
commander (rossgc_mav/commander.py) on the estimate, answers and announces, publishes telemetry,
arms or disarms the simulator link, and returns the commander's reference. It has the interface of
``reference.PathReference`` for the loop, so the ControlLoop is unchanged (``sample_for(t_s, estimate)``, which the loop calls with the Estimate it already made).
"""
from __future__ import annotations

import numpy as np

from rossgc_mav.flight.commander import Commander, CommanderConfig, CommanderInputs
from rossgc_mav.gcs.face import GcsFace, Telemetry
from rossgc_mav.flight.messages import ReferenceSample

__all__ = ["CommandedReference"]


class CommandedReference:
    """Parameters
    ----------
    face : GcsFace (already bound).
    link : simulator link; its ``armed`` flag follows the commander (disarmed = motors off).
    certificate_ok : a verified certificate is loaded (arming needs it).
    """

    def __init__(self, face: GcsFace, link, *, certificate_ok: bool, config: CommanderConfig | None = None):
        self.face, self.link = face, link
        self.certificate_ok = certificate_ok
        self.commander = Commander(config or CommanderConfig())
        self.last = None  # CommanderOutput of the last step
        self._injected: list = []  # commands from the failsafe, given to the commander next step

    def sample_for(self, t_s: float, est) -> ReferenceSample:
        """The commander's reference for the loop's Estimate (state, health and covariance are used
        even while unhealthy: arming checks and telemetry need them)."""
        state = est.state if np.all(np.isfinite(est.state)) else np.zeros(12)
        from_face = self.face.poll()
        injected, self._injected = tuple(self._injected), []
        out = self.commander.update(t_s, CommanderInputs(state, est.healthy, self.certificate_ok,
                                                         from_face + injected))
        self.face.answer(out.verdicts[:len(from_face)])  # the failsafe's own commands get no ACK
        for e in out.events:
            self.face.announce(e)
        self.face.publish(Telemetry.from_commander(out, state, est.healthy, self.certificate_ok,
                                                   state_std=np.sqrt(np.maximum(est.cov_diag, 0.0))))
        self.link.armed = out.armed
        self.last = out
        return ReferenceSample(t_s, np.asarray(out.reference, dtype=float), 0.0, False)

    def inject(self, command) -> None:
        """Give the commander a command of the service's own (the failsafe's Hold/Land/RTL/Disarm)."""
        self._injected.append(command)

    def close(self) -> None:
        self.face.close()
