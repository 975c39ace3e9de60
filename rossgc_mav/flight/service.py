"""The flight-control service: link -> estimator -> reference -> monitor -> controller -> link.

:class:`ControlLoop` wires the pure parts (no sockets): ``measure(received)`` feeds a decoded
message to the estimator, ``step(t_s)`` runs one control step and returns a :class:`StepRecord`
(estimate, reference, V, monitor decision, control output), logging it to the flight log.
:class:`FlightService` drives a ControlLoop from a :class:`~rossgc_mav.px4_link.Px4Link`:
one control step per received HIL_SENSOR (lockstep: the simulator advances on our answer; in
real time, samples that queued up behind a slow step feed the estimator, the newest is answered),
heartbeats, STATUSTEXT for events, the state stream request when the source is "state".
"""
from __future__ import annotations

import gc
import math
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from rossgc_mav.artifacts.certificate import Certificate
from rossgc_mav.flight.controller import Controller, deviation
from rossgc_mav.flight.monitor import Monitor, REENGAGE_FRACTION, SEVERITY_INFO, SEVERITY_WARNING
from rossgc_mav.links.px4 import Px4Link, Received
from rossgc_mav.flight.reference import PathReference
from rossgc_mav.flight.messages import StepRecord

__all__ = ["ControlLoop", "FlightService", "ServiceSummary"]

_SEVERITY_NOTICE = 5


class ControlLoop:
    """One vehicle's control loop from measurements to actuator channels.

    Parameters
    ----------
    controller : Controller (its policy, if any, is engaged by the monitor).
    estimator : InsEkf or StateKf (``on_imu``/``on_gps``/``on_state``/``estimate``).
    reference : a PathReference.
    certificate : gives P and the level c; None only without a policy (then V is not computed).
    log : optional FlightLog; every step writes /estimate, /reference, /control (and /truth).
    log_raw : also log every received MAVLink message on /raw/<NAME>.
    truth : optional callable () -> (12,) simulator truth at the current step (SITL runs).
    keep_history : keep every StepRecord in ``history`` (for evaluation).
    """

    def __init__(self, controller: Controller, estimator, reference: PathReference, *,
                 certificate: Certificate | None, log=None, log_raw: bool = False,
                 truth: Callable[[], np.ndarray] | None = None, keep_history: bool = False,
                 reengage_fraction: float = REENGAGE_FRACTION,
                 announce: Callable[[str, int], None] | None = None, failsafe=None):
        if controller.has_policy and certificate is None:
            raise ValueError("a policy may only fly with a certificate (the monitor needs P and c)")
        self.controller, self.estimator, self.reference = controller, estimator, reference
        self.P = None if certificate is None else np.asarray(certificate.P, dtype=float)
        level = 1.0 if certificate is None else certificate.level
        self.monitor = Monitor(level, nn_available=controller.has_policy, reengage_fraction=reengage_fraction)
        self.log, self.log_raw, self.truth = log, log_raw, truth
        self.history: list[StepRecord] | None = [] if keep_history else None
        self.announce = announce
        self.failsafe = failsafe  # optional FailsafeSupervisor (stale data, divergence, GCS loss)
        self.events: list[tuple[float, str, int]] = []
        self.steps = 0
        self.certified_steps = 0  # steps with V <= c
        self._healthy: bool | None = None
        self._t_ns0: float | None = None
        self._last_t = 0.0

    # --- inputs ------------------------------------------------------------------------------
    def measure(self, r: Received) -> None:
        if r.kind == "imu":
            self.estimator.on_imu(r.data)
        elif r.kind == "gps":
            self.estimator.on_gps(r.data)
        elif r.kind == "state":
            self.estimator.on_state(r.data)
        if self.log is not None and self.log_raw and r.msg is not None:
            t = getattr(r.data, "t_s", None)
            self.log.write(f"/raw/{r.msg.get_type()}", self._t_ns(t), r.msg.to_dict())

    # --- one step ----------------------------------------------------------------------------
    def step(self, t_s: float) -> StepRecord:
        """One control step: :meth:`decide`, then :meth:`record`."""
        rec = self.decide(t_s)
        self.record(rec)
        return rec

    def decide(self, t_s: float) -> StepRecord:
        """Everything that the actuator command depends on (events included); FlightService sends
        the command before :meth:`record` writes the flight log, which is off the critical path."""
        est = self.estimator.estimate(t_s)
        fs = None if self.failsafe is None else self.failsafe.step(t_s, est, self.event)
        if fs is not None and fs.reference is not None:
            ref = fs.reference
        else:
            ref = self.reference.sample_for(t_s, est)
        s = deviation(est.state, ref.state)
        V = float(s @ self.P @ s) if self.P is not None else math.nan
        decision = self.monitor.update(t_s, 0.0 if self.P is None else V, est.healthy)
        if fs is not None and not fs.decision.allow_nn:
            decision = replace(decision, use_nn=False, mode=f"failsafe: {fs.decision.phase}")
        out = self.controller.step(t_s, s, decision.use_nn)
        self.steps += 1
        if self.P is not None and V <= self.monitor.level:
            self.certified_steps += 1
        if self._healthy is not None and est.healthy != self._healthy:
            self.event(t_s, "estimate healthy" if est.healthy else f"estimate unhealthy: {est.reason}",
                       _SEVERITY_NOTICE if est.healthy else SEVERITY_WARNING)
        self._healthy = est.healthy
        if decision.event:
            self.event(t_s, decision.event, decision.severity)
        truth = None if self.truth is None else np.asarray(self.truth(), dtype=float)
        return StepRecord(t_s, est, ref, V, decision, out, truth)

    def record(self, rec: StepRecord) -> None:
        """Flight log (/estimate, /reference, /control, /truth) and history of a decided step."""
        if self.log is not None:
            self._log_step(rec)
        if self.history is not None:
            self.history.append(rec)

    def event(self, t_s: float, text: str, severity: int = SEVERITY_INFO) -> None:
        """Record an event: flight log /event, the event list, and the announcer (STATUSTEXT)."""
        self.events.append((t_s, text, severity))
        if self.log is not None:
            self.log.write("/event", self._t_ns(t_s), {"text": text, "severity": int(severity)})
        if self.announce is not None:
            self.announce(text, severity)

    @property
    def certified_fraction(self) -> float:
        """Fraction of steps with V <= c (NaN without a certificate)."""
        return self.certified_steps / self.steps if self.P is not None and self.steps else math.nan

    # --- logging -----------------------------------------------------------------------------
    def _t_ns(self, t_s: float | None) -> int:
        """Log time [ns]: the sensor clock (simulated time in SITL), shifted to start at 0."""
        if t_s is None:
            t_s = self._last_t
        if self._t_ns0 is None:
            self._t_ns0 = t_s
        self._last_t = t_s
        return max(0, round((t_s - self._t_ns0) * 1e9))

    def _log_step(self, r: StepRecord) -> None:
        # plain lists: the JSON encoder's fast path (no per-array default hook)
        t = self._t_ns(r.t_s)
        e, c, d = r.estimate, r.control, r.decision
        level = self.monitor.level
        self.log.write("/estimate", t, {"state": e.state.tolist(), "cov_diag": e.cov_diag.tolist(),
                                        "healthy": e.healthy, "age_s": e.age_s})
        self.log.write("/reference", t, {"state": r.reference.state.tolist()})
        self.log.write("/control", t, {"u_pd_N": c.u_pd_N.tolist(), "u_nn_N": c.u_nn_N.tolist(),
                                       "thrust_N": c.thrust_N.tolist(), "motor_cmd": c.motor_cmd.tolist(),
                                       "V": r.V, "level": level, "V_over_c": r.V / level, "mode": d.mode})
        if r.truth is not None:
            self.log.write("/truth", t, {"state": r.truth.tolist()})


@dataclass(frozen=True)
class ServiceSummary:
    steps: int
    sim_time_s: float  # sensor time covered
    wall_time_s: float
    fallbacks: int  # NN -> PD transitions
    engagements: int
    certified_fraction: float  # steps with V <= c
    final_mode: str
    link_drops: dict = field(default_factory=dict)
    estimator_rejections: int = 0
    resent_actuators: int = 0
    overruns: int = 0  # HIL_SENSOR samples that arrived while an earlier one was still unanswered
    step_p50_us: float = math.nan  # HIL_SENSOR decoded -> actuator sent, wall clock [us]
    step_p99_us: float = math.nan
    step_max_us: float = math.nan
    late_steps: int = 0  # steps (HIL_SENSOR decoded -> actuator sent) longer than the sensor period
    stepping_wall_s: float = 0.0  # wall time from the first control step to the last (no start-up)
    stopped_by: str = ""  # "duration" | "condition" | "wall timeout" | "stop" | "link silent"


class FlightService:
    """Run a ControlLoop against a simulator link.

    Parameters
    ----------
    link : Px4Link (armed once the loop runs).
    loop : ControlLoop.
    source : "sensors" or "state" (the latter requests HIL_STATE_QUATERNION at state_rate_hz).
    link_timeout_s : stop when nothing arrives for this long (wall clock) after the first message.
    on_home : called once with the link's home (GeoOrigin) as soon as it is known (the first valid
        fix, or at once when the link was given one), before the message that set it is measured.
    """

    def __init__(self, link: Px4Link, loop: ControlLoop, *, source: str = "sensors", state_rate_hz: float = 50.0,
                 link_timeout_s: float = 5.0, on_home: Callable | None = None):
        self.on_home = on_home
        self.link, self.loop, self.source = link, loop, source
        self.state_rate_hz, self.link_timeout_s = state_rate_hz, link_timeout_s
        self.resent = 0
        self.overruns = 0

    def run(self, duration_s: float | None = None, *, wall_timeout_s: float | None = None,
            stop: threading.Event | None = None, until: Callable[[StepRecord], bool] | None = None) -> ServiceSummary:
        """Fly until duration_s [s] of sensor time, wall_timeout_s [s], ``stop``, link silence, or
        ``until(step_record)`` returns True."""
        link, loop = self.link, self.loop
        wall0 = time.monotonic()
        last_rx = None
        t0 = t_last = None
        state_requested_at = None
        stopped_by = "stop"
        gc.freeze()  # the startup heap (numpy, scipy, pymavlink) is never garbage: keep the GC off it
        step_ns: list[int] = []
        step_t: list[float] = []
        wall_first = wall_last = 0.0
        seen_drops: set[str] = set()
        link.armed = True
        link.send_heartbeat()
        while stop is None or not stop.is_set():
            now = time.monotonic()
            if wall_timeout_s is not None and now - wall0 >= wall_timeout_s:
                stopped_by = "wall timeout"
                break
            if last_rx is not None and now - last_rx > self.link_timeout_s:
                stopped_by = "link silent"
                loop.event(t_last or 0.0, f"no message from the simulator for {self.link_timeout_s:g} s",
                           SEVERITY_WARNING)
                break
            link.heartbeat_if_due(t_last)
            received = link.poll(0.05)
            if len(link.decoder.drops) > len(seen_drops):  # first drop of each kind is an event
                for why in link.decoder.drops.keys() - seen_drops:
                    loop.event(t_last or 0.0, f"dropping {why}", SEVERITY_WARNING)
                seen_drops = set(link.decoder.drops)
            last_imu = -1
            if received:
                last_rx = time.monotonic()
                imu = [i for i, r in enumerate(received) if r.kind == "imu"]
                self.overruns += max(0, len(imu) - 1)
                last_imu = imu[-1] if imu else -1
            done = ""
            for i, r in enumerate(received):
                if r.kind == "duplicate_imu":  # the simulator re-sent: our answer was lost
                    link.resend_actuators()
                    self.resent += 1
                    continue
                if self.on_home is not None and getattr(link.decoder, "home", None) is not None:
                    self.on_home(link.decoder.home)
                    self.on_home = None
                loop.measure(r)
                # lockstep: answer every sample (the simulator waits for it); real time: control
                # only on the newest one, the older ones are past (they still fed the estimator)
                if r.kind != "imu" or (not link.lockstep and i != last_imu):
                    continue
                t = r.data.t_s
                if t0 is None:
                    t0 = t
                    wall_first = time.monotonic()
                    loop.event(t, f"service started: source {self.source}, "
                                  f"{'policy' if loop.controller.has_policy else 'PD only'}")
                t_last = t
                c0 = time.perf_counter_ns()
                rec = loop.decide(t)
                link.send_actuators(t, rec.control.controls)
                step_ns.append(time.perf_counter_ns() - c0)
                loop.record(rec)  # the simulator is already stepping
                step_t.append(t)
                wall_last = time.monotonic()
                if self.source == "state" and (state_requested_at is None or (
                        not loop.estimator.counters.state and t - state_requested_at > 1.0)):
                    link.request_state_stream(self.state_rate_hz)
                    state_requested_at = t
                if duration_s is not None and t - t0 >= duration_s - 1e-9:
                    done = "duration"
                elif until is not None and until(rec):
                    done = "condition"
                if done:
                    break
            if done:
                stopped_by = done
                break
        link.armed = False
        link.send_heartbeat()  # disarm: the simulator zeroes the motors
        mon = loop.monitor
        steps_us = np.array(step_ns) / 1e3
        p50, p99, pmax = np.percentile(steps_us, [50, 99, 100]) if step_ns else (math.nan, math.nan, math.nan)
        period_us = float(np.median(np.diff(step_t))) * 1e6 if len(step_t) > 1 else math.inf  # sensor period
        return ServiceSummary(steps=loop.steps, sim_time_s=0.0 if t0 is None else t_last - t0,
                              wall_time_s=time.monotonic() - wall0, fallbacks=mon.fallbacks,
                              engagements=mon.engagements, certified_fraction=loop.certified_fraction,
                              final_mode=mon.mode, link_drops=dict(link.decoder.drops),
                              estimator_rejections=loop.estimator.counters.rejected, resent_actuators=self.resent,
                              overruns=self.overruns, step_p50_us=float(p50), step_p99_us=float(p99),
                              step_max_us=float(pmax), late_steps=int((steps_us > period_us).sum()),
                              stepping_wall_s=wall_last - wall_first, stopped_by=stopped_by)
