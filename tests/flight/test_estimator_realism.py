"""The estimators against what real simulators do (tests/flight/estimation_chain.py): GPS delayed
200 ms and stamped when sent (jMAVSim), a GPS that jumps, the ground, 9.5 s without a fix at the
start, a state message with a wrong altitude. The step manoeuvre is flown on the estimate,
as the service flies it, so the estimator's errors come back as motion."""
import math

import numpy as np
import pytest
from estimation_chain import Chain, declination, errors, steps_1p4

from rossgc_mav.flight.estimation.estimators import make_estimator
from rossgc_mav.flight.estimation.ins_ekf import InsEkf
from rossgc_mav.flight.estimation.state_kf import StateKf
from sim.sensors import SensorNoise

JMAVSIM_GPS_DELAY_S = 0.2


def _step_flight(vehicle, model, delay_s):
    """30 s of 1.4 m steps with GPS 200 ms late, the INS EKF told delay_s [s]."""
    ch = Chain(vehicle, model, gps_delay_s=JMAVSIM_GPS_DELAY_S)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors), gps_delay_s=delay_s)
    return ekf, ch.fly(ekf, 30.0, ref=steps_1p4, on_estimate=True)


def test_delayed_gps_is_fused_at_its_measurement_time(vehicle, model):
    ekf, rows = _step_flight(vehicle, model, JMAVSIM_GPS_DELAY_S)
    assert ekf.counters.rejected == 0 and ekf.counters.gps_resets == 0
    # the first fix is the one stamped 0.2 s (measured at the start): fit once the tilt converged
    assert all(est.healthy for tr, est in rows if tr.time_s >= 1.0)
    assert errors(rows, 1.0)[0:3].max() < 0.1  # m
    assert max(np.abs(tr.state[6:9]).max() for tr, _ in rows) > 1.0  # the steps were flown fast


def test_an_undeclared_gps_delay_is_rejected_in_the_steps(vehicle, model):
    """The same flight told no delay: the fixes lag the IMU by 0.2 s and are rejected in the steps;
    five in a row reset position and velocity to GPS."""
    ekf, rows = _step_flight(vehicle, model, 0.0)
    assert ekf.counters.rejected >= 5 and ekf.counters.gps_resets >= 1
    assert errors(rows, 1.0)[0:3].max() > 0.3


def test_a_gps_jump_resets_position_and_velocity(vehicle, model):
    """A fix that jumps 5 m and stays there: five rejected fixes, then the filter is on the new
    position at once (it used to flap between rejections and single accepted fixes)."""
    ch = Chain(vehicle, model)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors), gps_reset_after=5)
    ch.fly(ekf, 2.0)
    ch.gps_shift_m = np.array([4.0, -3.0, 0.0])
    rows = ch.fly(ekf, 2.0)
    c = ekf.counters
    assert (c.gps_resets, c.rejected, c.consecutive_rejections) == (1, 5, 0)
    assert all(est.healthy for _, est in rows)  # 0.5 s of the IMU alone: still fit
    after = [(tr, est) for tr, est in rows if tr.time_s >= 2.5]
    assert max(np.abs(est.state[0:3] - tr.state[0:3] - ch.gps_shift_m).max() for tr, est in after) < 0.2


def _sixty_s_on_the_ground(vehicle, model, landed):
    """(truth, estimate) rows of 60 s on the ground from 5 s after the first fix: GPS as noisy as
    it says (0.3 m), the baro wandering 0.4 m a minute."""
    ch = Chain(vehicle, model, seed=1, ground=True, noise=SensorNoise(gps_pos_m=0.3), baro_walk_m_sqrt_s=0.05)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors))
    ekf.set_landed(landed)
    rows = ch.fly(ekf, 66.0, ref=None, gps_from_s=1.0)
    return [(tr, est) for tr, est in rows if tr.time_s >= 6.0]


def test_landed_holds_velocity_and_height(vehicle, model):
    landed, free = (_sixty_s_on_the_ground(vehicle, model, flag) for flag in (True, False))

    def z_err(rows):
        return np.array([est.state[2] - tr.state[2] for tr, est in rows])

    assert all(est.healthy for _, est in landed)
    assert np.abs(z_err(landed)).max() < 0.1 and errors(landed, 0.0)[6:9].max() < 0.015
    # the same run without the zero-velocity updates follows the baro and GPS noise
    assert errors(free, 0.0)[6:9].max() > 2 * errors(landed, 0.0)[6:9].max()
    assert np.sqrt(np.mean(z_err(free) ** 2)) > 1.3 * np.sqrt(np.mean(z_err(landed) ** 2))


def test_no_health_before_the_first_fix(vehicle, model):
    """jMAVSim's first fix comes 9.5 s after its start; with a known declination the filter runs
    on the IMU from the first sample, unhealthy all that time, fit soon after the fix."""
    ch = Chain(vehicle, model, ground=True)
    ekf = InsEkf(vehicle.gravity_m_s2, mag_declination_rad=declination(ch.sensors))
    rows = ch.fly(ekf, 11.0, ref=None, gps_from_s=9.5)
    before = [est for tr, est in rows if tr.time_s < 9.5]
    assert all(not est.healthy and est.reason == "no GPS fix fused yet" for est in before)
    first = next(i for i, (_, est) in enumerate(rows) if est.healthy)
    assert rows[first][0].time_s <= 10.0
    err = errors(rows[first:], 0.0)
    assert err[0:3].max() < 0.2 and err[3:6].max() < 0.02 and err[6:9].max() < 0.1


@pytest.mark.parametrize("gps_from_s", [0.0, 2.0])
def test_state_kf_is_never_healthy_on_a_wrong_altitude(vehicle, model, gps_from_s):
    """jMAVSim's HIL_STATE_QUATERNION alt (local NED z) read as AMSL: GPS first (the home from
    GPS: the state says -488 m) or the state stream first (the home from it: GPS says +488 m)."""
    ch = Chain(vehicle, model)
    if gps_from_s:
        ch.gps_shift_m[2] = 488.0
    else:
        ch.state_shift_m[2] = -488.0
    kf = StateKf()
    rows = ch.fly(kf, 3.0, state_every=5, gps_from_s=gps_from_s)
    assert not any(est.healthy for _, est in rows)
    assert "state z" in rows[-1][1].reason and "GPS" in rows[-1][1].reason
    assert kf.counters.rejected > 0


@pytest.mark.parametrize("delay_s", [JMAVSIM_GPS_DELAY_S, 0.0])
def test_state_kf_agrees_with_late_gps_in_the_steps(vehicle, model, delay_s):
    """Right state messages against GPS 200 ms late pass the check in the steps, the delay told
    or not."""
    ch = Chain(vehicle, model, gps_delay_s=JMAVSIM_GPS_DELAY_S)
    kf = make_estimator("state", gravity_m_s2=vehicle.gravity_m_s2, gps_delay_s=delay_s)
    rows = ch.fly(kf, 30.0, state_every=5, ref=steps_1p4, on_estimate=True)
    assert kf.counters.rejected == 0
    assert all(est.healthy for tr, est in rows if tr.time_s >= 0.1)


def test_state_kf_waits_for_gps_when_the_simulator_sends_it(vehicle, model):
    ch = Chain(vehicle, model)
    kf = StateKf()
    rows = ch.fly(kf, 1.0, state_every=5, gps_from_s=math.inf)  # HIL_SENSOR with a baro: GPS will come
    assert not rows[-1][1].healthy and rows[-1][1].reason == "state messages not checked against GPS yet"
    rows = ch.fly(kf, 0.5, state_every=5)
    assert rows[-1][1].healthy


@pytest.mark.parametrize("source", ["sensors", "state"])
def test_the_gps_delay_reaches_the_estimator_from_the_command_line(vehicle, model, source):
    import argparse

    from rossgc_mav.apps import serve
    from rossgc_mav.artifacts.flight_setup import FlightSetup
    from rossgc_mav.core.model import nominal_gain
    from rossgc_mav.flight import reference as refmod
    from rossgc_mav.flight.stack import build_stack

    p = argparse.ArgumentParser()
    serve.add_arguments(p)
    assert p.parse_args([]).gps_delay_ms == 0.0
    with pytest.raises(SystemExit):
        p.parse_args(["--gps-delay-ms", "-5"])
    args = p.parse_args(["--gps-delay-ms", "200"])
    setup = FlightSetup(vehicle, model, nominal_gain(vehicle), None, None)
    stack = build_stack(setup, None, refmod.setpoint([0, 0, 1]), source=source, gps_delay_s=args.gps_delay_ms * 1e-3)
    assert stack.estimator.gps_delay_s == pytest.approx(0.2)
