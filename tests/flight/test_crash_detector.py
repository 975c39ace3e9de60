"""Crash detector with a fake clock: roll or pitch beyond the limit for the trigger time, once,
latched until the vehicle is armed again."""
import math

import numpy as np
import pytest

from rossgc_mav.flight.crash_detector import CrashDetector, CrashDetectorConfig

DT = 0.004


def tilted(roll_deg=0.0, pitch_deg=0.0):
    s = np.zeros(12)
    s[3], s[4] = math.radians(roll_deg), math.radians(pitch_deg)
    return s


def run(det, t0, t1, armed=True, **kw):
    return [det.update(t, tilted(**kw), armed) for t in np.arange(t0, t1 - 1e-9, DT)]


@pytest.mark.parametrize("kw,word", [({"roll_deg": 120.0}, "roll"), ({"pitch_deg": -75.0}, "pitch"),
                                     ({"roll_deg": 180.0}, "roll")])
def test_a_tilt_beyond_the_limit_for_the_trigger_time_is_a_crash_announced_once(kw, word):
    det = CrashDetector()
    assert not any(d.crashed for d in run(det, 0.0, 1.0, roll_deg=30.0, pitch_deg=-30.0))
    ds = run(det, 1.0, 2.0, **kw)
    k = [i for i, d in enumerate(ds) if d.new]
    assert len(k) == 1 and word in ds[k[0]].reason
    assert k[0] * DT == pytest.approx(CrashDetectorConfig().trigger_time_s, abs=1.5 * DT)
    assert not any(d.crashed for d in ds[:k[0]]) and all(d.crashed for d in ds[k[0]:])
    assert all(d.crashed and not d.new for d in run(det, 2.0, 3.0))  # latched, even level again


def test_a_short_tilt_and_a_disarmed_vehicle_are_no_crash():
    det = CrashDetector()
    assert not any(d.crashed for d in run(det, 0.0, 0.05, roll_deg=90.0))
    assert not any(d.crashed for d in run(det, 0.05, 1.0))
    assert not any(d.crashed for d in run(det, 1.0, 2.0, armed=False, roll_deg=90.0))


def test_the_crash_clears_at_the_next_arming():
    det = CrashDetector()
    run(det, 0.0, 1.0, roll_deg=90.0)
    assert run(det, 1.0, 1.1, armed=False)[-1].crashed  # disarmed: still latched (stay disarmed)
    again = run(det, 1.1, 1.5)
    assert not any(d.crashed for d in again)


def test_config_refuses_bad_values_naming_the_field():
    with pytest.raises(ValueError, match="CrashDetectorConfig"):
        CrashDetectorConfig(trigger_time_s=math.nan)


# --- impact + no climb ------------------------------------------------------------------------------
def vertical(z, vz):
    s = np.zeros(12)
    s[2], s[8] = z, vz
    return s


def profile(det, segments, t0=0.0, z0=5.0, armed=True):
    """Feed a vertical motion: segments of (duration [s], vz at the start, vz at the end [m/s]),
    vz linear within each, z [m] integrated from z0; every DT. (time, z, detection) of each update."""
    out, t, z = [], t0, z0
    for duration, v0, v1 in segments:
        n = max(1, round(duration / DT))
        for k in range(n):
            vz = v0 + (v1 - v0) * (k + 1) / n
            z += vz * DT
            t += DT
            out.append((t, z, det.update(t, vertical(z, vz), armed)))
    return out


def crashes(out):
    return [(t, d.reason) for t, _, d in out if d.new]


def test_a_fast_descent_stopped_at_once_and_no_climb_is_a_crash_announced_once():
    c = CrashDetectorConfig()
    det = CrashDetector()
    out = profile(det, [(1.0, 0.0, -3.1), (0.5, -3.1, -3.1), (0.03, -3.1, 0.0), (2.0, 0.0, 0.0)])
    t_stop = 1.5 + 0.03
    (t, why), = crashes(out)
    assert why == "impact at -3.1 m/s, no climb"
    assert t == pytest.approx(t_stop + c.no_climb_time_s, abs=1.5 * DT)
    assert not any(d.crashed for tt, _, d in out if tt < t) and all(d.crashed for tt, _, d in out if tt >= t)


def test_a_bounce_after_the_hit_and_a_position_step_are_still_no_climb():
    """A compliant ground throws the vehicle back up (vz past zero at once) and it falls back; the
    estimate's height jumps (an INS reset to GPS) while its velocity is right: still a crash."""
    det = CrashDetector()
    out = profile(det, [(0.6, 0.0, -3.4), (0.4, -3.4, -3.4), (0.02, -3.4, 1.5), (0.15, 1.5, 0.0), (0.15, 0.0, -1.5),
                        (0.02, -1.5, 0.0)])
    t, z, _ = out[-1]
    s = vertical(z + 0.7, 0.0)  # the height steps up 0.7 m, vz stays 0
    more = [(t + k * DT, z + 0.7, det.update(t + k * DT, s, True)) for k in range(1, 300)]
    assert [why for _, why in crashes(out + more)] == ["impact at -3.4 m/s, no climb"]


@pytest.mark.parametrize("landing_m_s", [0.5, 1.0, 1.9])
def test_a_landing_below_the_impact_speed_is_no_crash_however_abrupt(landing_m_s):
    det = CrashDetector()
    out = profile(det, [(1.0, 0.0, -landing_m_s), (3.0, -landing_m_s, -landing_m_s), (0.01, -landing_m_s, 0.0),
                        (3.0, 0.0, 0.0)])
    assert not crashes(out)


def test_a_hard_stop_in_the_air_that_then_climbs_is_no_crash():
    det = CrashDetector()
    out = profile(det, [(1.0, 0.0, -3.0), (0.5, -3.0, -3.0), (0.05, -3.0, 0.0), (0.2, 0.0, 1.0), (1.5, 1.0, 1.0)])
    assert not crashes(out)


def test_braking_from_a_fast_descent_within_the_vehicles_thrust_is_no_crash():
    """From -3 m/s to a hover at 0.9 g of spare thrust takes 0.34 s: no impact, however long it hovers."""
    det = CrashDetector()
    out = profile(det, [(1.0, 0.0, -3.0), (0.5, -3.0, -3.0), (3.0 / (0.9 * 9.81), -3.0, 0.0), (3.0, 0.0, 0.0)])
    assert not crashes(out)


def test_an_impact_checks_nothing_disarmed_and_a_disarm_in_the_window_drops_it():
    det = CrashDetector()
    assert not crashes(profile(det, [(1.0, 0.0, -4.0), (0.03, -4.0, 0.0), (2.0, 0.0, 0.0)], armed=False))
    out = profile(det, [(1.0, 0.0, -4.0), (0.03, -4.0, 0.0), (0.5, 0.0, 0.0)], t0=10.0)
    out += profile(det, [(0.1, 0.0, 0.0)], t0=out[-1][0], armed=False)
    out += profile(det, [(2.0, 0.0, 0.0)], t0=out[-1][0])  # armed again: a new flight, no pending impact
    assert not crashes(out)


def test_an_impact_latches_until_the_next_arming_and_nan_detects_nothing():
    det = CrashDetector()
    out = profile(det, [(1.0, 0.0, -3.0), (0.03, -3.0, 0.0), (1.5, 0.0, 0.0)])
    assert len(crashes(out)) == 1 and out[-1][2].crashed
    t = out[-1][0]
    assert det.update(t + DT, vertical(0.0, 0.0), False).crashed  # disarmed: still latched
    nan = [det.update(t + k * DT, vertical(np.nan, np.nan), True) for k in range(2, 600)]
    assert not any(d.crashed for d in nan)


def test_impact_config_refuses_a_stop_speed_at_or_above_the_impact_speed():
    with pytest.raises(ValueError, match="stop_speed_m_s"):
        CrashDetectorConfig(impact_speed_m_s=1.0, stop_speed_m_s=1.0)
    with pytest.raises(ValueError, match="CrashDetectorConfig.climb_m"):
        CrashDetectorConfig(climb_m=-0.1)
