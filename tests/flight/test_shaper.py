"""The setpoint shaper: a far target is flown at the speed limit within the acceleration (tilt)
limit and stopped at without overshoot; velocity mode follows the asked velocity, clipped."""
import math

import numpy as np
import pytest

from rossgc_mav.flight.shaper import SetpointShaper, ShaperLimits

DT = 0.004


def run(shaper, seconds, **kw):
    return np.array([shaper.step(DT, **kw) for _ in range(int(round(seconds / DT)))])


def test_a_100_m_step_is_flown_at_the_speed_limit_and_stops_at_the_target():
    lim = ShaperLimits(xy_vel_max_m_s=5.0, acc_hor_m_s2=3.0)
    sh = SetpointShaper(lim)
    sh.reset([0, 0, 2])
    out = run(sh, 40.0, target_m=[100.0, 0.0, 2.0])
    speed = np.linalg.norm(out[:, 3:5], axis=1)
    acc = np.linalg.norm(out[:, 6:8], axis=1)
    assert speed.max() == pytest.approx(5.0, rel=1e-9)
    assert acc.max() <= 3.0 + 1e-9
    assert out[:, 0].max() <= 100.0 + 1e-9  # no overshoot
    np.testing.assert_allclose(out[-1, 0:3], [100, 0, 2], atol=1e-6)
    np.testing.assert_allclose(out[-1, 3:6], 0, atol=1e-9)
    # the time it takes: accelerate and brake 5/3 s each (25/6 m each), cruise 100 - 25/3 m at 5 m/s
    t_arrive = DT * np.argmax(np.linalg.norm(out[:, 0:3] - [100, 0, 2], axis=1) < 0.01)
    assert t_arrive == pytest.approx(2 * 5 / 3 + (100 - 25 / 3) / 5, abs=0.2)


def test_the_tilt_limit_caps_the_horizontal_acceleration():
    lim = ShaperLimits(acc_hor_m_s2=20.0, tilt_max_rad=math.radians(20.0))
    sh = SetpointShaper(lim)
    out = run(sh, 5.0, target_m=[50.0, 50.0, 0.0])
    assert np.linalg.norm(out[:, 6:8], axis=1).max() == pytest.approx(9.81 * math.tan(math.radians(20.0)), rel=1e-9)


def test_climb_and_descent_keep_their_own_limits():
    sh = SetpointShaper(ShaperLimits(z_vel_max_up_m_s=2.0, z_vel_max_dn_m_s=1.0))
    up = run(sh, 10.0, target_m=[0, 0, 10.0])
    assert up[:, 5].max() == pytest.approx(2.0) and up[-1, 2] == pytest.approx(10.0, abs=1e-6)
    down = run(sh, 15.0, target_m=[0, 0, 0.0])
    assert down[:, 5].min() == pytest.approx(-1.0) and down[-1, 2] == pytest.approx(0.0, abs=1e-6)


def test_velocity_mode_follows_the_asked_velocity_clipped_and_holds_the_rest():
    sh = SetpointShaper(ShaperLimits(xy_vel_max_m_s=3.0))
    sh.reset([0, 0, 2])
    out = run(sh, 3.0, velocity_m_s=[1.0, 0.0, float("nan")])  # z: no velocity, no target: held
    np.testing.assert_allclose(out[-1, 3:6], [1.0, 0.0, 0.0], atol=1e-9)
    assert out[-1, 2] == pytest.approx(2.0)  # z held
    fast = run(sh, 5.0, velocity_m_s=[10.0, 10.0, 9.0])
    assert np.linalg.norm(fast[-1, 3:5]) == pytest.approx(3.0) and fast[-1, 5] == pytest.approx(3.0)


def test_velocity_horizontally_and_a_height_target_together():
    sh = SetpointShaper()
    out = run(sh, 8.0, target_m=[float("nan"), float("nan"), 3.0], velocity_m_s=[0.0, 2.0, float("nan")])
    np.testing.assert_allclose(out[-1, [2, 3, 4, 5]], [3.0, 0.0, 2.0, 0.0], atol=1e-9)


def test_bad_limits_are_refused():
    with pytest.raises(ValueError, match="acc_hor_m_s2"):
        ShaperLimits(acc_hor_m_s2=0.0)
    with pytest.raises(ValueError, match="tilt_max_rad"):
        ShaperLimits(tilt_max_rad=2.0)
