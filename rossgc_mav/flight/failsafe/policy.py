"""Failsafe logic in the manner of PX4's commander: stale data, estimator divergence and ground
station link loss turned into a stated action. Pure and clock-free:
``Failsafe(config).update(t_s, inputs) -> FailsafeDecision`` with the time passed in.

Data / estimator chain (only while armed):

    NOMINAL   --data older than pd_only_after_s, or estimate unhealthy-->  DEGRADED
    DEGRADED  NN off (PD only), hold the position the vehicle had on entry
    DEGRADED  --data older than failsafe_after_s, or estimate unhealthy for
                longer than divergence_after_s-->                          FAILSAFE_HOLD
    FAILSAFE_HOLD  PD only, hover at the hold point for hold_s, then       FAILSAFE_LAND
    FAILSAFE_LAND  PD only, descend at descent_rate_m_s; ``landed`` for
                   disarm_land_s (PX4 COM_DISARM_LAND) -->                  disarm
    a failsafe while ``landed`` (on the ground already) -->                 disarm
    DEGRADED / FAILSAFE_HOLD --data fresh and estimate healthy for resume_after_s--> NOMINAL
The data chain's hold is a pause (``commander.Pause``): the commander stops the active takeoff,
move, mission, RTL or offboard flight where the vehicle is and flies it on from there at the
resume (``commander.Resume``); a landing is not paused (the commander keeps descending).
A failsafe landing is committed: fresh data does not cancel it (as PX4's failsafe modes stay
until the operator picks another one). Disarming (for any reason) returns to NOMINAL.

Ground station link (PX4 NAV_DLL_ACT, COM_DL_LOSS_T): armed, in the air, a GCS heard before and
nothing heard for gcs_timeout_s -> ``gcs_loss_action`` ("none", "hold", "land", "rtl",
"hold_then_land"). Regaining the link is announced; the action stays as commanded (the
commander keeps its mode; a "hold" ends).

Each decision carries ``action`` (level-triggered: what the vehicle should be doing now,
the most severe of both chains: disarm > land > rtl > hold > none), ``command`` (the
rossgc_mav.flight.commander command to inject on the step of a transition, else None),
``allow_nn`` (AND it into the monitor's decision), and ``events`` (one per transition, text
for STATUSTEXT, at most 50 characters, with a MAV_SEVERITY).

Times: ``t_s`` and every age are seconds on the caller's clock (ages are t_s minus the time the
last message arrived). :func:`failsafe_reference` turns a hold/land decision into a (12,)
paper-frame reference for loops without a commander.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rossgc_mav.flight import commander as cmd
from rossgc_mav.core.vehicle import N_STATE

__all__ = ["Phase", "Action", "FailsafeConfig", "FailsafeInputs", "FailsafeEvent", "FailsafeDecision", "Failsafe",
           "failsafe_reference", "GCS_LOSS_ACTIONS"]

SEVERITY_CRITICAL, SEVERITY_WARNING, SEVERITY_NOTICE = 2, 4, 5  # MAV_SEVERITY
STATUSTEXT_CHARS = 50
GCS_LOSS_ACTIONS = ("none", "hold", "land", "rtl", "hold_then_land")


class Phase:
    NOMINAL = "nominal"
    DEGRADED = "degraded"  # PD-only hold
    FAILSAFE_HOLD = "failsafe hold"
    FAILSAFE_LAND = "failsafe land"


class Action:
    NONE, HOLD, RTL, LAND, DISARM = "none", "hold", "rtl", "land", "disarm"


_RANK = {Action.NONE: 0, Action.HOLD: 1, Action.RTL: 2, Action.LAND: 3, Action.DISARM: 4}
_COMMAND = {Action.HOLD: cmd.Hold, Action.RTL: cmd.ReturnToLaunch, Action.LAND: cmd.Land,
            Action.DISARM: lambda: cmd.Disarm(force=True)}


@dataclass(frozen=True)
class FailsafeConfig:
    pd_only_after_s: float = 0.1  # data older than this: NN off, hold (PD only)
    failsafe_after_s: float = 0.5  # data older than this: failsafe (hover, then land)
    divergence_after_s: float = 0.5  # estimate unhealthy this long with fresh data: failsafe
    resume_after_s: float = 0.5  # fresh, healthy data this long: back to nominal (hysteresis)
    hold_s: float = 5.0  # failsafe hover before the descent [s]
    descent_rate_m_s: float = 0.5  # failsafe descent rate [m/s]
    land_below_m: float = 0.3  # the descent reference ends this far below the ground (firm contact)
    disarm_land_s: float = 2.0  # PX4 COM_DISARM_LAND: landed this long in the failsafe landing -> disarm [s]
    gcs_timeout_s: float = 5.0  # PX4 COM_DL_LOSS_T (its default is 10 s)
    gcs_loss_action: str = "rtl"  # PX4 NAV_DLL_ACT: one of GCS_LOSS_ACTIONS

    def __post_init__(self):
        for name in ("pd_only_after_s", "failsafe_after_s", "divergence_after_s", "resume_after_s", "hold_s",
                     "descent_rate_m_s", "land_below_m", "disarm_land_s", "gcs_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"FailsafeConfig.{name} must be a finite number >= 0, found {v!r}")
        if not self.pd_only_after_s <= self.failsafe_after_s:
            raise ValueError("FailsafeConfig: pd_only_after_s must not exceed failsafe_after_s")
        if not self.descent_rate_m_s > 0:
            raise ValueError("FailsafeConfig.descent_rate_m_s must be > 0")
        if self.gcs_loss_action not in GCS_LOSS_ACTIONS:
            raise ValueError(f"FailsafeConfig.gcs_loss_action must be one of {GCS_LOSS_ACTIONS}, "
                             f"found {self.gcs_loss_action!r}")


@dataclass(frozen=True)
class FailsafeInputs:
    data_age_s: float  # since the last state/sensor message [s] (inf: none yet)
    estimator_healthy: bool
    gcs_age_s: float | None  # since the last message from a ground station [s]; None: none ever heard
    armed: bool
    landed: bool  # on the ground (commander landed state ON_GROUND, or the landing detector)


@dataclass(frozen=True)
class FailsafeEvent:
    text: str  # <= 50 characters (STATUSTEXT)
    severity: int  # MAV_SEVERITY


@dataclass(frozen=True)
class FailsafeDecision:
    t_s: float
    phase: str  # Phase.*
    action: str  # Action.*: the most severe of the data chain and the GCS chain, now
    allow_nn: bool  # False: PD only (AND into MonitorDecision.use_nn)
    command: object | None  # commander command to inject at this step (a transition), else None
    gcs_lost: bool
    phase_since_s: float  # when the current phase began [s]
    descend_since_s: float | None  # start of the failsafe descent [s] (FAILSAFE_LAND), else None
    descent_rate_m_s: float
    events: tuple[FailsafeEvent, ...]


class Failsafe:
    """The state machine of the module docstring. Not thread-safe: call from the control loop."""

    def __init__(self, config: FailsafeConfig = FailsafeConfig()):
        self.config = config
        self.phase = Phase.NOMINAL
        self._since = 0.0
        self._unhealthy_since: float | None = None
        self._good_since: float | None = None
        self._landed_since: float | None = None  # in the failsafe landing
        self._gcs_lost_at: float | None = None
        self._action = Action.NONE
        self.counts = {"degraded": 0, "failsafes": 0, "resumes": 0, "gcs_losses": 0, "disarms": 0}

    def update(self, t_s: float, inputs: FailsafeInputs) -> FailsafeDecision:
        """Advance both chains (data/estimator and GCS link) to ``t_s`` and decide.

        Parameters
        ----------
        t_s : float
            Time of this step [s] on the caller's clock (the clock the ages are measured on).
        inputs : FailsafeInputs
            ``data_age_s`` [s] since the last state/sensor message (inf, None or NaN: no data),
            estimator health, ``gcs_age_s`` [s] since the last GCS message (None: none heard
            yet), armed and landed flags.

        Returns
        -------
        FailsafeDecision
            Phase, the standing ``action`` (the most severe of both chains), ``allow_nn``, the
            commander ``command`` to inject on a transition (else None), descent start [s] and
            rate [m/s], and the transition ``events`` (text of at most 50 characters, with a
            MAV_SEVERITY).
        """
        c = self.config
        t = float(t_s)
        events: list[FailsafeEvent] = []
        age = math.inf if inputs.data_age_s is None else float(inputs.data_age_s)
        if math.isnan(age):  # an unknown age counts as no data
            age = math.inf
        healthy = bool(inputs.estimator_healthy)
        # health timers run whether armed or not: a divergence before arming still counts
        fresh_ok = healthy and age <= c.pd_only_after_s
        self._unhealthy_since = None if healthy else (t if self._unhealthy_since is None else self._unhealthy_since)
        self._good_since = (t if self._good_since is None else self._good_since) if fresh_ok else None

        if not inputs.armed:
            if self.phase != Phase.NOMINAL:
                events.append(FailsafeEvent("failsafe cleared: disarmed", SEVERITY_NOTICE))
            self._set(Phase.NOMINAL, t)
            self._gcs_lost_at = None
            return self._decide(t, Action.NONE, None, events)

        data_action, data_cmd = self._data_chain(t, age, healthy, inputs.landed, events)
        gcs_action, gcs_cmd = self._gcs_chain(t, inputs, events)
        action = max(data_action, gcs_action, key=_RANK.__getitem__)
        # the chain whose action wins gives the command: a milder transition under a more
        # severe standing action (a data hold during a GCS-loss RTL) commands nothing
        command = data_cmd if _RANK[data_action] >= _RANK[gcs_action] else gcs_cmd
        return self._decide(t, action, command, events)

    # --- data / estimator chain ------------------------------------------------------------------
    def _data_chain(self, t, age, healthy, landed, events):
        c = self.config
        why_fail = ""
        if age > c.failsafe_after_s:
            why_fail = f"no data {_age(age)}"
        elif self._unhealthy_since is not None and t - self._unhealthy_since >= c.divergence_after_s:
            why_fail = "estimate diverged"
        resumable = self._good_since is not None and t - self._good_since >= c.resume_after_s
        if why_fail and self.phase in (Phase.NOMINAL, Phase.DEGRADED):
            return self._land_disarm(t, why_fail, events) if landed else self._enter_failsafe(t, why_fail, events)
        if self.phase == Phase.NOMINAL:
            if age <= c.pd_only_after_s and healthy:
                return Action.NONE, None
            self._set(Phase.DEGRADED, t)
            self.counts["degraded"] += 1
            why = f"data stale {_age(age)}" if age > c.pd_only_after_s else "estimate unhealthy"
            events.append(FailsafeEvent(f"{why}: NN off, holding", SEVERITY_WARNING))
            return Action.HOLD, cmd.Pause()
        if self.phase == Phase.DEGRADED:
            return self._resume(t, events) if resumable else (Action.HOLD, None)
        if self.phase == Phase.FAILSAFE_HOLD:
            if resumable and not why_fail:
                return self._resume(t, events)
            if landed:
                return self._land_disarm(t, why_fail or "failsafe", events)
            if t - self._since >= c.hold_s:
                self._set(Phase.FAILSAFE_LAND, t)
                events.append(FailsafeEvent(f"failsafe: landing at {c.descent_rate_m_s:g} m/s", SEVERITY_CRITICAL))
                return Action.LAND, cmd.Land()
            return Action.HOLD, None
        # FAILSAFE_LAND: committed
        self._landed_since = (t if self._landed_since is None else self._landed_since) if landed else None
        if landed and t - self._landed_since >= c.disarm_land_s:
            return self._land_disarm(t, "failsafe", events)
        return Action.LAND, None

    def _enter_failsafe(self, t, why, events):
        self._set(Phase.FAILSAFE_HOLD, t)
        self.counts["failsafes"] += 1
        events.append(FailsafeEvent(f"failsafe: {why}, hold {self.config.hold_s:g} s, land", SEVERITY_CRITICAL))
        if self.config.hold_s <= 0:
            self._set(Phase.FAILSAFE_LAND, t)
            return Action.LAND, cmd.Land()
        return Action.HOLD, cmd.Pause()

    def _land_disarm(self, t, why, events):
        self.counts["disarms"] += 1
        self._set(Phase.NOMINAL, t)
        events.append(FailsafeEvent(f"{why}: on ground, disarming", SEVERITY_CRITICAL))
        return Action.DISARM, cmd.Disarm(force=True)

    def _resume(self, t, events):
        self.counts["resumes"] += 1
        self._set(Phase.NOMINAL, t)
        events.append(FailsafeEvent("data back: resuming", SEVERITY_NOTICE))
        return Action.NONE, cmd.Resume()

    # --- ground station link --------------------------------------------------------------------
    def _gcs_chain(self, t, inputs: FailsafeInputs, events):
        c = self.config
        lost = (c.gcs_loss_action != "none" and inputs.gcs_age_s is not None
                and not inputs.gcs_age_s <= c.gcs_timeout_s)  # NaN age counts as lost
        if self._gcs_lost_at is None:
            if not lost or inputs.landed:
                return Action.NONE, None
            self._gcs_lost_at = t
            self.counts["gcs_losses"] += 1
            act = c.gcs_loss_action
            events.append(FailsafeEvent(f"GCS link lost {c.gcs_timeout_s:g} s: {act.replace('_', ' ')}",
                                        SEVERITY_CRITICAL))
            first = Action.HOLD if act in ("hold", "hold_then_land") else act
            self._action = first
            return first, _COMMAND[first]()
        if not lost:
            self._gcs_lost_at = None
            events.append(FailsafeEvent("GCS link regained", SEVERITY_NOTICE))
            return Action.NONE, None
        if c.gcs_loss_action == "hold_then_land" and self._action == Action.HOLD and \
                t - self._gcs_lost_at >= c.hold_s:
            self._action = Action.LAND
            events.append(FailsafeEvent("GCS link still lost: landing", SEVERITY_CRITICAL))
            return Action.LAND, cmd.Land()
        return self._action, None

    # --- helpers ------------------------------------------------------------------------------
    def _set(self, phase: str, t: float) -> None:
        if phase != self.phase:
            self.phase, self._since, self._landed_since = phase, t, None

    def _decide(self, t, action, command, events) -> FailsafeDecision:
        return FailsafeDecision(
            t_s=t, phase=self.phase, action=action, allow_nn=self.phase == Phase.NOMINAL and action == Action.NONE,
            command=command, gcs_lost=self._gcs_lost_at is not None, phase_since_s=self._since,
            descend_since_s=self._since if self.phase == Phase.FAILSAFE_LAND else None,
            descent_rate_m_s=self.config.descent_rate_m_s,
            events=tuple(FailsafeEvent(e.text[:STATUSTEXT_CHARS], e.severity) for e in events))


def _age(age_s: float) -> str:
    return "ever" if math.isinf(age_s) else f"{age_s:.2f} s"


def failsafe_reference(decision: FailsafeDecision, hold_state: np.ndarray, ground_z_m: float,
                       land_below_m: float = FailsafeConfig.land_below_m) -> np.ndarray:
    """(12,) paper-frame reference for a HOLD / LAND decision in a loop without a commander:
    hold the position and yaw of ``hold_state`` (the estimate when the hold began); in a failsafe
    descent z falls from there at the decision's rate [m/s] to ``ground_z_m - land_below_m``.
    Velocities: 0, except -rate in z throughout the descent (also at its floor: the land detector
    reads it as the commanded descent)."""
    h = np.asarray(hold_state, dtype=float)
    ref = np.zeros(N_STATE)
    ref[0:3], ref[5] = h[0:3], h[5]
    if decision.action == Action.LAND and decision.descend_since_s is not None:
        floor = ground_z_m - land_below_m
        z = h[2] - decision.descent_rate_m_s * max(0.0, decision.t_s - decision.descend_since_s)
        ref[2] = max(z, floor)
        ref[8] = -decision.descent_rate_m_s
    return ref
