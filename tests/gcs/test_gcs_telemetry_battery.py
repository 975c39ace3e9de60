"""The simulated battery (rossgc_mav.gcs.battery): its closed-form terminal voltage against the
model's own equations, coulomb counting against a hand count, PX4's defaults, and bad parameters."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rossgc_mav.gcs.battery import BatteryParams, SimulatedBattery

HOVER_N = 1.5 * 9.807 / 4  # the iris's rotor thrust in hover [N]


def test_defaults_are_px4s_bat_parameters_for_a_4s_pack():
    p = BatteryParams()
    assert (p.n_cells, p.v_charged_v, p.v_empty_v) == (4, 4.05, 3.6)
    assert (p.low_thr, p.crit_thr, p.emergen_thr) == (0.15, 0.07, 0.05)
    full = SimulatedBattery(p).update(0.0)  # motors off: only the avionics
    assert 14.8 <= full.voltage_v <= 16.8 and full.remaining_pct == 100 and full.warning == "OK"
    assert math.isclose(full.current_a, p.avionics_current_a, rel_tol=1e-9)


@pytest.mark.parametrize("thrust", [0.0, HOVER_N, 5.0, 7.0])
def test_terminal_voltage_solves_the_circuit(thrust):
    """V = E - nRI with I = I_avionics + P / V, P = k sum T^1.5: the closed form against the equations."""
    p = BatteryParams()
    s = SimulatedBattery(p).update(0.0, [thrust] * 4)
    e = p.n_cells * p.v_charged_v  # full pack, open circuit
    power = p.power_coeff_w_per_n15 * 4 * thrust ** 1.5
    assert math.isclose(s.voltage_v, e - p.n_cells * p.r_internal_ohm * s.current_a, rel_tol=1e-12)
    assert math.isclose(s.current_a, p.avionics_current_a + power / s.voltage_v, rel_tol=1e-12)


def test_hover_and_full_thrust_draw_what_the_docstring_says():
    p = BatteryParams()
    hover = SimulatedBattery(p).update(0.0, [HOVER_N] * 4)
    assert 170.0 < p.power_coeff_w_per_n15 * 4 * HOVER_N ** 1.5 < 185.0  # 178 W
    assert 11.0 < hover.current_a < 12.5 and 15.5 < hover.voltage_v < 16.0
    full = SimulatedBattery(p).update(0.0, [7.0] * 4)
    sag_per_cell = (p.n_cells * p.v_charged_v - full.voltage_v) / p.n_cells
    assert 29.0 < full.current_a < 33.0 and 0.28 < sag_per_cell < 0.34  # BAT1_V_LOAD_DROP's 0.3 V


def test_coulomb_count_and_voltage_fall_with_the_charge_drawn():
    p = BatteryParams(capacity_mah=1000.0)
    b = SimulatedBattery(p)
    dt, steps = 0.004, 250 * 120  # 2 min at 250 Hz
    first = b.update(0.0, [HOVER_N] * 4)
    charge_as, s = 0.0, first
    for i in range(1, steps + 1):
        charge_as += s.current_a * dt  # the current of a step holds until the next
        s = b.update(i * dt, [HOVER_N] * 4)
    assert math.isclose(s.consumed_mah, charge_as / 3.6, rel_tol=1e-9)
    assert math.isclose(s.soc, 1.0 - charge_as / 3.6 / 1000.0, rel_tol=1e-9)
    assert s.voltage_v < first.voltage_v and s.remaining_pct == round(100 * s.soc)
    assert 0.5 < s.soc < 0.7  # ~11.8 A for 2 min out of 1 Ah


def test_a_drained_pack_reads_low_then_critical_then_emergency_and_stays_at_empty_voltage():
    p = BatteryParams(capacity_mah=10.0)
    b = SimulatedBattery(p)
    seen, t = [], 0.0
    while True:
        s = b.update(t, [7.0] * 4)
        if not seen or seen[-1] != s.warning:
            seen.append(s.warning)
        if s.soc == 0.0:
            break
        t += 0.01
    assert seen == ["OK", "LOW", "CRITICAL", "EMERGENCY"]
    assert s.remaining_pct == 0 and s.voltage_v < p.n_cells * p.v_empty_v


def test_motors_off_bad_thrusts_and_clock_gaps():
    p = BatteryParams()
    b = SimulatedBattery(p)
    b.update(0.0, [np.nan, -3.0, 0.0, 0.0])  # not finite or negative: no power
    s = b.update(1000.0, None)  # a 1000 s gap counts as max_step_s at the avionics current
    assert math.isclose(s.consumed_mah, p.avionics_current_a * p.max_step_s / 3.6, rel_tol=1e-9)
    assert b.update(500.0, None).time_s == 1000.0  # the clock going back drains nothing


@pytest.mark.parametrize("field,value", [("n_cells", 0), ("v_empty_v", 4.1), ("capacity_mah", -1.0),
                                         ("r_internal_ohm", -1.0), ("low_thr", 0.01), ("efficiency", 1.5),
                                         ("initial_soc", math.nan)])
def test_bad_parameters_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=field):
        BatteryParams(**{field: value})
