"""The named seams of the flight stack: what the control loop and the service call on the parts
they are given, as :class:`typing.Protocol` s (structural: an implementation needs no base class).

========================  =====================================================  ==============================
port                      who uses it                                            implementations
========================  =====================================================  ==============================
:class:`Estimator`        ControlLoop (measure, estimate), FlightService         estimation.ins_ekf.InsEkf,
                          (counters), the land detector (set_landed)             estimation.state_kf.StateKf
:class:`Reference`        ControlLoop.decide                                     reference.PathReference,
                                                                                 gcs.reference.CommandedReference
:class:`AfterSend`        ControlLoop.after_send (off the timed window)          gcs.reference.CommandedReference
:class:`GcsCommands`      FailsafeSupervisor (GCS mode)                          gcs.reference.CommandedReference
:class:`SimulatorLink`    FlightService, ArmingArbiter                           links.px4.Px4Link,
                                                                                 links.ardupilot.ArduPilotJsonLink
:class:`Supervisor`       ControlLoop.decide                                     failsafe.supervisor.FailsafeSupervisor
========================  =====================================================  ==============================

Times are seconds on the sensor clock (simulated time in SITL) unless a port says otherwise; states
are (12,) in paper order and frame (rossgc_mav.flight.messages).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Protocol

import numpy as np

from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.flight.messages import (Estimate, GpsMeasurement, ImuMeasurement, ReferenceSample, StateMeasurement,
                                        StepRecord)
from rossgc_mav.links.px4 import Received

if TYPE_CHECKING:  # the supervisor's result type; its module needs the ports at run time
    from rossgc_mav.flight.failsafe.supervisor import FailsafeStep

__all__ = ["AfterSend", "Announce", "Estimator", "EstimatorCounters", "GcsCommands", "GcsReference", "LinkDecoder",
           "Reference", "SimulatorLink", "Supervisor"]

Announce = Callable[[float, str, int], None]
"""An event sink ``(t_s, text, MAV_SEVERITY)``: ControlLoop.event (flight log, STATUSTEXT)."""


class EstimatorCounters(Protocol):
    state: int  # state messages received (the service re-requests the stream while it is 0)
    rejected: int  # gated innovations (ServiceSummary.estimator_rejections)
    gps_resets: int  # position and velocity reset to GPS after rejected fixes in a row
    gps_rejected: int  # GPS fixes beyond the innovation gate


class Estimator(Protocol):
    """A state estimator fed paper-frame measurements; ``estimate(t_s)`` predicts to t_s [s]."""

    counters: EstimatorCounters

    def on_imu(self, m: ImuMeasurement) -> None: ...

    def on_gps(self, m: GpsMeasurement) -> None: ...

    def on_state(self, m: StateMeasurement) -> None: ...

    def set_landed(self, landed: bool) -> None:
        """Whether the vehicle is on the ground (the land detector's verdict, given whenever it
        changes): while landed the INS filter fuses zero velocity; a filter may ignore it."""

    def estimate(self, t_s: float) -> Estimate: ...


class Reference(Protocol):
    """What the state should be at t_s [s], given the loop's estimate of this step."""

    def sample_for(self, t_s: float, est: Estimate) -> ReferenceSample: ...


class AfterSend(Protocol):
    """Work of a step that the actuator command does not wait for (socket I/O with ground stations);
    what it receives takes effect at the next step."""

    def after_send(self, rec: StepRecord) -> None: ...


class GcsCommands(Protocol):
    """What the failsafe reads from and gives to the ground-station commander."""

    last_heard_s: float | None  # wall clock [s] (the GCS face's) of the last message a ground station sent
    armed: bool  # the commander's armed state after its last step
    landed: bool  # ... and whether it holds the vehicle on the ground

    def inject(self, command) -> None:
        """Hand the commander a command of the service's own (rossgc_mav.flight.commander)."""


class GcsReference(Reference, AfterSend, GcsCommands, Protocol):
    """The reference of GCS mode (gcs.reference.CommandedReference): all three roles."""


class LinkDecoder(Protocol):
    drops: dict[str, int]  # dropped messages by reason
    home: GeoOrigin | None  # the geodetic origin of the paper frame, once known


class SimulatorLink(Protocol):
    """The autopilot side of a simulator link, messages decoded into the paper frame."""

    lockstep: bool  # the simulator waits for an answer to every sensor sample
    armed: bool  # written by rossgc_mav.flight.arming.ArmingArbiter only
    closed: bool  # the simulator closed the link (a TCP stream's end): nothing more will come
    decoder: LinkDecoder

    def poll(self, timeout_s: float) -> list[Received]: ...

    def heartbeat_if_due(self, sim_time_s: float | None) -> None: ...

    def send_heartbeat(self) -> None: ...

    def send_actuators(self, t_s: float, controls: np.ndarray) -> None:
        """Send the (16,) actuator channels in [0, 1] for the sample at t_s [s]."""

    def resend_actuators(self) -> None: ...

    def request_state_stream(self, rate_hz: float) -> None: ...

    def send_statustext(self, text: str, severity: int) -> None: ...

    def close(self) -> None: ...


class Supervisor(Protocol):
    """The failsafe in the loop: one decision per control step, before the reference is sampled."""

    def step(self, t_s: float, est: Estimate, announce: Announce) -> FailsafeStep: ...
