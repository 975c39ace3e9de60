"""The control loop's lifecycle stages without sockets, on a scripted estimate: the motor gate
(disarmed, idle on the ground), the crash cut through the arming arbiter, and where the land
detection goes (the on_landing callables, the estimator's set_landed)."""
from types import SimpleNamespace

import numpy as np
import pytest

from rossgc_mav.core.model import QuadModel, nominal_gain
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
        self.age_s = 0.0  # inf: a stream the filter needs was never fused (before the first GPS fix)

    def set_landed(self, landed: bool) -> None:
        self.landed.append(landed)

    def estimate(self, t_s: float) -> Estimate:
        return Estimate(t_s, self.state.copy(), np.full(12, 1e-4), self.healthy, self.age_s,
                        "" if self.healthy else "test")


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


# --- without an estimate: motors off on the ground, the descent in the air ---------------------------
def lost_events(loop):
    return [(text, sev) for _, text, sev in loop.events if "estimate" in text and "descending" in text
            or text.startswith("no estimate")]


def test_a_landed_vehicle_keeps_its_motors_off_when_the_estimate_turns_non_finite(rig):
    rig.arming.request(True)
    rig.ref.state[8] = -0.5  # a landing on the ground: idle, then landed
    assert fly(rig.loop, 0.0, 1.5)[-1].control.thrust_N.sum() == 0 and rig.seen[-1].landed
    rig.ref.state[8] = 0.0  # the descent is over; the estimate goes
    rig.est.state[:] = np.nan
    rig.est.healthy = False
    recs = fly(rig.loop, 1.5, 3.0)  # NaN is never still: the land detector loses the ground, the gate does not
    assert not rig.seen[-1].ground_contact
    assert all(np.all(r.control.controls == 0) for r in recs) and rig.link.armed
    assert lost_events(rig.loop) == [("no estimate on the ground: motors off (test)", 5)]


def test_airborne_a_non_finite_estimate_descends_below_hover_announced_once_per_loss(rig, model):
    from rossgc_mav.flight.controller import DESCEND_FRACTION

    rig.arming.request(True)
    rig.ref.state[2] = rig.est.state[2] = 2.0  # hovering in the air
    fly(rig.loop, 0.0, 1.0)
    rig.est.state[:] = np.nan  # (an estimator that does not even call it unhealthy)
    recs = fly(rig.loop, 1.0, 2.0)
    for r in recs:
        np.testing.assert_allclose(r.control.thrust_N, DESCEND_FRACTION * model.hover_thrust)
        assert np.all(np.isfinite(r.control.controls)) and r.control.controls.max() > 0
    assert rig.link.armed
    assert lost_events(rig.loop) == [("estimate lost: descending (non-finite estimate)", 2)]  # once, CRITICAL
    rig.est.state[:] = 0.0
    rig.est.state[2] = 2.0
    back = fly(rig.loop, 2.0, 2.5)  # the estimate is back: the controller flies again
    np.testing.assert_allclose(back[-1].control.thrust_N, model.hover_thrust, atol=1e-6)
    rig.est.state[8] = np.nan
    fly(rig.loop, 2.5, 2.6)
    assert [t for t, _ in lost_events(rig.loop)] == ["estimate lost: descending (non-finite estimate)"] * 2


def test_armed_on_the_ground_before_the_first_fix_the_descent_finds_the_ground_and_the_motors_stay_off(rig):
    """A start before the first GPS fix (a finite IMU-only estimate, its GPS age infinite): the land
    detector starts in the air, so the loop descends; the vehicle does not follow (it sits on the
    ground), the land detector sees it hit the ground, and the motors are off until the fix."""
    rig.est.age_s, rig.est.healthy = np.inf, False
    rig.ref.state[2] = 1.0  # the reference would take off
    rig.arming.request(True)
    recs = fly(rig.loop, 0.0, 3.0)
    off = next(r.t_s for r in recs if np.all(r.control.controls == 0))
    third = rig.loop.land_detector.config.trigger_time_s / 3
    assert off == pytest.approx(third, abs=3 * DT)
    assert all(r.control.thrust_N.sum() < rig.loop.land_detector.config.hover_thrust_N for r in recs)  # no lift
    assert all(np.all(r.control.controls == 0) for r in recs if r.t_s >= off) and rig.seen[-1].landed
    assert lost_events(rig.loop) == [("no estimate yet: descending (test)", 4),
                                     ("no estimate on the ground: motors off (test)", 5)]
    rig.est.age_s, rig.est.healthy = 0.0, True  # the first fix
    recs = fly(rig.loop, 3.0, 3.5)
    assert recs[-1].control.thrust_N.sum() > rig.loop.land_detector.config.hover_thrust_N  # takes off


def test_in_the_air_before_the_first_fix_a_vehicle_that_follows_the_descent_is_not_taken_for_landed(rig, model):
    """Taken over in the air without an estimate: the vehicle sinks with the descent (about 1 m/s^2,
    its estimate from the IMU shows it), and the land detector never finds ground contact."""
    rig.est.age_s = np.inf
    rig.est.state[2] = 5.0
    rig.arming.request(True)
    g = 9.807
    recs = []
    for t in np.arange(0.0, 2.0 - 1e-9, DT):
        recs.append(rig.loop.step(t))
        sink = g * (1.0 - recs[-1].control.thrust_N.sum() / model.hover_thrust.sum())  # [m/s^2]
        rig.est.state[8] -= sink * DT
        rig.est.state[2] += rig.est.state[8] * DT
    assert all(r.control.controls.max() > 0 for r in recs) and not any(d.ground_contact for d in rig.seen)
    assert rig.est.state[8] < -1.5


def test_a_fix_before_the_first_imu_sample_waits_for_it(vehicle):
    """A simulator sends the fix of time t before the sensors of t: the INS filter keeps the newest fix
    that comes before its first IMU sample and fuses it right after, so it has its first fix at once,
    also through the loop."""
    from rossgc_mav.flight.estimation.ins_ekf import InsEkf
    from rossgc_mav.flight.messages import GpsMeasurement, ImuMeasurement
    from rossgc_mav.links.px4 import Received

    def imu(t):
        return Received("imu", ImuMeasurement(t, np.zeros(3), np.array([0.0, 0.0, vehicle.gravity_m_s2]),
                                              np.array([0.2, 0.0, -0.4]), 488.0), None)

    def fix(t, north_m=0.0):
        return Received("gps", GpsMeasurement(t, np.array([north_m, 0.0, 0.0]), np.zeros(3), (0.3, 0.4)), None)

    alone = InsEkf(vehicle.gravity_m_s2)
    alone.on_gps(fix(-0.004, 5.0).data)  # an older one: replaced by the newest
    alone.on_gps(fix(0.0).data)
    alone.on_imu(imu(0.0).data)
    est = alone.estimate(0.0)
    assert est.reason != "no GPS fix fused yet" and alone.counters.stale == 0 and alone.counters.gps == 2
    assert abs(est.state[0]) < 0.5  # the newest fix (0 m), not the older one (5 m north)
    ekf = InsEkf(vehicle.gravity_m_s2)
    loop = ControlLoop(Controller(QuadModel.from_vehicle(vehicle), nominal_gain(vehicle)), ekf,
                       ScriptedReference(np.zeros(12)), certificate=None)
    loop.measure(fix(0.0))
    loop.measure(imu(0.0))
    assert ekf.counters.stale == 0 and ekf.estimate(0.0).reason != "no GPS fix fused yet"
    loop.measure(fix(0.004))
    assert ekf.counters.gps == 2 and ekf.counters.stale == 0
