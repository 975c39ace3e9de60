"""Commander state machine with a fake clock (no sockets, no sleeps).

``Flight`` closes the loop with a perfect-tracking plant (the next state is the reference) or
lets the test dictate the state, so mode logic is tested apart from the dynamics."""
from __future__ import annotations

import numpy as np
import pytest

from rossgc_mav.flight.commander import (
    Arm, Commander, CommanderConfig, CommanderInputs, Disarm, Goto, Hold, Land, MissionCleared, MissionUploaded,
    ReturnToLaunch, SetMode, SetParam, Setpoint, Takeoff,
)

DT = 0.02


class Flight:
    def __init__(self, config=None, healthy=True, cert=True):
        self.c = Commander(config)
        self.t, self.s = 0.0, np.zeros(12)
        self.healthy, self.cert = healthy, cert
        self.events: list[str] = []
        self.out = self.step()

    def step(self, *commands, state=None):
        if state is not None:
            self.s = np.asarray(state, float)
        out = self.c.update(self.t, CommanderInputs(self.s, self.healthy, self.cert, tuple(commands)))
        self.events += out.events
        self.out = out
        self.t += DT
        return out

    def fly(self, seconds, track=True):
        """Advance with perfect tracking: the state becomes the reference (position, velocity)."""
        outs = []
        for _ in range(int(round(seconds / DT))):
            out = self.step()
            outs.append(out)
            if track and out.armed:
                self.s = out.reference.copy()
        return outs

    def verdict(self, command):
        return self.step(command).verdicts[0]

    def airborne(self, altitude_m, seconds):
        """Arm, take off to altitude_m (None: the default) and fly seconds with perfect tracking."""
        self.step(Arm())
        self.step(Takeoff(altitude_m))
        return self.fly(seconds)


def test_arming_needs_healthy_estimator_and_valid_certificate():
    f = Flight(healthy=False)
    v = f.verdict(Arm())
    assert not v.accepted and "estimator" in v.reason and not f.out.armed
    f = Flight(cert=False)
    v = f.verdict(Arm(force=True))  # forcing does not skip the certificate
    assert not v.accepted and "certificate" in v.reason and not f.out.armed
    f = Flight()
    f.s[0:3] = [1.0, 2.0, 0.0]
    v = f.verdict(Arm())
    assert v.accepted and f.out.armed and "armed" in f.events
    np.testing.assert_allclose(f.out.home_m, [1.0, 2.0, 0.0])
    assert f.out.mode == "HOLD" and f.out.landed_state == "ON_GROUND"


def test_commands_that_need_arming_are_denied_with_reason_when_disarmed():
    f = Flight()
    for c in (Takeoff(2.0), SetMode("MISSION"), ReturnToLaunch(), Goto((1.0, 0.0, 2.0))):
        v = f.verdict(c)
        assert not v.accepted and "disarmed" in v.reason
    assert f.verdict(Land()).accepted and f.verdict(Hold()).accepted  # harmless on the ground


def test_disarmed_reference_is_the_state():
    f = Flight()
    s = np.arange(12.0) * 0.1
    out = f.step(state=s)
    np.testing.assert_array_equal(out.reference, s)


def test_takeoff_climbs_smoothly_to_target_then_holds():
    f = Flight()
    f.step(Arm())
    assert f.verdict(Takeoff(2.0)).accepted
    outs = f.fly(8.0)
    z = np.array([o.reference[2] for o in outs])
    assert outs[0].mode == "TAKEOFF" and outs[0].landed_state == "TAKEOFF"
    assert np.all(np.diff(z) >= -1e-9)  # monotone climb
    assert np.max(np.abs(np.diff(z))) / DT <= CommanderConfig().cruise_speed_m_s + 1e-6  # peak speed respected
    assert z[-1] == pytest.approx(2.0, abs=1e-6)
    assert f.out.mode == "HOLD" and f.out.landed_state == "IN_AIR" and "takeoff complete" in f.events
    np.testing.assert_allclose(f.out.reference[6:9], 0.0, atol=1e-9)


def test_takeoff_waits_for_the_vehicle_to_climb():
    f = Flight()
    f.step(Arm())
    f.step(Takeoff(2.0))
    f.fly(10.0, track=False)  # vehicle stuck on the ground
    assert f.out.mode == "TAKEOFF" and "takeoff complete" not in f.events
    f.s[2] = 1.8  # within takeoff_reached_m of 2 m
    f.step()
    assert f.out.mode == "HOLD"


def test_takeoff_altitude_parameter_and_range_check():
    f = Flight()
    assert f.verdict(SetParam("MIS_TAKEOFF_ALT", 3.5)).accepted
    assert f.c.config.takeoff_alt_m == 3.5 and f.c.config.params()["MIS_TAKEOFF_ALT"] == 3.5
    v = f.verdict(SetParam("MIS_TAKEOFF_ALT", 500.0))
    assert not v.accepted and "MIS_TAKEOFF_ALT" in v.reason
    assert not f.verdict(SetParam("NO_SUCH", 1.0)).accepted
    f.airborne(None, 12.0)
    assert f.out.reference[2] == pytest.approx(3.5, abs=1e-6)


def test_land_descends_at_land_speed_and_disarms_on_ground():
    cfg = CommanderConfig()
    f = Flight()
    f.airborne(2.0, 8.0)
    assert f.verdict(Land()).accepted
    outs = f.fly(2.0)
    z = np.array([o.reference[2] for o in outs])
    assert outs[-1].mode == "LAND" and outs[-1].landed_state == "LANDING"
    np.testing.assert_allclose(np.diff(z) / DT, -cfg.land_speed_m_s, atol=1e-6)
    # the vehicle touches down: still, on the ground
    ground = np.zeros(12)
    for _ in range(int(cfg.landed_time_s / DT) - 2):
        f.step(state=ground)
    assert f.out.armed  # not yet: must be still for landed_time_s
    f.fly(0.2, track=False)
    assert not f.out.armed and "landed, disarmed" in f.events and f.out.landed_state == "ON_GROUND"


def test_land_reference_ends_below_ground_for_firm_contact():
    cfg = CommanderConfig()
    f = Flight()
    f.airborne(1.0, 6.0)
    f.step(Land())
    f.s = np.zeros(12)
    f.s[2] = 0.5  # hovering, never touching down
    f.fly(10.0, track=False)
    assert f.out.reference[2] == pytest.approx(-cfg.land_below_m)
    assert f.out.armed and f.out.mode == "LAND"


def test_auto_disarm_when_armed_on_the_ground_without_takeoff():
    f = Flight(CommanderConfig(auto_disarm_s=2.0))
    f.step(Arm())
    f.fly(1.5, track=False)
    assert f.out.armed
    f.fly(1.0, track=False)
    assert not f.out.armed and any("auto-disarm" in e for e in f.events)


def test_disarm_in_the_air_needs_force():
    f = Flight()
    f.airborne(2.0, 8.0)
    v = f.verdict(Disarm())
    assert not v.accepted and "in the air" in v.reason and f.out.armed
    assert f.verdict(Disarm(force=True)).accepted and not f.out.armed


def test_offboard_needs_a_recent_setpoint_tracks_it_and_holds_when_it_stops():
    cfg = CommanderConfig()
    f = Flight()
    f.airborne(2.0, 8.0)
    v = f.verdict(SetMode("OFFBOARD"))
    assert not v.accepted and "setpoint" in v.reason
    out = f.step(Setpoint((1.0, -1.0, 2.5), 0.3), SetMode("OFFBOARD"))
    assert all(x.accepted for x in out.verdicts) and out.mode == "OFFBOARD"
    np.testing.assert_allclose(out.reference[[0, 1, 2, 5]], [1.0, -1.0, 2.5, 0.3])
    f.fly(cfg.offboard_timeout_s + 0.1)  # setpoints stop
    assert f.out.mode == "HOLD" and any("offboard" in e for e in f.events)


def test_mission_flies_waypoints_in_order_reports_progress_and_holds_at_the_end():
    f = Flight()
    wps = ((0.0, 0.0, 2.0), (3.0, 0.0, 2.0), (3.0, -3.0, 3.0))
    f.step(MissionUploaded(wps, (0, 2, 3), speed_m_s=1.5))
    assert f.out.mission_count == 4 and f.out.mission_current == 0
    f.step(Arm())
    assert f.verdict(SetMode("MISSION")).accepted and f.out.mode == "MISSION"
    outs = f.fly(20.0)
    reached = [e for e in f.events if e.startswith("reached")]
    assert reached == ["reached mission item 0", "reached mission item 2", "reached mission item 3"]
    assert "mission finished" in f.events and f.out.mode == "HOLD"
    np.testing.assert_allclose(f.out.reference[0:3], wps[-1], atol=1e-6)
    # the path passes through every waypoint
    path = np.array([o.reference[0:3] for o in outs])
    for w in wps:
        assert np.min(np.linalg.norm(path - w, axis=1)) < 0.05
    speed = np.linalg.norm(np.diff(path, axis=0), axis=1) / DT
    assert speed.max() <= 1.5 * 1.5  # min-snap overshoots a straight-line peak a little, never wildly


def test_mission_with_landing_lands_and_disarms():
    f = Flight()
    f.step(MissionUploaded(((0.0, 0.0, 1.5), (1.0, 0.0, 0.0)), (0, 1), land_at_end=True))
    f.step(Arm())
    f.step(SetMode("MISSION"))
    modes = [o.mode for o in f.fly(12.0)]
    assert modes.index("LAND") > modes.index("MISSION")
    assert not f.out.armed and "landed, disarmed" in f.events
    np.testing.assert_allclose(f.s[0:2], [1.0, 0.0], atol=1e-6)  # touched down at the last item


def test_mission_start_without_mission_and_mission_clear():
    f = Flight()
    f.step(Arm())
    v = f.verdict(SetMode("MISSION"))
    assert not v.accepted and "no mission" in v.reason
    f.step(MissionUploaded(((0.0, 0.0, 2.0),), (0,)))
    f.step(SetMode("MISSION"))
    f.fly(1.0)
    f.step(MissionCleared())
    assert f.out.mode == "HOLD" and f.out.mission_count == 0 and f.out.mission_current == -1


def test_return_to_launch_goes_above_home_then_lands():
    f = Flight()
    f.airborne(2.0, 8.0)
    f.step(Goto((4.0, 2.0, 3.0)))
    f.fly(15.0)
    np.testing.assert_allclose(f.out.reference[0:3], [4.0, 2.0, 3.0], atol=1e-6)
    assert f.verdict(ReturnToLaunch()).accepted and f.out.mode == "RTL"
    f.fly(15.0)
    assert f.out.mode == "LAND"
    np.testing.assert_allclose(f.out.reference[0:2], [0.0, 0.0], atol=1e-6)


def test_unknown_mode_and_bad_state_are_rejected():
    f = Flight()
    f.step(Arm())
    v = f.verdict(SetMode("ACRO"))
    assert not v.accepted and "ACRO" in v.reason
    with pytest.raises(ValueError, match=r"\(12,\)"):
        f.c.update(1.0, CommanderInputs(np.zeros(9), True, True))


def test_one_verdict_per_command_in_order():
    f = Flight()
    out = f.step(Takeoff(2.0), Arm(), Takeoff(2.0))
    assert [v.accepted for v in out.verdicts] == [False, True, True]


def test_velocity_feedforward_can_be_switched_off():
    for ff in (True, False):
        f = Flight(CommanderConfig(velocity_feedforward=ff))
        f.step(Arm())
        f.step(Takeoff(2.0))
        vz = max(o.reference[8] for o in f.fly(3.0))
        assert (vz > 0.3) if ff else (vz == 0.0)
