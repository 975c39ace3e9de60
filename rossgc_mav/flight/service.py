"""The flight-control service: a :class:`~rossgc_mav.flight.loop.ControlLoop` driven by a simulator
link (rossgc_mav.flight.ports.SimulatorLink: Px4Link, ArduPilotJsonLink).

One control step per received HIL_SENSOR (lockstep: the simulator advances on our answer; in
real time, samples that queued up behind a slow step feed the estimator, the newest is answered);
in lockstep a sample the link dropped (implausible, mistimed) is answered too, with the last safe
command (motors off while disarmed, else the last command sent), counted and logged: a lockstep
simulator left without an answer waits forever.
heartbeats, STATUSTEXT for events, the state stream request when the source is "state".
:meth:`FlightService.run` is made of four pieces: receive (poll, drop events), step (decide, send,
then the loop's after-send work: the timed window is HIL_SENSOR decoded -> actuator sent),
:class:`StepStats` (what the summary reports) and :class:`StopPolicy` (when the run ends).
"""
from __future__ import annotations

import gc
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rossgc_mav.core.actuators import N_CHANNELS
from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.loop import ControlLoop
from rossgc_mav.flight.messages import StepRecord
from rossgc_mav.flight.monitor import SEVERITY_WARNING
from rossgc_mav.flight.ports import SimulatorLink
from rossgc_mav.links.px4 import Received

__all__ = ["FlightService", "ServiceSummary", "StepStats", "StopPolicy"]


@dataclass(frozen=True)
class ServiceSummary:
    """What one :meth:`FlightService.run` did (the counters of steps, fallbacks, overruns and
    resent actuators are the service's and its loop's totals, over every run)."""

    steps: int
    sim_time_s: float  # sensor time covered
    wall_time_s: float
    fallbacks: int  # NN -> PD transitions
    engagements: int
    certified_fraction: float  # steps with V <= c
    final_mode: str
    link_drops: dict = field(default_factory=dict)
    estimator_rejections: int = 0  # gated innovations of every kind (estimator.counters.rejected)
    gps_resets: int = 0  # position and velocity reset to GPS after rejected fixes in a row (INS EKF)
    gps_rejected: int = 0  # GPS fixes beyond the innovation gate (INS EKF; 0 for a filter that does not count them)
    resent_actuators: int = 0
    answered_drops: int = 0  # dropped sensor samples answered with the last safe command (lockstep)
    overruns: int = 0  # HIL_SENSOR samples that arrived while an earlier one was still unanswered
    step_p50_us: float = math.nan  # HIL_SENSOR decoded -> actuator sent, wall clock [us]
    step_p99_us: float = math.nan
    step_max_us: float = math.nan
    late_steps: int = 0  # steps (HIL_SENSOR decoded -> actuator sent) longer than the sensor period
    stepping_wall_s: float = 0.0  # wall time from the first control step to the last (no start-up)
    stopped_by: str = ""  # "duration" | "condition" | "wall timeout" | "stop" | "link silent" | "link closed"


class FlightService:
    """Run a ControlLoop against a simulator link.

    Parameters
    ----------
    link : the simulator link.
    loop : ControlLoop.
    arming : the link's arming arbiter: armed when a run starts, disarmed when it ends.
    source : "sensors" or "state" (the latter requests HIL_STATE_QUATERNION at state_rate_hz [Hz]).
    link_timeout_s : stop when nothing arrives for this long [s] (wall clock) after the first message.
    on_home : called once with the link's home (GeoOrigin) as soon as it is known (the first valid
        fix, or at once when the link was given one), before the message that set it is measured.
    arm_at_start : request the armed state when a run starts (a scripted reference that starts in
        the air); False when the loop's reference owns arming (GCS mode, a scripted flight).
    """

    def __init__(self, link: SimulatorLink, loop: ControlLoop, arming: ArmingArbiter, *, source: str = "sensors",
                 state_rate_hz: float = 50.0, link_timeout_s: float = 5.0,
                 on_home: Callable[[GeoOrigin], None] | None = None, arm_at_start: bool = True):
        self.on_home, self.arm_at_start = on_home, arm_at_start
        self.link, self.loop, self.arming, self.source = link, loop, arming, source
        self.state_rate_hz, self.link_timeout_s = state_rate_hz, link_timeout_s
        self.resent = 0
        self.overruns = 0
        self.answered_drops = 0
        self._last_controls = np.zeros(N_CHANNELS)  # the last command sent (16 channels in [0, 1])
        self._seen_drops: set[str] = set()
        self._answer_announced = False
        self._state_requested_at: float | None = None

    def run(self, duration_s: float | None = None, *, wall_timeout_s: float | None = None,
            stop: threading.Event | None = None, until: Callable[[StepRecord], bool] | None = None) -> ServiceSummary:
        """Fly until duration_s [s] of sensor time, wall_timeout_s [s], ``stop``, link silence, the
        simulator closing the link, or ``until(step_record)`` returns True."""
        policy = StopPolicy(duration_s, wall_timeout_s, self.link_timeout_s, stop, until)
        stats = StepStats()
        self._seen_drops, self._state_requested_at, self._answer_announced = set(), None, False
        gc.freeze()  # the startup heap (numpy, scipy, pymavlink) is never garbage: keep the GC off it
        self.arming.request(self.arm_at_start)
        self.link.send_heartbeat()
        while not (stopped_by := policy.before_poll() or ("link closed" if self.link.closed else "")):
            if stopped_by := self._consume(self._receive(stats.t_last, policy), stats, policy):
                break
        lost = {"link silent": f"no message from the simulator for {self.link_timeout_s:g} s",
                "link closed": "the simulator closed the link"}.get(stopped_by)
        if lost:
            self.loop.event(stats.t_last or 0.0, lost, SEVERITY_WARNING)
        self.arming.request(False)
        self.link.send_heartbeat()  # disarmed: the simulator zeroes the motors
        return self._summary(stats, stopped_by)

    # --- receive -----------------------------------------------------------------------------
    def _receive(self, t_last: float | None, policy: StopPolicy) -> list[Received]:
        """Heartbeat when due, wait up to 50 ms for messages; the first drop of each kind is an event."""
        self.link.heartbeat_if_due(t_last)
        received = self.link.poll(0.05)
        drops = self.link.decoder.drops
        if len(drops) > len(self._seen_drops):
            for why in drops.keys() - self._seen_drops:
                self.loop.event(t_last or 0.0, f"dropping {why}", SEVERITY_WARNING)
            self._seen_drops = set(drops)
        if received:
            policy.heard()
        return received

    def _consume(self, received: list[Received], stats: StepStats, policy: StopPolicy) -> str:
        """Measure every message, control on the samples that need an answer; why the run stops, or ""."""
        imu = [i for i, r in enumerate(received) if r.kind == "imu"]
        self.overruns += max(0, len(imu) - 1)
        newest = imu[-1] if imu else -1
        for i, r in enumerate(received):
            if r.kind == "duplicate_imu":  # the simulator re-sent: our answer was lost
                self.link.resend_actuators()
                self.resent += 1
                continue
            if r.kind == "dropped_imu":  # real time: nobody waits for it
                if self.link.lockstep:
                    self._answer_dropped(r.sample_t_s, stats.t_last or 0.0)
                continue
            if self.on_home is not None and self.link.decoder.home is not None:
                self.on_home(self.link.decoder.home)
                self.on_home = None
            self.loop.measure(r)
            # lockstep: answer every sample (the simulator waits for it); real time: control
            # only on the newest one, the older ones are past (they still fed the estimator)
            if r.kind == "imu" and (self.link.lockstep or i == newest):
                rec = self._step(r.data.t_s, stats)
                if why := policy.after_step(rec.t_s - stats.t0, rec):
                    return why
        return ""

    def _answer_dropped(self, sample_t_s: float, t_last: float) -> None:
        """Answer a dropped sample (its time sample_t_s [s]) with the last safe command; the first of
        a run is an event at t_last [s], the latest control step's time."""
        self.link.send_actuators(sample_t_s, self._last_controls if self.link.armed else np.zeros(N_CHANNELS))
        self.answered_drops += 1
        if not self._answer_announced:
            self._answer_announced = True
            self.loop.event(t_last, "answering dropped sensor samples with the last safe command", SEVERITY_WARNING)

    # --- step --------------------------------------------------------------------------------
    def _step(self, t_s: float, stats: StepStats) -> StepRecord:
        """Decide and send the actuator command for the sample at t_s [s] (the timed window), then
        the loop's after-send work."""
        if stats.begin(t_s):
            self.loop.event(t_s, f"service started: source {self.source}, "
                                 f"{'policy' if self.loop.controller.has_policy else 'PD only'}")
        c0 = time.perf_counter_ns()
        rec = self.loop.decide(t_s)
        self.link.send_actuators(t_s, rec.control.controls)
        window_ns = time.perf_counter_ns() - c0
        self._last_controls = rec.control.controls
        # the simulator is already stepping; GCS commands read here take effect at the next step
        self.loop.after_send(rec)
        stats.end(t_s, window_ns)
        if self.source == "state" and (self._state_requested_at is None or (
                not self.loop.estimator.counters.state and t_s - self._state_requested_at > 1.0)):
            self.link.request_state_stream(self.state_rate_hz)
            self._state_requested_at = t_s
        return rec

    # --- stats -------------------------------------------------------------------------------
    def _summary(self, stats: StepStats, stopped_by: str) -> ServiceSummary:
        loop, mon, counters = self.loop, self.loop.monitor, self.loop.estimator.counters
        return ServiceSummary(steps=loop.steps, fallbacks=mon.fallbacks, engagements=mon.engagements,
                              certified_fraction=loop.certified_fraction, final_mode=mon.mode,
                              link_drops=dict(self.link.decoder.drops),
                              estimator_rejections=counters.rejected, gps_resets=counters.gps_resets,
                              gps_rejected=counters.gps_rejected, resent_actuators=self.resent,
                              answered_drops=self.answered_drops,
                              overruns=self.overruns, stopped_by=stopped_by, **stats.timing())


class StopPolicy:
    """When a run ends. Before each poll: ``stop`` set ("stop"), wall_timeout_s [s] since the start
    ("wall timeout"), nothing heard for link_timeout_s [s] after the first message ("link silent");
    after each control step: duration_s [s] of sensor time ("duration"), ``until(rec)`` ("condition")."""

    def __init__(self, duration_s: float | None, wall_timeout_s: float | None, link_timeout_s: float,
                 stop: threading.Event | None, until: Callable[[StepRecord], bool] | None):
        self.duration_s, self.wall_timeout_s, self.link_timeout_s = duration_s, wall_timeout_s, link_timeout_s
        self.stop, self.until = stop, until
        self._wall0 = time.monotonic()
        self._last_rx: float | None = None

    def heard(self) -> None:
        """Messages came (now, wall clock)."""
        self._last_rx = time.monotonic()

    def before_poll(self) -> str:
        if self.stop is not None and self.stop.is_set():
            return "stop"
        now = time.monotonic()
        if self.wall_timeout_s is not None and now - self._wall0 >= self.wall_timeout_s:
            return "wall timeout"
        if self._last_rx is not None and now - self._last_rx > self.link_timeout_s:
            return "link silent"
        return ""

    def after_step(self, flown_s: float, rec: StepRecord) -> str:
        """flown_s: sensor time [s] from the first control step to this one."""
        if self.duration_s is not None and flown_s >= self.duration_s - 1e-9:
            return "duration"
        if self.until is not None and self.until(rec):
            return "condition"
        return ""


class StepStats:
    """The timing of one run: sensor time covered, each step's timed window (HIL_SENSOR decoded ->
    actuator sent, wall clock), wall time from the first step to the last and from the start."""

    def __init__(self):
        self.t0: float | None = None  # sensor time of the first control step [s]
        self.t_last: float | None = None  # ... and of the latest
        self._wall0 = time.monotonic()
        self._wall_first = self._wall_last = 0.0
        self._window_ns: list[int] = []
        self._t: list[float] = []

    def begin(self, t_s: float) -> bool:
        """A control step at t_s [s] begins; True for the run's first."""
        first = self.t0 is None
        if first:
            self.t0, self._wall_first = t_s, time.monotonic()
        self.t_last = t_s
        return first

    def end(self, t_s: float, window_ns: int) -> None:
        """The step at t_s [s] is done; its command went out window_ns [ns] after its sample was decoded."""
        self._window_ns.append(window_ns)
        self._t.append(t_s)
        self._wall_last = time.monotonic()

    def timing(self) -> dict:
        """ServiceSummary's timing fields."""
        us = np.array(self._window_ns) / 1e3
        p50, p99, pmax = np.percentile(us, [50, 99, 100]) if us.size else (math.nan, math.nan, math.nan)
        period_us = float(np.median(np.diff(self._t))) * 1e6 if len(self._t) > 1 else math.inf  # sensor period
        return {"sim_time_s": 0.0 if self.t0 is None else self.t_last - self.t0,
                "wall_time_s": time.monotonic() - self._wall0, "step_p50_us": float(p50), "step_p99_us": float(p99),
                "step_max_us": float(pmax), "late_steps": int((us > period_us).sum()),
                "stepping_wall_s": self._wall_last - self._wall_first}
