"""The composition root of the flight stack: the one place that puts a checked
:class:`~rossgc_mav.artifacts.flight_setup.FlightSetup` together with a simulator link and a
reference into a flying service - controller, estimator, arming arbiter, land and crash detectors,
failsafe supervisor, GCS reference, :class:`~rossgc_mav.flight.loop.ControlLoop` and
:class:`~rossgc_mav.flight.service.FlightService`. rossgc serve, rossgc fly, tools/soak.py,
tools/bench_loop.py and the service tests all build through :func:`build_stack`.

GCS mode lives a layer above (rossgc_mav.gcs); it comes in as a factory that gets the stack's
arming arbiter: ``gcs=lambda arming: CommandedReference(face, arming, certificate_ok=...)``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from rossgc_mav.artifacts.flight_setup import FlightSetup
from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.controller import Controller
from rossgc_mav.flight.crash_detector import CrashDetector
from rossgc_mav.flight.estimation.estimators import make_estimator
from rossgc_mav.flight.failsafe.policy import FailsafeConfig
from rossgc_mav.flight.failsafe.supervisor import FailsafeSupervisor
from rossgc_mav.flight.land_detector import LandDetector, LandDetectorConfig
from rossgc_mav.flight.log.flightlog import FlightLog
from rossgc_mav.flight.loop import ControlLoop
from rossgc_mav.flight.ports import Estimator, GcsReference, Reference, SimulatorLink
from rossgc_mav.flight.scripted import FlightScript
from rossgc_mav.flight.service import FlightService

__all__ = ["FlightStack", "build_stack"]


@dataclass(frozen=True)
class FlightStack:
    """What :func:`build_stack` made."""

    loop: ControlLoop
    service: FlightService | None  # None without a link (a loop fed recorded measurements)
    arming: ArmingArbiter | None  # the link's one arming owner; None without a link
    commanded: GcsReference | None  # GCS mode's reference (also loop.reference), else None

    @property
    def estimator(self) -> Estimator:
        return self.loop.estimator


def build_stack(setup: FlightSetup, link: SimulatorLink | None, reference: Reference | None = None, *,
                gcs: Callable[[ArmingArbiter], GcsReference] | None = None, source: str = "sensors",
                mag_declination_rad: float | None = 0.0, gps_delay_s: float = 0.0,
                failsafe: FailsafeConfig | None = None,
                log: FlightLog | None = None, log_raw: bool = False, truth: Callable[[], np.ndarray] | None = None,
                keep_history: bool = False, announce: Callable[[str, int], None] | None = None,
                on_home: Callable[[GeoOrigin, Estimator], None] | None = None,
                link_timeout_s: float = 5.0) -> FlightStack:
    """Build the flight stack for ``setup`` on ``link``.

    Parameters
    ----------
    setup : vehicle, model, nominal gain K (4, 12), certificate (P, c) and policy; flies PD+NN under
        the monitor with a policy, PD only without (``dataclasses.replace(setup, policy=None)``).
    link : the simulator link, or None for a loop alone (``loop.step`` on recorded measurements:
        no service, arming, land or crash detection, failsafe or GCS).
    reference : what to fly (a PathReference); exactly one of ``reference`` and ``gcs``.
    gcs : arming arbiter -> a commanded reference that owns arming: GCS mode's
        (gcs.reference.CommandedReference) or a scripted flight from the ground
        (flight.scripted.ScriptedFlight). It is the loop's reference, its after-send work, the
        failsafe's commander, and it gets the land detection (``on_landing``) as the failsafe does.
    source : estimator, a key of estimation.estimators.ESTIMATORS ("sensors" or "state").
    mag_declination_rad : magnetic declination [rad] for the INS EKF; None: set by ``on_home``.
    gps_delay_s : how long before its time stamp a GPS fix was measured [s] (both estimators).
    failsafe : the failsafe's config; None: no failsafe.
    log, log_raw, truth, keep_history, announce : as ControlLoop (announce: (text, MAV_SEVERITY)).
    on_home : (home, estimator) -> None, once the link knows its geodetic home (FlightService).
    link_timeout_s : the service stops after this long [s] without a message (wall clock).
    """
    if (reference is None) == (gcs is None):
        raise ValueError("build_stack needs a reference or a GCS reference factory (gcs=), exactly one")
    if link is None and (gcs is not None or failsafe is not None or on_home is not None):
        raise ValueError("GCS mode, the failsafe and on_home need a simulator link")
    arming = None if link is None else ArmingArbiter(link)
    commanded = None if gcs is None else gcs(arming)
    estimator = make_estimator(source, gravity_m_s2=setup.vehicle.gravity_m_s2,
                               mag_declination_rad=mag_declination_rad, gps_delay_s=gps_delay_s)
    supervisor = None if failsafe is None else FailsafeSupervisor(arming, commanded=commanded, config=failsafe)
    land = None if link is None else LandDetector(LandDetectorConfig(float(setup.model.hover_thrust.sum())))
    loop = ControlLoop(Controller(setup.model, setup.K, setup.policy, Ki=setup.vehicle.integral_gain), estimator,
                       reference if commanded is None else commanded, certificate=setup.certificate, log=log,
                       log_raw=log_raw, truth=truth, keep_history=keep_history, announce=announce,
                       failsafe=supervisor, after_send=() if commanded is None else (commanded,), arming=arming,
                       land_detector=land, crash_detector=None if link is None else CrashDetector(),
                       on_landing=tuple(x.on_landing for x in (supervisor, commanded) if x is not None))
    _bind_governor(loop)
    script = commanded if isinstance(commanded, FlightScript) else getattr(commanded, "script", None)
    if script is not None:  # a flight from the ground: its events in the flight log
        script.on_event = loop.event
    service = None
    if link is not None:
        home_hook = None if on_home is None else (lambda home: on_home(home, estimator))
        service = FlightService(link, loop, arming, source=source, link_timeout_s=link_timeout_s, on_home=home_hook,
                                arm_at_start=commanded is None)
    return FlightStack(loop, service, arming, commanded)


def _bind_governor(loop: ControlLoop) -> None:
    """A governor on a schema-2 certificate's lifted P reads the rest of z (thrusts, delay line,
    integrators) from this loop; one on a 12-state P against a lifted certificate is refused."""
    gov = getattr(loop.reference, "governor", None)
    if gov is None:
        return
    if loop.lifted is not None and gov.lifted:
        gov.bind_rest(lambda: loop.lifted.rest(loop.controller.iota))
    elif (loop.lifted is not None) != gov.lifted:
        raise ValueError("the governor's P and the certificate's V differ (schema 1 vs the lifted schema 2)")
