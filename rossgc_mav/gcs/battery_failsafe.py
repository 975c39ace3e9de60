"""The low-battery failsafe as PX4's commander has it: COM_LOW_BAT_ACT read against the pack's warning
level (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR: rossgc_mav.gcs.battery), one decision per level.
Pure: no sockets, no clock of its own; the face (rossgc_mav/gcs/face.py) feeds it every published step
and carries out what it decides.

What each level does, by COM_LOW_BAT_ACT (PX4's Failsafe::fromBatteryWarningActParam):
    COM_LOW_BAT_ACT                  LOW     CRITICAL   EMERGENCY
    0 warning (PX4's default)        warn    warn       warn
    1 return (deprecated in PX4)     warn    RTL        RTL
    2 land                           warn    LAND       LAND
    3 return, then land              warn    RTL        LAND
Each level is decided once, when the pack first reaches it: a STATUSTEXT always (LOW "Low battery
level! Return advised", as PX4), the mode change only while armed and not already flying it or
something more severe (no RTL while landing). Armed on the ground, an RTL would climb: it is a LAND
there (which disarms). An RTL the commander refuses falls back to LAND (:meth:`BatteryFailsafe.refused`),
as PX4 lands when it cannot return. Arming is refused at CRITICAL or worse (:func:`arm_refusal`, PX4's
battery prearm check).

Not as PX4: the action is taken at once (PX4 first holds for COM_FAIL_ACT_T, 5 s by default, for the
pilot to take over); a mode the user chooses afterwards stands until the next level.
"""
from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import Land, ReturnToLaunch
from rossgc_mav.gcs.battery import WARNINGS

__all__ = ["BatteryInputs", "BatteryDecision", "BatteryFailsafe", "arm_refusal", "ACTIONS"]

ACTIONS = {0: "warning", 1: "return", 2: "land", 3: "return or land"}  # COM_LOW_BAT_ACT values
# (level, COM_LOW_BAT_ACT) -> the mode ordered; absent: a warning only
_ORDER = {("CRITICAL", 1): "RTL", ("CRITICAL", 2): "LAND", ("CRITICAL", 3): "RTL",
          ("EMERGENCY", 1): "RTL", ("EMERGENCY", 2): "LAND", ("EMERGENCY", 3): "LAND"}
_TEXT = {  # (level, mode ordered or None) -> STATUSTEXT; each one message (<= 50 bytes)
    ("LOW", None): "Low battery level! Return advised",
    ("CRITICAL", None): "Critical battery level! Landing advised",
    ("CRITICAL", "RTL"): "Critical battery level! Returning",
    ("CRITICAL", "LAND"): "Critical battery level! Landing",
    ("EMERGENCY", None): "Emergency battery level! Land now",
    ("EMERGENCY", "RTL"): "Emergency battery level! Returning",
    ("EMERGENCY", "LAND"): "Emergency battery level! Landing",
}
_SEVERITY = {"LOW": mav.MAV_SEVERITY_WARNING, "CRITICAL": mav.MAV_SEVERITY_CRITICAL,
             "EMERGENCY": mav.MAV_SEVERITY_EMERGENCY}
_COMMAND = {"RTL": ReturnToLaunch, "LAND": Land}
_NO_ARMING = ("CRITICAL", "EMERGENCY")


@dataclass(frozen=True)
class BatteryInputs:
    """What one decision reads: the pack's level and the vehicle's state at that step."""

    level: str  # battery.WARNINGS: OK, LOW, CRITICAL, EMERGENCY
    action: int  # COM_LOW_BAT_ACT, a key of ACTIONS (another value: warnings only)
    armed: bool
    mode: str  # the commander's mode (commander.MODES)
    landed: bool  # on the ground (the commander's landed state ON_GROUND)


@dataclass(frozen=True)
class BatteryDecision:
    """A level reached (or an RTL refused): what to say and what to order."""

    time_s: float  # of the step decided on [s] (the telemetry's clock)
    level: str
    text: str  # STATUSTEXT
    severity: int  # MAV_SEVERITY
    command: Land | ReturnToLaunch | None  # for the commander; None: a warning only


def arm_refusal(level: str) -> str:
    """Why arming is refused at this pack level ("" when it is not), as PX4's prearm check says it."""
    return f"arming denied: battery {level.lower()}" if level in _NO_ARMING else ""


class BatteryFailsafe:
    """The levels decided so far; feed it each step with :meth:`update`."""

    def __init__(self):
        self._decided = 0  # index in WARNINGS of the worst level decided (0: OK, none)

    def update(self, t_s: float, inputs: BatteryInputs) -> BatteryDecision | None:
        """The decision for a level reached at this step (t_s [s]), None when there is nothing new.
        A pack that falls two levels in one step is decided at the worse one only."""
        rank = WARNINGS.index(inputs.level)
        if rank <= self._decided:
            return None
        self._decided = rank
        mode = _ORDER.get((inputs.level, inputs.action)) if inputs.armed else None
        if mode == "RTL" and (inputs.landed or inputs.mode == "LAND"):
            mode = "LAND"  # an RTL from the ground would take off; landing already is the more severe
        command = None if mode is None or mode == inputs.mode else _COMMAND[mode]()
        return BatteryDecision(t_s, inputs.level, _TEXT[(inputs.level, mode)], _SEVERITY[inputs.level], command)

    def refused(self, t_s: float, decision: BatteryDecision) -> BatteryDecision | None:
        """What follows the commander's refusal of ``decision``'s command, known at t_s [s]: a LAND for
        a refused RTL, else nothing (the command queue announces the refusal's reason)."""
        if not isinstance(decision.command, ReturnToLaunch):
            return None
        return BatteryDecision(t_s, decision.level, "Battery failsafe: RTL refused, landing", decision.severity,
                               Land())
