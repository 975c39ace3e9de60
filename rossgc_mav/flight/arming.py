"""Who arms the vehicle: one owner of the simulator link's ``armed`` flag.

Three parts want the motors on or off: the service (armed while a run flies, disarmed when it
ends), the GCS commander (its armed state, every step, in GCS mode) and the failsafe (DISARM after
a failsafe landing, without a commander). They ask :class:`ArmingArbiter`; nothing else writes
``link.armed``. A request takes effect with the next message the link sends (actuators, heartbeat):
disarmed, the simulator zeroes the motors.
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

    @property
    def armed(self) -> bool:
        return bool(self._link.armed)

    def request(self, armed: bool) -> None:
        """Arm (True) or disarm (False) from the next message the link sends on."""
        self._link.armed = bool(armed)
