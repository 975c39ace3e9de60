"""The commander's missions with a fake clock and perfect tracking (test_commander.Flight: the state
becomes the reference): the items in order, their progress (reached, current, state), the leg
profile (cruise at the mission speed, fly-through corners inside the legs, stops), DO_JUMP, the
return and the landing that end a mission, pauses and resumes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rossgc_mav.flight.commander import (
    Arm, CommanderConfig, Hold, MissionDelay, MissionJump, MissionLand, MissionLoiter, MissionReturn,
    MissionSetHome, MissionSpeed, MissionTakeoff, MissionUploaded, MissionWaypoint, Pause, Resume, SetMode,
    flatten_mission,
)

from test_commander import DT, Flight

NAN = math.nan


def mission(*items) -> MissionUploaded:
    return MissionUploaded((), (), items=tuple(items))


def flown(f: Flight, seconds: float, until=None):
    """Fly up to ``seconds`` (stop early once ``until(out)``); the outputs."""
    outs = []
    for _ in range(int(round(seconds / DT))):
        outs += f.fly(DT)
        if until is not None and until(outs[-1]):
            break
    return outs


def reached(outs) -> list[int]:
    return [seq for o in outs for seq in o.mission_reached_now]


def path(outs) -> np.ndarray:
    return np.array([o.reference[0:3] for o in outs])


def speeds(outs) -> np.ndarray:
    return np.linalg.norm(np.array([o.reference[6:9] for o in outs]), axis=1)


def dist_to_polyline(p, poly) -> float:
    best = math.inf
    for a, b in zip(poly[:-1], poly[1:]):
        ab = b - a
        t = float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + t * ab))))
    return best


def airborne_at(f: Flight, alt=3.0):
    f.airborne(alt, 8.0)
    assert f.out.mode == "HOLD" and f.s[2] == pytest.approx(alt)


def test_a_mavsdk_mission_with_return_flies_every_item_then_returns_lands_and_disarms():
    # what MAVSDK uploads for 3 waypoints at 2 m/s with set_return_to_launch_after_mission(True)
    f = Flight()
    f.step(mission(MissionWaypoint(0, (0.0, 0.0, 3.0), hold_s=0.5, above_home=True), MissionSpeed(1, 2.0),
                   MissionWaypoint(2, (10.0, 0.0, 3.0), above_home=True), MissionSpeed(3, 2.0),
                   MissionWaypoint(4, (10.0, 8.0, 3.0), hold_s=0.5, above_home=True), MissionSpeed(5, 2.0),
                   MissionReturn(6)))
    assert f.out.mission_state == "NOT_STARTED" and f.out.mission_current == 0 and f.out.mission_count == 7
    f.step(Arm())
    assert f.verdict(SetMode("MISSION")).accepted and f.out.mode == "MISSION" and f.out.mission_state == "ACTIVE"
    outs = flown(f, 120.0, until=lambda o: not o.armed)
    assert reached(outs) == [0, 1, 2, 3, 4, 5, 6]  # every item, the DO_* and the return included
    modes = [o.mode for o in outs]
    at_return = next(k for k, o in enumerate(outs) if 6 in o.mission_reached_now)
    assert outs[at_return].mission_state == "COMPLETE" and outs[at_return].mode == "RTL"
    assert set(modes[:at_return]) == {"MISSION"} and modes.index("LAND") > at_return
    assert not f.out.armed and "landed, disarmed" in f.events and f.out.mission_state == "COMPLETE"
    np.testing.assert_allclose(f.s[0:3], [0.0, 0.0, 0.0], atol=1e-6)  # home
    # climbed where it stood before the first leg (armed on the ground)
    climb = path(outs[:at_return])
    first_move = next(k for k, p in enumerate(climb) if np.hypot(p[0], p[1]) > 1e-6)
    assert climb[first_move - 1][2] == pytest.approx(3.0, abs=0.31)


def test_the_speed_after_a_change_speed_is_the_new_one_cruised_on_a_long_leg():
    f = Flight()
    airborne_at(f)
    f.step(mission(MissionWaypoint(0, (20.0, 0.0, 3.0)), MissionSpeed(1, 2.0),
                   MissionWaypoint(2, (40.0, 0.0, 3.0), hold_s=0.0)))
    f.step(SetMode("MISSION"))
    outs = flown(f, 60.0, until=lambda o: o.mode == "HOLD")
    x, v = path(outs)[:, 0], speeds(outs)
    assert v[(x > 5) & (x < 15)] == pytest.approx(1.0, abs=1e-9)  # MPC_XY_CRUISE before the change
    assert v[(x > 25) & (x < 35)] == pytest.approx(2.0, abs=1e-9)  # cruising at the new speed
    assert v.max() == pytest.approx(2.0, abs=1e-9)  # no overshoot of the speed in the reference
    assert reached(outs) == [0, 1, 2] and "mission finished" in f.events


def test_fly_through_corners_stay_inside_the_legs_and_within_the_acceptance_radius():
    for radius in (0.5, 1.0, 3.0):
        f = Flight()
        airborne_at(f)
        wps = [(12.0, 0.0, 3.0), (12.0, 12.0, 3.0), (2.0, 4.0, 3.0), (2.0, 10.0, 3.0)]  # 90, 141 and 129 deg
        f.step(mission(MissionSpeed(0, 2.0), *(MissionWaypoint(k + 1, w, acceptance_m=radius)
                                               for k, w in enumerate(wps))))
        outs = [f.step(SetMode("MISSION"))] + flown(f, 90.0, until=lambda o: o.mode == "HOLD")
        P, v = path(outs), speeds(outs)
        poly = [np.array([0.0, 0.0, 3.0])] + [np.array(w) for w in wps]
        assert max(dist_to_polyline(p, poly) for p in P[::5]) <= 0.5 * radius  # turns inside, near the legs
        for w in wps[:-1]:
            passed = np.min(np.linalg.norm(P - w, axis=1))
            assert passed < radius, (radius, w, passed)
            assert v[np.argmin(np.linalg.norm(P - w, axis=1))] > 0.1  # flown through, not stopped at
        acc = np.linalg.norm(np.diff(np.array([o.reference[6:9] for o in outs]), axis=0), axis=1) / DT
        assert acc.max() <= CommanderConfig().acc_hor_m_s2 * 1.05
        assert np.max(np.linalg.norm(np.diff(P, axis=0), axis=1)) / DT <= 2.0 + 1e-6  # continuous, <= 2 m/s
        assert reached(outs) == [0, 1, 2, 3, 4]


def test_a_hold_waypoint_is_a_stop_held_for_its_time_and_reached_after_it():
    f = Flight()
    airborne_at(f)
    f.step(mission(MissionWaypoint(0, (4.0, 0.0, 3.0), hold_s=2.0), MissionWaypoint(1, (4.0, 4.0, 3.0), hold_s=0.0)))
    f.step(SetMode("MISSION"))
    outs = flown(f, 40.0, until=lambda o: o.mode == "HOLD")
    at = [k for k, o in enumerate(outs) if np.linalg.norm(o.reference[0:3] - [4.0, 0.0, 3.0]) < 1e-9]
    assert len(at) * DT == pytest.approx(2.0, abs=0.1)  # at rest there for the hold time
    k0 = next(k for k, o in enumerate(outs) if 0 in o.mission_reached_now)
    assert k0 == pytest.approx(at[-1], abs=2) and outs[k0 - 1].mission_current == 0
    assert reached(outs) == [0, 1]


def test_do_jump_repeats_the_loop_and_then_goes_on():
    items = (MissionWaypoint(0, (3.0, 0.0, 3.0)), MissionWaypoint(1, (3.0, 3.0, 3.0)), MissionJump(2, 0, 2),
             MissionWaypoint(3, (0.0, 0.0, 3.0), hold_s=0.0))
    assert [it.seq for it in flatten_mission(items)] == [0, 1, 2, 0, 1, 2, 0, 1, 2, 3]
    f = Flight()
    airborne_at(f)
    f.step(mission(*items))
    f.step(SetMode("MISSION"))
    outs = flown(f, 120.0, until=lambda o: o.mode == "HOLD")
    assert reached(outs) == [0, 1, 2, 0, 1, 2, 0, 1, 2, 3] and "mission finished" in f.events
    steps = [(o.mission_reached_now, o.mission_current) for o in outs if o.mission_reached_now]
    assert steps[:3] == [((0,), 1), ((1, 2), 0), ((0,), 1)]  # the jump is passed with item 1: back to 0
    with pytest.raises(ValueError, match="mission item 1: DO_JUMP loops"):
        flatten_mission((MissionWaypoint(0, (1.0, 0.0, 1.0)), MissionJump(1, 0, 20000)))
    assert not f.verdict(mission(MissionWaypoint(0, (1.0, 0.0, 1.0)), MissionJump(1, 7, 1))).accepted


def test_loiter_time_holds_then_goes_on_and_loiter_unlimited_never_finishes():
    f = Flight()
    airborne_at(f)
    f.step(mission(MissionLoiter(0, (2.0, 0.0, 3.0), time_s=3.0), MissionLoiter(1, (2.0, 2.0, 3.0))))
    f.step(SetMode("MISSION"))
    outs = flown(f, 60.0)
    t0 = next(k for k, o in enumerate(outs) if 0 in o.mission_reached_now) * DT
    arrived = next(k for k, o in enumerate(outs) if np.linalg.norm(o.reference[0:3] - [2.0, 0.0, 3.0]) < 1e-9) * DT
    assert t0 - arrived == pytest.approx(3.0, abs=2 * DT)
    assert reached(outs) == [0] and f.out.mode == "MISSION" and f.out.mission_state == "ACTIVE"
    assert f.out.mission_current == 1
    np.testing.assert_allclose(f.s[0:3], [2.0, 2.0, 3.0], atol=1e-6)


def test_a_delay_stops_and_waits_where_the_mission_is():
    f = Flight()
    airborne_at(f)
    f.step(mission(MissionWaypoint(0, (3.0, 0.0, 3.0)), MissionDelay(1, 4.0), MissionWaypoint(2, (3.0, 3.0, 3.0))))
    f.step(SetMode("MISSION"))
    outs = flown(f, 60.0, until=lambda o: o.mode == "HOLD")
    k0, k1 = (next(k for k, o in enumerate(outs) if s in o.mission_reached_now) for s in (0, 1))
    assert (k1 - k0) * DT == pytest.approx(4.0, abs=2 * DT)
    assert all(np.linalg.norm(o.reference[0:3] - [3.0, 0.0, 3.0]) < 1e-9 for o in outs[k0:k1])  # a stop there
    assert reached(outs) == [0, 1, 2]


def test_set_home_moves_home_for_relative_altitudes_and_for_the_return():
    f = Flight()
    airborne_at(f)
    f.step(mission(MissionWaypoint(0, (4.0, 0.0, 2.0), hold_s=0.0, above_home=True), MissionSetHome(1, None),
                   MissionWaypoint(2, (4.0, 4.0, 1.0), hold_s=0.0, above_home=True),
                   MissionSetHome(3, (1.0, 1.0, 0.0)), MissionReturn(4)))
    f.step(SetMode("MISSION"))
    outs = flown(f, 80.0, until=lambda o: not o.armed)
    assert reached(outs) == [0, 1, 2, 3, 4]
    k2 = next(k for k, o in enumerate(outs) if 2 in o.mission_reached_now) - 1  # (item 3 is done with it)
    np.testing.assert_allclose(outs[k2].home_m, [4.0, 0.0, 2.0], atol=1e-6)  # DO_SET_HOME "here"
    np.testing.assert_allclose(outs[k2].reference[0:3], [4.0, 4.0, 3.0], atol=1e-6)  # 1 m above the new home
    np.testing.assert_allclose(f.out.home_m, [1.0, 1.0, 0.0])
    np.testing.assert_allclose(f.s[0:3], [1.0, 1.0, 0.0], atol=1e-6)  # returned and landed there


def test_a_landing_item_lands_there_is_reached_at_touchdown_and_disarms():
    f = Flight()
    airborne_at(f)
    f.step(mission(MissionWaypoint(0, (3.0, 0.0, 3.0)), MissionLand(1, (3.0, 3.0, NAN))))
    f.step(SetMode("MISSION"))
    outs = flown(f, 60.0, until=lambda o: not o.armed)
    k1 = next(k for k, o in enumerate(outs) if 1 in o.mission_reached_now)
    assert outs[k1].mode == "LAND" and outs[k1].landed_state == "ON_GROUND" and outs[k1].mission_state == "COMPLETE"
    assert all(o.mission_state == "ACTIVE" for o in outs[:k1])  # the landing is the mission's
    assert not f.out.armed and f.s[2] == 0.0
    np.testing.assert_allclose(f.s[0:2], [3.0, 3.0], atol=1e-6)


def test_a_takeoff_item_climbs_vertically_then_flies_to_its_position():
    f = Flight()
    f.step(mission(MissionTakeoff(0, (2.0, 0.0, 2.5), above_home=True), MissionWaypoint(1, (2.0, 2.0, 2.5), hold_s=0.0)))
    f.step(Arm())
    f.step(SetMode("MISSION"))
    outs = flown(f, 60.0, until=lambda o: o.mode == "HOLD")
    P = path(outs)
    climbing = P[P[:, 2] < 2.5 - 0.31]
    assert np.allclose(climbing[:, 0:2], 0.0)  # straight up first
    assert reached(outs) == [0, 1]
    np.testing.assert_allclose(f.s[0:3], [2.0, 2.0, 2.5], atol=1e-6)


def test_waypoint_yaw_is_turned_to_at_most_45_deg_per_s():
    f = Flight()
    airborne_at(f)
    want = math.radians(-120.0)
    f.step(mission(MissionWaypoint(0, (1.0, 0.0, 3.0), hold_s=0.0, yaw_rad=want)))
    f.step(SetMode("MISSION"))
    outs = flown(f, 20.0, until=lambda o: o.mode == "HOLD")
    psi = np.unwrap([o.reference[5] for o in outs])
    assert psi[-1] == pytest.approx(want, abs=1e-6) and f.out.reference[5] == pytest.approx(want, abs=1e-6)
    assert np.max(np.abs(np.diff(psi))) / DT <= math.radians(45.0) + 1e-6


def test_a_paused_mission_resumes_its_current_item_and_a_held_one_goes_on_in_mission():
    f = Flight()
    airborne_at(f)
    wps = [(6.0, 0.0, 3.0), (6.0, 6.0, 3.0), (0.0, 6.0, 3.0)]
    f.step(mission(*(MissionWaypoint(k, w, hold_s=0.0) for k, w in enumerate(wps))))
    f.step(SetMode("MISSION"))
    outs = flown(f, 60.0, until=lambda o: 0 in o.mission_reached_now)
    outs += flown(f, 2.0)
    f.step(failsafe=[Pause()])
    assert f.out.mode == "HOLD" and f.out.mission_state == "PAUSED" and f.out.mission_current == 1
    f.fly(1.0)
    f.s[0:3] = [6.3, 2.0, 2.8]  # drifted during the stall
    f.step(failsafe=[Resume()])
    assert f.out.mode == "MISSION" and f.out.reference[0:3] == pytest.approx([6.3, 2.0, 2.8], abs=1e-6)
    outs += flown(f, 60.0, until=lambda o: 1 in o.mission_reached_now)
    f.step(Hold())  # the user takes over
    assert f.out.mode == "HOLD" and f.out.mission_state == "PAUSED"
    f.fly(1.0)
    f.step(SetMode("MISSION"))  # PX4 goes on with the current item
    outs += flown(f, 60.0, until=lambda o: o.mode == "HOLD")
    assert reached(outs) == [0, 1, 2] and f.out.mission_state == "COMPLETE"
    np.testing.assert_allclose(f.s[0:3], wps[-1], atol=1e-6)
    f.step(SetMode("MISSION"))  # a finished mission starts again from its first item
    assert f.out.mission_state == "ACTIVE" and f.out.mission_current == 0


def test_speed_change_to_default_and_no_change():
    f = Flight(CommanderConfig(cruise_speed_m_s=1.5))
    airborne_at(f)
    f.step(mission(MissionSpeed(0, 3.0), MissionWaypoint(1, (20.0, 0.0, 3.0)), MissionSpeed(2, NAN),
                   MissionWaypoint(3, (40.0, 0.0, 3.0)), MissionSpeed(4, None),
                   MissionWaypoint(5, (60.0, 0.0, 3.0), hold_s=0.0)))
    outs = [f.step(SetMode("MISSION"))] + flown(f, 90.0, until=lambda o: o.mode == "HOLD")
    x, v = path(outs)[:, 0], speeds(outs)
    assert reached(outs) == [0, 1, 2, 3, 4, 5]
    assert v[(x > 8) & (x < 12)] == pytest.approx(3.0) and v[(x > 28) & (x < 32)] == pytest.approx(3.0)
    assert v[(x > 48) & (x < 52)] == pytest.approx(1.5)  # back to MPC_XY_CRUISE
