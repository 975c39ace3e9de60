"""The control loop's lifecycle stages without sockets, on a scripted estimate: the motor gate
(disarmed, idle on the ground), the crash cut through the arming arbiter, and where the land
detection goes (the on_landing callables, the estimator's set_landed)."""
from types import SimpleNamespace

import numpy as np
import pytest

from rossgc_mav.core.model import nominal_gain
from rossgc_mav.flight.arming import ArmingArbiter
from rossgc_mav.flight.controller import Controller
from rossgc_mav.flight.crash_detector import CrashDetector, CrashDetectorConfig
from rossgc_mav.flight.land_detector import LandDetector, LandDetectorConfig
from rossgc_mav.flight.loop import ControlLoop
from rossgc_mav.flight.messages import Estimate, ReferenceSample

DT = 0.004


class ScriptedEstimator:
    """The estimate is what the test sets; set_landed calls are recorded."""

    counters = SimpleNamespace(state=0, rejected=0)

    def __init__(self):
        self.state, self.healthy, self.landed = np.zeros(12), True, []

    def set_landed(self, landed: bool) -> None:
        self.landed.append(landed)

    def estimate(self, t_s: float) -> Estimate:
        return Estimate(t_s, self.state.copy(), np.full(12, 1e-4), self.healthy, 0.0, "" if self.healthy else "test")


class ScriptedReference:
    def __init__(self, state):
        self.state = np.asarray(state, dtype=float)

    def sample_for(self, t_s, est):
        return ReferenceSample(t_s, self.state.copy(), 0.0, False)


@pytest.fixture
def rig(vehicle, model):
    link = SimpleNamespace(armed=False)
    arming = ArmingArbiter(link)
    est = ScriptedEstimator()
    ref = ScriptedReference(np.zeros(12))
    seen = []
    loop = ControlLoop(Controller(model, nominal_gain(vehicle)), est, ref, certificate=None, arming=arming,
                       land_detector=LandDetector(LandDetectorConfig(float(model.hover_thrust.sum()))),
                       crash_detector=CrashDetector(), on_landing=(seen.append,))
    return SimpleNamespace(loop=loop, link=link, arming=arming, est=est, ref=ref, seen=seen)


def fly(loop, t0, t1):
    return [loop.step(t) for t in np.arange(t0, t1 - 1e-9, DT)]


def test_disarmed_the_motors_are_at_zero_even_where_the_controller_would_hover(rig):
    rig.est.healthy = False  # before the first GPS fix: the controller alone would send hover thrust
    recs = fly(rig.loop, 0.0, 0.5)
    assert all(np.all(r.control.controls == 0) and np.all(r.control.thrust_N == 0) for r in recs)
    assert np.abs(recs[-1].control.u_pd_N).max() < 1e-9  # (what the controller computed stays in the record)
    rig.arming.request(True)
    rig.est.healthy = True
    rig.ref.state[2] = 1.0
    assert rig.loop.step(0.5).control.thrust_N.sum() > 0


def test_a_flip_cuts_the_motors_within_the_trigger_time_once_until_disarmed_and_armed_again(rig):
    rig.arming.request(True)
    rig.ref.state[2] = rig.est.state[2] = 2.0  # hovering in the air
    fly(rig.loop, 0.0, 1.0)
    rig.est.state[3] = np.radians(120.0)  # flipped
    recs = fly(rig.loop, 1.0, 1.5)
    cut = next(r.t_s for r in recs if np.all(r.control.controls == 0))
    assert cut - 1.0 == pytest.approx(CrashDetectorConfig().trigger_time_s, abs=2 * DT)
    assert not rig.link.armed and all(np.all(r.control.controls == 0) for r in recs if r.t_s >= cut)
    crashes = [(text, sev) for _, text, sev in rig.loop.events if text.startswith("crash detected")]
    assert crashes == [("crash detected: roll 120 deg > 60", 2)]  # once, MAV_SEVERITY_CRITICAL
    rig.est.state[3] = 0.0
    rig.arming.request(True)  # an owner that has not seen the cut: refused
    assert not rig.link.armed
    rig.arming.request(False)
    rig.arming.request(True)  # a new arming
    assert rig.link.armed and rig.loop.step(1.5).control.thrust_N.sum() > 0


def test_ground_contact_during_a_descent_idles_the_motors_and_the_detection_goes_out(rig):
    rig.arming.request(True)
    rig.ref.state[8] = -0.5  # a landing's commanded descent; the vehicle sits on the ground
    recs = fly(rig.loop, 0.0, 2.0)
    third = rig.loop.land_detector.config.trigger_time_s / 3
    idle = next(r.t_s for r in recs if np.all(r.control.controls == 0))
    assert idle == pytest.approx(third, abs=3 * DT)  # ground contact (after one step of thrust)
    assert all(np.all(r.control.controls == 0) for r in recs if r.t_s >= idle)
    assert len(rig.seen) == len(recs) and rig.seen[-1].landed and not rig.seen[0].landed
    assert rig.est.landed == [False, True]  # given when it changes
    rig.ref.state[8], rig.ref.state[2] = 0.5, 1.0  # a takeoff: the gate opens at the next step (the
    rig.loop.step(2.0)  # detector reads the reference that step sent)
    assert rig.loop.step(2.0 + DT).control.thrust_N.sum() > rig.loop.land_detector.config.hover_thrust_N


def test_the_detectors_need_the_arming_arbiter(vehicle, model):
    with pytest.raises(ValueError, match="arming arbiter"):
        ControlLoop(Controller(model, nominal_gain(vehicle)), ScriptedEstimator(), ScriptedReference(np.zeros(12)),
                    certificate=None, crash_detector=CrashDetector())
