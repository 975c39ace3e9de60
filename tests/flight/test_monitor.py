import math

import pytest

from rossgc_mav.flight.monitor import Mode, Monitor, SEVERITY_WARNING


def _run(mon, seq, dt=0.004):
    return [mon.update(i * dt, V, h) for i, (V, h) in enumerate(seq)]


def test_engages_below_fraction_and_falls_back_outside_with_hysteresis():
    mon = Monitor(level=2.0, nn_available=True, reengage_fraction=0.8)
    Vs = [1.7, 1.5, 1.0, 1.9, 2.0, 2.1, 1.9, 1.65, 1.6, 1.2]
    d = _run(mon, [(V, True) for V in Vs])
    use = [x.use_nn for x in d]
    # 1.7 > 1.6 -> not yet; 1.5 engages; stays on up to and at c; 2.1 drops; back on only at 1.6
    assert use == [False, True, True, True, True, False, False, False, True, True]
    events = [x for x in d if x.event]
    assert [e.t_s for e in events] == pytest.approx([0.004, 0.020, 0.032])
    assert "outside" in events[1].event and events[1].severity == SEVERITY_WARNING
    assert mon.fallbacks == 1 and mon.engagements == 2
    assert d[5].V_over_c == pytest.approx(1.05) and d[5].mode == Mode.FALLBACK


def test_unhealthy_estimate_forces_pd_and_blocks_reengagement():
    mon = Monitor(level=1.0, nn_available=True)
    d = _run(mon, [(0.1, True), (0.1, False), (0.1, False), (0.1, True)])
    assert [x.use_nn for x in d] == [True, False, False, True]
    assert "unhealthy" in d[1].event


def test_nonfinite_V_is_outside():
    mon = Monitor(level=1.0, nn_available=True)
    d = _run(mon, [(0.0, True), (math.nan, True), (math.inf, True), (0.5, True)])
    assert [x.use_nn for x in d] == [True, False, False, True]
    assert "not finite" in d[1].event


def test_without_policy_never_engages():
    mon = Monitor(level=1.0, nn_available=False)
    d = _run(mon, [(0.0, True)] * 3)
    assert all(x.mode == Mode.PD_ONLY and not x.use_nn and x.event is None for x in d)


@pytest.mark.parametrize("level,frac", [(0.0, 0.8), (-1.0, 0.8), (math.nan, 0.8), (1.0, 0.0), (1.0, 1.5)])
def test_bad_parameters_rejected(level, frac):
    with pytest.raises(ValueError):
        Monitor(level=level, nn_available=True, reengage_fraction=frac)
