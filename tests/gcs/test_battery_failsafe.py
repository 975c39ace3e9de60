"""The low-battery failsafe's decisions (rossgc_mav/gcs/battery_failsafe.py) on a fake clock: PX4's
COM_LOW_BAT_ACT table, one decision per level reached, no order while disarmed or already flying it
(or landing), RTL from the ground turned into LAND, a refused RTL falling back to LAND, the arming
refusal; and on the simulated pack itself, the levels at PX4's thresholds."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import Land, ReturnToLaunch
from rossgc_mav.gcs.battery import BatteryParams, SimulatedBattery
from rossgc_mav.gcs.battery_failsafe import BatteryFailsafe, BatteryInputs, arm_refusal

HOVER_N = 1.5 * 9.807 / 4  # the iris's rotor thrust in hover [N]


def _fly(levels, action, armed=True, mode="HOLD", landed=False, dt_s=0.004):
    """Feed one failsafe ``levels`` at a fixed step on a fake clock; the (time, decision) of each decision."""
    fs, out = BatteryFailsafe(), []
    for k, level in enumerate(levels):
        d = fs.update(k * dt_s, BatteryInputs(level, action, armed, mode, landed))
        if d is not None:
            out.append(d)
    return out


def _commands(decisions):
    return [None if d.command is None else type(d.command) for d in decisions]


LEVELS = ["OK"] * 3 + ["LOW"] * 5 + ["CRITICAL"] * 5 + ["EMERGENCY"] * 5


@pytest.mark.parametrize("action,want", [(0, [None, None, None]), (1, [None, ReturnToLaunch, ReturnToLaunch]),
                                         (2, [None, Land, Land]), (3, [None, ReturnToLaunch, Land])])
def test_px4s_com_low_bat_act_table_once_per_level_at_the_step_it_is_reached(action, want):
    ds = _fly(LEVELS, action)
    assert [d.level for d in ds] == ["LOW", "CRITICAL", "EMERGENCY"]
    assert [d.time_s for d in ds] == pytest.approx([3 * 0.004, 8 * 0.004, 13 * 0.004])
    assert _commands(ds) == want
    assert ds[0].text == "Low battery level! Return advised" and ds[0].severity == mav.MAV_SEVERITY_WARNING
    assert [d.severity for d in ds[1:]] == [mav.MAV_SEVERITY_CRITICAL, mav.MAV_SEVERITY_EMERGENCY]
    assert all(len(d.text.encode()) <= 50 for d in ds)  # one STATUSTEXT each


def test_the_texts_say_what_is_done():
    ds = _fly(LEVELS, 3)
    assert [d.text for d in ds[1:]] == ["Critical battery level! Returning", "Emergency battery level! Landing"]
    assert [d.text for d in _fly(LEVELS, 0)[1:]] == ["Critical battery level! Landing advised",
                                                      "Emergency battery level! Land now"]


def test_a_level_is_not_decided_again_and_a_skipped_one_is_not_decided_later():
    ds = _fly(["OK", "CRITICAL", "LOW", "CRITICAL", "EMERGENCY", "LOW", "EMERGENCY"], 3)
    assert [(d.level, type(d.command)) for d in ds] == [("CRITICAL", ReturnToLaunch), ("EMERGENCY", Land)]
    assert _fly(["OK", "EMERGENCY"], 3)[0].level == "EMERGENCY"  # two levels in one step: the worse


def test_disarmed_it_warns_only_and_armed_on_the_ground_an_rtl_is_a_landing():
    ds = _fly(LEVELS, 3, armed=False)
    assert _commands(ds) == [None, None, None]
    assert ds[1].text == "Critical battery level! Landing advised"  # nothing is done: the warning's text
    ds = _fly(LEVELS, 3, landed=True)
    assert _commands(ds) == [None, Land, Land] and ds[1].text == "Critical battery level! Landing"


@pytest.mark.parametrize("mode,action,want", [
    ("RTL", 3, [None, None, Land]),  # returning already; the emergency still lands
    ("LAND", 3, [None, None, None]),  # landing is the most severe: no RTL, no second LAND
    ("LAND", 1, [None, None, None]),
    ("RTL", 2, [None, Land, Land]),  # LAND is more severe than the RTL flown
    ("MISSION", 3, [None, ReturnToLaunch, Land]),
])
def test_no_order_for_what_is_flown_already_or_less_severe_than_it(mode, action, want):
    ds = _fly(LEVELS, action, mode=mode)
    assert _commands(ds) == want
    if mode == "LAND":  # the texts say what is flown
        assert [d.text for d in ds[1:]] == ["Critical battery level! Landing", "Emergency battery level! Landing"]


def test_an_unknown_action_value_warns_only():
    assert _commands(_fly(LEVELS, 7)) == [None, None, None]


def test_a_refused_rtl_falls_back_to_land_and_a_refused_land_to_nothing():
    fs = BatteryFailsafe()
    fs.update(0.0, BatteryInputs("OK", 3, True, "HOLD", False))
    rtl = fs.update(1.0, BatteryInputs("CRITICAL", 3, True, "HOLD", False))
    land = fs.refused(1.004, rtl)
    assert isinstance(land.command, Land) and land.time_s == 1.004 and land.level == "CRITICAL"
    assert "landing" in land.text and len(land.text.encode()) <= 50
    assert fs.refused(1.008, land) is None


def test_arming_is_refused_at_critical_and_worse_with_the_reason():
    assert [arm_refusal(level) for level in ("OK", "LOW")] == ["", ""]
    assert arm_refusal("CRITICAL") == "arming denied: battery critical"
    assert arm_refusal("EMERGENCY") == "arming denied: battery emergency"


def test_on_the_simulated_pack_in_hover_the_levels_come_at_px4s_thresholds():
    p = BatteryParams(capacity_mah=50.0)
    pack, fs, dt = SimulatedBattery(p), BatteryFailsafe(), 0.004
    decided, t = {}, 0.0
    while len(decided) < 3 and t < 60.0:
        s = pack.update(t, [HOVER_N] * 4)
        d = fs.update(t, BatteryInputs(s.warning, 3, True, "HOLD", False))
        if d is not None:
            decided[d.level] = s.soc
        t += dt
    assert set(decided) == {"LOW", "CRITICAL", "EMERGENCY"}
    # each level at the first step below its threshold (one 4 ms hover step drains ~1e-4 of 50 mAh)
    for level, thr in (("LOW", p.low_thr), ("CRITICAL", p.crit_thr), ("EMERGENCY", p.emergen_thr)):
        assert thr - 2e-4 < decided[level] < thr
