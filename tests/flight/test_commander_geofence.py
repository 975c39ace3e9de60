"""The commander's geofence with a fake clock and perfect tracking (test_commander.Flight): GF_ACTION at a
breach's onset, once, re-armed after a second back inside; gotos, mission starts and arming refused
outside; GF_MAX_HOR_DIST and GF_MAX_VER_DIST as breaches; a landing or return is not replaced."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest

from rossgc_mav.flight.commander import (
    Arm, CommanderConfig, FenceCleared, FenceUploaded, Goto, MissionUploaded, MissionWaypoint, ReturnToLaunch,
    SetMode, SetParam, Setpoint, Takeoff,
)
from rossgc_mav.flight.geofence import CircleFence, Geofence, PolygonFence

from test_commander import DT, Flight

NAN = math.nan
SQUARE = FenceUploaded(Geofence((PolygonFence([[-10, -10], [10, -10], [10, 10], [-10, 10]]),)))  # about home
NORTH = Setpoint((NAN, NAN, 2.0), vel_m_s=(2.0, 0.0, NAN))  # 2 m/s north at 2 m


def breaches(f: Flight) -> list[str]:
    return [e for e in f.events if e.startswith("geofence breached")]


def stream(f: Flight, sp: Setpoint, seconds: float, until=None):
    """Offboard: send ``sp`` every step with perfect tracking for ``seconds`` (or until ``until(out)``)."""
    for _ in range(int(round(seconds / DT))):
        out = f.step(sp)
        if out.armed:
            f.s = out.reference.copy()
        if until is not None and until(out):
            return out
    return f.out


def out_north(config=None, fence=SQUARE) -> Flight:
    """Airborne at 2 m with the fence, then offboard north at 2 m/s until the commander leaves OFFBOARD."""
    f = Flight(config)
    f.step(fence)
    f.airborne(2.0, 6.0)
    f.step(NORTH, SetMode("OFFBOARD"))
    stream(f, NORTH, 12.0, until=lambda o: o.mode != "OFFBOARD" or not o.armed)
    return f


def test_default_hold_once_at_the_boundary_and_rearmed_after_a_second_inside():
    f = out_north()
    assert CommanderConfig().fence_action == 2  # PX4's default: hold
    assert f.out.mode == "HOLD" and f.out.fence_breach.endswith("m outside inclusion polygon 0")
    assert breaches(f) == [f"geofence breached: {f.out.fence_breach}; holding"]
    x_hold = f.out.reference[0]
    assert 10.0 < x_hold < 10.0 + 2.0 * DT + 1e-9  # held where the estimate first crossed
    stream(f, NORTH, 3.0)  # setpoints go on: accepted, not flown (HOLD), and no second action
    assert f.out.mode == "HOLD" and f.out.reference[0] == pytest.approx(x_hold) and len(breaches(f)) == 1
    # back inside (a goto inside is accepted), a second there re-arms it: out again, held again
    assert f.verdict(Goto((5.0, 0.0, 2.0))).accepted
    f.fly(15.0)
    assert f.out.fence_breach == "" and f.s[0] == pytest.approx(5.0)
    f.step(NORTH, SetMode("OFFBOARD"))
    stream(f, NORTH, 6.0, until=lambda o: o.mode != "OFFBOARD")
    assert f.out.mode == "HOLD" and len(breaches(f)) == 2


def test_a_crossing_shorter_than_the_rearm_time_does_not_act_again():
    f = out_north()
    f.step(state=np.r_[9.0, 0, 2, np.zeros(9)])  # inside for one step
    f.step(state=np.r_[10.5, 0, 2, np.zeros(9)])  # out again at once: still the same breach
    assert len(breaches(f)) == 1 and f.out.fence_breach


def test_return_terminate_land_warning_and_none_by_gf_action():
    f = out_north(CommanderConfig(fence_action=3))
    assert f.out.mode == "RTL" and breaches(f)[-1].endswith("; RTL")
    f.fly(60.0)
    assert not f.out.armed and np.hypot(*f.s[0:2]) < 1e-6 and len(breaches(f)) == 1  # home, landed, disarmed

    f = out_north(CommanderConfig(fence_action=4))
    assert not f.out.armed and breaches(f)[-1].endswith("; flight terminated")
    f = out_north(CommanderConfig(fence_action=5))
    assert f.out.mode == "LAND" and breaches(f)[-1].endswith("; landing")
    f = Flight()
    assert f.verdict(SetParam("GF_ACTION", 1)).accepted and f.c.config.fence_action == 1
    assert not f.verdict(SetParam("GF_ACTION", 1.5)).accepted and not f.verdict(SetParam("GF_ACTION", 6)).accepted
    f.step(SQUARE)
    f.airborne(2.0, 6.0)
    f.step(NORTH, SetMode("OFFBOARD"))
    out = stream(f, NORTH, 8.0)
    assert out.mode == "OFFBOARD" and out.fence_breach and len(breaches(f)) == 1  # warning: said, flown on
    assert re.fullmatch(r"geofence breached: 0\.0\d m outside inclusion polygon 0", breaches(f)[0])
    f = Flight(CommanderConfig(fence_action=0))
    f.step(SQUARE)
    f.airborne(2.0, 6.0)
    f.step(NORTH, SetMode("OFFBOARD"))
    out = stream(f, NORTH, 8.0)
    assert out.mode == "OFFBOARD" and out.fence_breach and breaches(f) == []


def test_a_return_or_landing_under_way_is_not_replaced_but_the_breach_is_said():
    f = Flight()
    f.airborne(2.0, 6.0)
    f.step(Goto((15.0, 0.0, 2.0)))
    f.fly(40.0)
    f.step(ReturnToLaunch(), SQUARE)  # outside the new fence, returning
    assert f.out.mode == "RTL" and breaches(f) == ["geofence breached: 5.00 m outside inclusion polygon 0"]
    f.fly(60.0)
    assert not f.out.armed and len(breaches(f)) == 1


def test_height_and_distance_limits_breach_in_flight():
    f = Flight()
    assert f.verdict(SetParam("GF_MAX_VER_DIST", 3.0)).accepted
    f.step(Arm())
    f.step(Takeoff(5.0))
    f.fly(8.0)
    assert f.out.mode == "HOLD" and 3.0 < f.s[2] < 3.1
    assert breaches(f) == [f"geofence breached: {f.s[2]:.1f} m above home > GF_MAX_VER_DIST 3; holding"]

    f = out_north(CommanderConfig(max_hor_dist_m=6.0), fence=FenceCleared())
    assert f.out.mode == "HOLD" and 6.0 < f.s[0] < 6.1 and "GF_MAX_HOR_DIST 6" in breaches(f)[0]


def test_gotos_mission_starts_and_arming_outside_are_refused_and_a_cleared_fence_allows_them():
    f = Flight()
    f.step(FenceUploaded(Geofence((), (CircleFence([20.0, 0.0], 5.0),))))  # home outside the only area
    v = f.verdict(Arm())
    assert not v.accepted and v.reason == "arming denied: outside geofence: 15.00 m outside inclusion circle 0"
    f.step(SetParam("GF_ACTION", 0))
    assert f.verdict(Arm()).accepted  # PX4 checks it only with a breach action
    f.step(FenceCleared())
    f.step(SetParam("GF_ACTION", 2))
    f.airborne(2.0, 6.0)
    f.step(SQUARE, SetParam("GF_MAX_VER_DIST", 8.0))
    v = f.verdict(Goto((12.0, 0.0, 2.0)))
    assert not v.accepted and v.reason == "goto denied: outside geofence: 2.00 m outside inclusion polygon 0"
    assert "GF_MAX_VER_DIST 8" in f.verdict(Goto((0.0, 0.0, 9.0))).reason
    assert f.verdict(Goto((9.0, 0.0, 2.0))).accepted
    inside, outside = MissionWaypoint(0, (5.0, 0.0, 2.0), hold_s=0.0), MissionWaypoint(1, (0.0, 11.0, 2.0), hold_s=0.0)
    f.step(MissionUploaded((), (), items=(inside, outside)))
    v = f.verdict(SetMode("MISSION"))
    assert not v.accepted and v.reason == "mission denied: item 1 outside geofence: 1.00 m outside inclusion polygon 0"
    f.step(FenceCleared())
    assert f.verdict(SetMode("MISSION")).accepted


def test_on_the_ground_nothing_breaches():
    f = Flight(CommanderConfig(fence_action=0))
    f.step(FenceUploaded(Geofence((), (CircleFence([20.0, 0.0], 5.0),))))
    f.step(Arm())
    f.step(SetParam("GF_ACTION", 2))
    f.fly(2.0)
    assert f.out.armed and f.out.fence_breach == "" and breaches(f) == []


def test_a_breach_and_its_action_are_critical_events_and_nothing_else_is():
    f = Flight()
    f.step(SQUARE)
    outs = f.airborne(2.0, 6.0)
    assert all(o.critical_events == () for o in outs) and f.events  # arming and takeoff say things, not critical
    f.step(NORTH, SetMode("OFFBOARD"))
    crit = []
    stream(f, NORTH, 12.0, until=lambda o: crit.extend(o.critical_events) or o.mode != "OFFBOARD")
    assert f.out.mode == "HOLD" and crit == breaches(f) and len(crit) == 1
