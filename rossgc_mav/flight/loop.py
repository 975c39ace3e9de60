"""The control loop of one vehicle, without sockets: measurements in, one control step per sample,
a :class:`~rossgc_mav.flight.messages.StepRecord` out.

Step order (:meth:`ControlLoop.decide`, everything the actuator command depends on):
estimator -> land and crash detection -> failsafe -> reference -> monitor -> controller -> motor
gate. The caller sends the command, then :meth:`ControlLoop.after_send` does what the command need
not wait for: the GCS exchange (its commands take effect at the next step), the flight log and the
history.

With an arming arbiter (a loop on a simulator link):
- land detection (rossgc_mav.flight.land_detector) on the estimate and on what the previous step
  sent (collective thrust, the reference's vertical velocity); every step's detection goes to the
  ``on_landing`` callables (the failsafe, the GCS commander) before they run, and its landed flag
  to ``estimator.set_landed`` where the estimator has one (a zero-velocity constraint while
  landed), each time it changes;
- crash detection (rossgc_mav.flight.crash_detector): a crash cuts the motors through the arbiter
  (latched until the next disarm and arming) and is announced once, CRITICAL;
- the motor gate: disarmed, or idle on the ground (:attr:`LandDetection.idle`), the step sends zero
  thrust on every channel (the controller's u_pd / u_nn stay in the record for the log);
- no estimate to fly on (:func:`usable`: a non-finite state, or a stream the filter needs never
  fused since its (re)start, e.g. before the first GPS fix) while armed (PX4: without a valid
  estimate a landed vehicle stays idle, an airborne one descends): on the ground (landed or idle)
  the motors are off as when disarmed, and stay off until the estimate is back; otherwise the step
  sends the controller's descent (:meth:`Controller.descend`, each rotor a little below hover;
  "estimate lost: descending", CRITICAL, once) and tells the land detector that a descent of
  ``BLIND_DESCENT_M_S`` is commanded, so that a vehicle that does not follow it (on the ground: a
  start before the first fix) is found in 1/3 s (hit ground) and idles. Armed before its first
  estimate, a service cannot tell a vehicle on the ground from one it takes over in the air (the
  land detector starts in the air); the descent is safe for both ("no estimate yet: descending").
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable, Sequence

import numpy as np

from rossgc_mav.artifacts.certificate import Certificate
from rossgc_mav.artifacts.sampled_certificate import SampledCertificate
from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.controller import Controller, deviation
from rossgc_mav.flight.lifted import LiftedState
from rossgc_mav.flight.crash_detector import CrashDetector
from rossgc_mav.flight.land_detector import LandDetection, LandDetector, LandInputs
from rossgc_mav.flight.log.flightlog import FlightLog
from rossgc_mav.flight.messages import ControlOutput, Estimate, StepRecord
from rossgc_mav.flight.monitor import Monitor, REENGAGE_FRACTION, SEVERITY_INFO, SEVERITY_WARNING
from rossgc_mav.flight.ports import AfterSend, Estimator, Reference, Supervisor
from rossgc_mav.links.px4 import Received

__all__ = ["BLIND_DESCENT_M_S", "ControlLoop", "usable"]

_SEVERITY_CRITICAL, _SEVERITY_NOTICE = 2, 5
# The descent rate [m/s] the land detector is told of while the loop descends without an estimate.
# Hit ground needs |vz| <= half of it (hit_ground_fraction) for 1/3 s (LNDMC_TRIG_TIME 1 s); in the
# air the descent accelerates at about 1 m/s^2 (controller.DESCEND_FRACTION), so its |vz| crosses
# that 0.2 m/s band in 0.2 s at most: a vehicle in the air is not taken for one on the ground.
BLIND_DESCENT_M_S = 0.2


def usable(est: Estimate) -> bool:
    """Whether an estimate can be flown on: a finite state, and every stream the filter needs fused
    since its (re)start (a finite ``age_s``: the INS EKF reports an infinite one before its first GPS
    fix, the state filter before its first state message)."""
    return math.isfinite(est.age_s) and math.isfinite(float(np.sum(est.state)))


class ControlLoop:
    """One vehicle's control loop from measurements to actuator channels.

    Parameters
    ----------
    controller : Controller (its policy, if any, is engaged by the monitor).
    estimator : the state estimator (InsEkf or StateKf).
    reference : the reference (a PathReference, or in GCS mode the CommandedReference).
    certificate : gives P and the level c; None only without a policy (then V is not computed). Schema 1:
        V = s^T P s; schema 2 (:class:`SampledCertificate`): V = z^T P z on the lifted state
        (:class:`rossgc_mav.flight.lifted.LiftedState`).
    log : optional FlightLog; every step writes /estimate, /reference, /control (and /truth).
    log_raw : also log every received MAVLink message on /raw/<NAME>.
    truth : optional callable () -> (12,) simulator truth at the current step (SITL runs).
    keep_history : keep every StepRecord in ``history`` (for evaluation).
    reengage_fraction : the monitor re-engages the NN at V <= reengage_fraction * c.
    announce : optional (text, MAV_SEVERITY) -> None for every event (STATUSTEXT).
    failsafe : optional Supervisor (stale data, divergence, GCS loss); it runs before the reference.
    after_send : work done after the actuator command is sent, in this order (the GCS exchange).
    arming : the link's arming arbiter: the motor gate reads it, a crash cuts through it; None: no
        gate, and no land or crash detection (a loop fed recorded measurements).
    land_detector, crash_detector : the detectors of the module docstring (need ``arming``).
    on_landing : callables given each step's LandDetection before the failsafe and the reference.
    """

    def __init__(self, controller: Controller, estimator: Estimator, reference: Reference, *,
                 certificate: Certificate | SampledCertificate | None, log: FlightLog | None = None, log_raw: bool = False,
                 truth: Callable[[], np.ndarray] | None = None, keep_history: bool = False,
                 reengage_fraction: float = REENGAGE_FRACTION,
                 announce: Callable[[str, int], None] | None = None, failsafe: Supervisor | None = None,
                 after_send: Sequence[AfterSend] = (), arming: ArmingArbiter | None = None,
                 land_detector: LandDetector | None = None, crash_detector: CrashDetector | None = None,
                 on_landing: Sequence[Callable[[LandDetection], None]] = ()):
        if controller.has_policy and certificate is None:
            raise ValueError("a policy may only fly with a certificate (the monitor needs P and c)")
        if arming is None and (land_detector is not None or crash_detector is not None):
            raise ValueError("the land and crash detectors need the arming arbiter")
        self.controller, self.estimator, self.reference = controller, estimator, reference
        self.P = None if certificate is None else np.asarray(certificate.P, dtype=float)
        # schema 2: V is a function of the lifted state (delay line, rotor thrusts, integrators)
        self._lifted = (LiftedState(certificate, controller.model.hover_thrust)
                        if isinstance(certificate, SampledCertificate) else None)
        level = 1.0 if certificate is None else certificate.level
        self.monitor = Monitor(level, nn_available=controller.has_policy, reengage_fraction=reengage_fraction)
        self.log, self.log_raw, self.truth = log, log_raw, truth
        self.history: list[StepRecord] | None = [] if keep_history else None
        self.announce = announce
        self.failsafe = failsafe
        self._after_send = tuple(after_send)
        self.arming, self.land_detector, self.crash_detector = arming, land_detector, crash_detector
        self._on_landing = tuple(on_landing)
        self._set_landed = getattr(estimator, "set_landed", None)  # an estimator's zero-velocity constraint
        self._landed: bool | None = None  # last flag given to set_landed
        self._sent_thrust_N = math.nan  # collective thrust sent at the previous step
        self._sent_ref_vz = math.nan  # ... and its reference's vertical velocity
        self._no_estimate = ""  # armed without a usable estimate: "descending", "on the ground" or ""
        self._had_estimate = False  # a usable estimate since the vehicle was armed
        self.events: list[tuple[float, str, int]] = []
        self.steps = 0
        self.certified_steps = 0  # steps with V <= c
        self._healthy: bool | None = None
        self._t_ns0: float | None = None
        self._last_t = 0.0

    @property
    def lifted(self) -> LiftedState | None:
        """The lifted state a schema-2 certificate's V reads (None for schema 1 or none)."""
        return self._lifted

    # --- inputs ------------------------------------------------------------------------------
    def measure(self, r: Received) -> None:
        """Feed one decoded message to the estimator (and to the raw log with ``log_raw``)."""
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
        """One control step at t_s [s] without a link: :meth:`decide`, then :meth:`after_send`."""
        rec = self.decide(t_s)
        self.after_send(rec)
        return rec

    def decide(self, t_s: float) -> StepRecord:
        """Everything that the actuator command for the sample at t_s [s] depends on (events
        included): estimate, land and crash detection, failsafe, reference, V = s^T P s, monitor,
        controller, motor gate."""
        est = self.estimator.estimate(t_s)
        landing = self._detect(t_s, est)
        fs = None if self.failsafe is None else self.failsafe.step(t_s, est, self.event)
        if fs is not None and fs.reference is not None:
            ref = fs.reference
        else:
            ref = self.reference.sample_for(t_s, est)
        s = deviation(est.state, ref.state)
        x = s if self._lifted is None else self._lifted.z(s, self.controller.iota)
        V = float(x @ self.P @ x) if self.P is not None else math.nan
        decision = self.monitor.update(t_s, 0.0 if self.P is None else V, est.healthy)
        if fs is not None and not fs.decision.allow_nn:
            decision = replace(decision, use_nn=False, mode=f"failsafe: {fs.decision.phase}")
        motors_off = self.arming is not None and (not self.arming.armed or (landing is not None and landing.idle))
        flyable = usable(est)
        descend = self._without_estimate(t_s, est, flyable, motors_off, landing)
        motors_off = motors_off or (self._no_estimate == "on the ground")
        self.controller.hold_integrator(motors_off or descend)
        out = self.controller.step(t_s, s, decision.use_nn)
        if motors_off:
            out = _motors_off(out)
        elif descend:
            out = self.controller.descend(t_s, s, out.u_pd_N, out.u_nn_N)
        if self._lifted is not None:
            self._lifted.sent(out.thrust_N)
        self._sent_thrust_N = float(out.thrust_N.sum())
        self._sent_ref_vz = float(ref.state[8]) if flyable else -BLIND_DESCENT_M_S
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

    def _without_estimate(self, t_s: float, est: Estimate, flyable: bool, motors_off: bool,
                          landing: LandDetection | None) -> bool:
        """Armed without a usable estimate (module docstring): sets ``_no_estimate`` ("on the ground":
        motors off; "descending") and announces each change once; True when the step descends."""
        was = self._no_estimate
        armed = self.arming is not None and self.arming.armed
        if not armed:
            self._no_estimate, self._had_estimate = "", False
        elif flyable:
            self._no_estimate, self._had_estimate = "", True
        elif was == "on the ground" or motors_off or (landing is not None and landing.landed):
            # on the ground it stays until the estimate is back: without one the land detector cannot
            # see it (NaN is never still), and with the motors off it does not leave the ground
            self._no_estimate = "on the ground"
        else:
            self._no_estimate = "descending"
        if self._no_estimate and self._no_estimate != was:
            why = est.reason or "non-finite estimate"
            if self._no_estimate == "on the ground":
                self.event(t_s, f"no estimate on the ground: motors off ({why})", _SEVERITY_NOTICE)
            elif self._had_estimate:
                self.event(t_s, f"estimate lost: descending ({why})", _SEVERITY_CRITICAL)
            else:  # armed before the first estimate: in the air or on the ground, the descent tells
                self.event(t_s, f"no estimate yet: descending ({why})", SEVERITY_WARNING)
        return self._no_estimate == "descending"

    def _detect(self, t_s: float, est: Estimate) -> LandDetection | None:
        """Land and crash detection for the step at t_s [s] (module docstring)."""
        landing = None
        if self.land_detector is not None:
            landing = self.land_detector.update(t_s, LandInputs(est.state, self._sent_thrust_N, self._sent_ref_vz,
                                                                self.arming.armed))
            for sink in self._on_landing:
                sink(landing)
            if self._set_landed is not None and landing.landed != self._landed:
                self._set_landed(landing.landed)
            self._landed = landing.landed
        if self.crash_detector is not None:
            crash = self.crash_detector.update(t_s, est.state, self.arming.armed)
            if crash.new:
                self.arming.cut()
                self.event(t_s, f"crash detected: {crash.reason}", _SEVERITY_CRITICAL)
        return landing

    def after_send(self, rec: StepRecord) -> None:
        """What follows the actuator command of a decided step, off the sensor -> actuator window:
        the ``after_send`` work (the GCS exchange), then the flight log (/estimate, /reference,
        /control, /truth) and the history."""
        for work in self._after_send:
            work.after_send(rec)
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


def _motors_off(out: ControlOutput) -> ControlOutput:
    """The step's output with zero thrust, zero commands and zero channels."""
    zero = np.zeros_like(out.thrust_N)
    return replace(out, thrust_N=zero, motor_cmd=zero, controls=np.zeros_like(out.controls), saturated=False)
