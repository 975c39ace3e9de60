"""Who arms the vehicle: one owner of the simulator link's ``armed`` flag.

Four parts want the motors on or off: the service (armed while a run flies, disarmed when it
ends), the GCS commander (its armed state, every step, in GCS mode), the failsafe (DISARM after
a failsafe landing, without a commander) and the crash detector (motors off at once). They ask
:class:`ArmingArbiter`; nothing else writes ``link.armed``. A request takes effect with the next
message the link sends (actuators, heartbeat): disarmed, the simulator zeroes the motors, and the
control loop sends zero commands.

A cut (:meth:`ArmingArbiter.cut`, a crash) is latched: requests to arm are refused until someone
has requested a disarm, so an owner that still believes the vehicle armed (the commander, until it
learns of the cut) cannot restart the motors; the next arming after that is a new one.
"""
from __future__ import annotations

from rossgc_mav.flight.ports import SimulatorLink

__all__ = ["ArmingArbiter"]


class ArmingArbiter:
    """The armed state of one simulator link.

    Parameters
    ----------
    link : the simulator link whose ``armed`` flag this arbiter owns.
    """

    def __init__(self, link: SimulatorLink):
        self._link = link
        self._cut = False

    @property
    def armed(self) -> bool:
        return bool(self._link.armed)

    def request(self, armed: bool) -> None:
        """Arm (True) or disarm (False) from the next message the link sends on; an arm request
        after a :meth:`cut` is refused until a disarm has been requested."""
        if not armed:
            self._cut = False
        self._link.armed = bool(armed) and not self._cut

    def cut(self) -> None:
        """Motors off now, and refuse to arm until the next disarm request (a crash)."""
        self._cut = True
        self._link.armed = False
