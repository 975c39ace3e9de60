"""Land detector with a fake clock: the three PX4 stages and their timing, what keeps a flying
vehicle in the air, a takeoff from the ground, noise on the ground and the disarmed state."""
import math

import numpy as np
import pytest

from rossgc_mav.flight.land_detector import LandDetection, LandDetector, LandDetectorConfig, LandInputs

DT = 0.004
HOVER_N = 14.7
CFG = LandDetectorConfig(hover_thrust_N=HOVER_N)


def state(vz=0.0, vx=0.0, p=0.0):
    s = np.zeros(12)
    s[6], s[8], s[9] = vx, vz, p
    return s


def run(det, t0, t1, thrust=0.0, ref_vz=-0.5, armed=True, **kw):
    """Update every DT from t0 to t1 (exclusive) with fixed inputs; all detections."""
    return [det.update(t, LandInputs(state(**kw), thrust, ref_vz, armed)) for t in np.arange(t0, t1 - 1e-9, DT)]


def first(ds, what):
    return next(d.t_s for d in ds if getattr(d, what))


def test_disarmed_is_landed():
    d = LandDetector(CFG).update(0.0, LandInputs(state(vz=-3.0), math.nan, math.nan, armed=False))
    assert d == LandDetection.on_ground(0.0)


def test_a_landing_goes_through_the_stages_in_the_trigger_time():
    det = LandDetector(CFG)
    run(det, 0.0, 1.0, thrust=HOVER_N, vz=-0.5)  # descending in the air
    assert not det.update(1.0, LandInputs(state(vz=-0.5), HOVER_N, -0.5, True)).ground_contact
    # touchdown at t = 1: still, the reference still descending; the motors idle at ground contact
    ds, thrust = [], HOVER_N
    for t in np.arange(1.0, 3.0, DT):
        ds.append(det.update(t, LandInputs(state(), thrust, -0.5, True)))
        thrust = 0.0 if ds[-1].idle else 0.8 * HOVER_N
    third = CFG.trigger_time_s / 3
    assert first(ds, "ground_contact") == pytest.approx(1.0 + third, abs=2 * DT)
    assert first(ds, "idle") == first(ds, "ground_contact") and ds[-1].descending
    assert first(ds, "maybe_landed") == pytest.approx(1.0 + 2 * third, abs=3 * DT)
    assert first(ds, "landed") == pytest.approx(1.0 + CFG.trigger_time_s, abs=4 * DT)
    assert all(d.landed for d in ds if d.t_s > 2.1)


def test_low_thrust_alone_gives_ground_contact_but_hover_thrust_without_a_descent_does_not():
    det = LandDetector(CFG)
    assert not any(d.ground_contact for d in run(det, 0.0, 2.0, thrust=HOVER_N, ref_vz=0.0))  # hovering, still
    ds = run(det, 2.0, 4.0, thrust=0.2 * HOVER_N, ref_vz=0.0)
    assert first(ds, "ground_contact") == pytest.approx(2.0 + CFG.trigger_time_s / 3, abs=2 * DT)
    assert not any(d.maybe_landed for d in ds)  # 20 % of hover is low, not minimal
    assert not any(d.idle for d in ds)  # no commanded descent: the motors are not cut


@pytest.mark.parametrize("kw,stage", [({"vz": -0.5}, "ground_contact"), ({"vx": 2.0}, "ground_contact"),
                                      ({"p": 1.0, "thrust": 0.0}, "maybe_landed"),
                                      ({"vz": -0.2, "ref_vz": -0.2}, "ground_contact"),
                                      ({"vz": -0.12, "ref_vz": -0.2}, "ground_contact")])
def test_moving_rotating_or_following_a_slow_descent_is_not_landed(kw, stage):
    det = LandDetector(CFG)
    assert not any(getattr(d, stage) or d.landed for d in run(det, 0.0, 3.0, **{"thrust": HOVER_N, **kw}))


def test_unknown_thrust_or_state_is_never_landed():
    det = LandDetector(CFG)
    assert not any(d.maybe_landed for d in run(det, 0.0, 3.0, thrust=math.nan))
    det = LandDetector(CFG)
    ds = [det.update(t, LandInputs(np.full(12, math.nan), 0.0, -0.5, True)) for t in np.arange(0.0, 3.0, DT)]
    assert not any(d.ground_contact for d in ds)


def test_armed_on_the_ground_stays_landed_through_noise_and_a_takeoff_leaves_quickly():
    det = LandDetector(CFG)
    run(det, 0.0, 0.5, armed=False)
    assert all(d.landed for d in run(det, 0.5, 2.0))  # armed, idle: landed from the start
    spike = run(det, 2.0, 2.0 + CFG.release_time_s / 2, vz=0.5)  # an estimate glitch
    assert all(d.landed for d in spike + run(det, spike[-1].t_s + DT, 3.0))
    ds = run(det, 3.0, 4.0, thrust=1.2 * HOVER_N, ref_vz=0.3)  # takeoff: thrust up, climbing reference
    off = next(d.t_s for d in ds if not d.landed)
    assert off == pytest.approx(3.0 + CFG.release_time_s, abs=2 * DT)
    assert not any(d.idle for d in ds)


def test_the_first_armed_update_starts_in_the_air():
    det = LandDetector(CFG)
    d = det.update(0.0, LandInputs(state(), HOVER_N, 0.0, True))
    assert not (d.ground_contact or d.maybe_landed or d.landed)


@pytest.mark.parametrize("bad", [{"hover_thrust_N": 0.0}, {"trigger_time_s": -1.0}, {"max_climb_rate_m_s": math.nan}])
def test_config_refuses_bad_values_naming_the_field(bad):
    with pytest.raises(ValueError, match="LandDetectorConfig"):
        LandDetectorConfig(**{"hover_thrust_N": HOVER_N, **bad})
