"""What every commander-driven reference shares (GCS mode's gcs.reference.CommandedReference, the
scripted flight flight.scripted.ScriptedFlight): one :class:`~rossgc_mav.flight.commander.Commander`
in the control step, the failsafe's commands (unanswered), the crash cut passed on as a forced
disarm, the land detection, and the commander's armed state handed to the arming arbiter.
"""
from __future__ import annotations

from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.commander import (Commander, CommanderConfig, CommanderInputs, CommanderOutput, Disarm,
                                         inputs_from_estimate)
from rossgc_mav.flight.land_detector import LandDetection
from rossgc_mav.flight.messages import Estimate

__all__ = ["CommanderSeat"]


class CommanderSeat:
    """Parameters
    ----------
    arming : the link's arming arbiter; asked for the commander's armed state every step.
    certificate_ok : a verified certificate is loaded (the commander's arming check).
    config : the commander's parameters (PX4 names), default CommanderConfig().
    """

    def __init__(self, arming: ArmingArbiter, *, certificate_ok: bool, config: CommanderConfig | None = None):
        self.arming, self.certificate_ok = arming, certificate_ok
        self.commander = Commander(config or CommanderConfig())
        self.last: CommanderOutput | None = None  # the commander's output of the last step
        self._injected: list = []  # commands from the failsafe, given to the commander next step
        self._landing = LandDetection.on_ground(0.0)  # until the loop's first: landed, as disarmed

    def _update(self, t_s: float, est: Estimate, commands: tuple) -> tuple[CommanderOutput, CommanderInputs]:
        """One commander step on the loop's Estimate with ``commands`` (answered in order) and the
        failsafe's; the arbiter gets its armed state."""
        injected, self._injected = tuple(self._injected), []
        if self.armed and not self.arming.armed:  # the arbiter cut the motors (a crash)
            injected += (Disarm(force=True),)
        inputs = inputs_from_estimate(est, self.certificate_ok, commands, injected, self._landing)
        out = self.commander.update(t_s, inputs)
        self.arming.request(out.armed)
        self.last = out
        return out, inputs

    @property
    def armed(self) -> bool:
        return bool(self.last is not None and self.last.armed)

    @property
    def landed(self) -> bool:
        return self.last is None or self.last.landed_state == "ON_GROUND"

    def on_landing(self, detection: LandDetection) -> None:
        """The land detection of the coming step (the loop's, before ``sample_for``)."""
        self._landing = detection

    def inject(self, command) -> None:
        """Give the commander a command of the service's own (the failsafe's Pause, Resume, Hold, Land,
        RTL, Disarm): it goes in the commander's failsafe commands of the next step, unanswered."""
        self._injected.append(command)
