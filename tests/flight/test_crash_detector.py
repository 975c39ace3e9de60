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
