"""Commander state machine with a fake clock (no sockets, no sleeps).

``Flight`` closes the loop with a perfect-tracking plant (the next state is the reference, stopped
by the ground at z = 0) or lets the test dictate the state, so mode logic is tested apart from the
dynamics. Its land detection is instant: landed exactly while on the ground (z <= 0), unless the
test dictates it (``Flight.landed``)."""
from __future__ import annotations

import numpy as np
import pytest

from rossgc_mav.flight.commander import (
    Arm, Commander, CommanderConfig, CommanderInputs, Disarm, Goto, Hold, Land, MissionCleared, MissionUploaded,
    Pause, Resume, ReturnToLaunch, SetMode, SetParam, Setpoint, Takeoff,
)
from rossgc_mav.flight.land_detector import LandDetection

DT = 0.02


class Flight:
    def __init__(self, config=None, healthy=True, cert=True, std=None):
        self.c = Commander(config)
        self.t, self.s = 0.0, np.zeros(12)
        self.healthy, self.cert, self.std = healthy, cert, std
        self.landed: bool | None = None  # None: on the ground (z <= 0); else as dictated
        self.events: list[str] = []
        self.out = None
        self.fly(self.c.config.arm_converged_s + DT)  # the estimate converges (when healthy)

    def step(self, *commands, state=None, failsafe=()):
        if state is not None:
            self.s = np.asarray(state, float)
        ground = bool(self.s[2] <= 0.0) if self.landed is None else self.landed
        descending = self.out is not None and self.out.reference[8] < -0.05
        out = self.c.update(self.t, CommanderInputs(self.s, self.healthy, self.cert, tuple(commands),
                                                    failsafe=tuple(failsafe), state_std=self.std,
                                                    landing=LandDetection(self.t, ground, ground, ground, descending)))
        self.events += out.events
        self.out = out
        self.t += DT
        return out

    def fly(self, seconds, track=True):
        """Advance with perfect tracking: the state becomes the reference (position, velocity),
        level and still on the ground at z = 0."""
        outs = []
        for _ in range(int(round(seconds / DT))):
            out = self.step()
            outs.append(out)
            if track and out.armed:
                self.s = out.reference.copy()
                if self.s[2] <= 0.0:
                    self.s = np.array([self.s[0], self.s[1], 0, 0, 0, self.s[5], 0, 0, 0, 0, 0, 0])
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
    assert not v.accepted and "estimator" in v.reason and not f.out.armed and not f.out.estimate_converged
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


def test_land_descends_at_land_speed_and_disarms_after_com_disarm_land_on_the_ground():
    cfg = CommanderConfig()
    f = Flight()
    f.airborne(2.0, 8.0)
    assert f.verdict(Land()).accepted
    outs = f.fly(2.0)
    z = np.array([o.reference[2] for o in outs])
    assert outs[-1].mode == "LAND" and outs[-1].landed_state == "LANDING"
    np.testing.assert_allclose(np.diff(z) / DT, -cfg.land_speed_m_s, atol=1e-6)
    assert all(o.reference[8] == -cfg.land_speed_m_s for o in outs)  # the commanded descent
    f.fly(2.5)  # touches down (the ground stops the tracking at z = 0): landed
    assert f.out.armed and f.out.landed_state == "ON_GROUND" and f.out.mode == "LAND"
    touchdown = f.t
    f.fly(cfg.disarm_land_s + 0.1)
    assert not f.out.armed and "landed, disarmed" in f.events
    assert f.t - touchdown == pytest.approx(cfg.disarm_land_s, abs=0.3)


def test_land_reference_presses_down_at_most_land_below_m_under_the_estimate():
    cfg = CommanderConfig()
    f = Flight()
    f.airborne(1.0, 6.0)
    f.step(Land())
    f.s = np.zeros(12)
    f.s[2] = 0.5  # hovering, never touching down
    f.fly(10.0, track=False)
    assert f.out.reference[2] == pytest.approx(0.5 - cfg.land_below_m)
    assert f.out.reference[8] == -cfg.land_speed_m_s
    assert f.out.armed and f.out.mode == "LAND" and f.out.landed_state == "LANDING"


def test_com_disarm_land_parameter_and_zero_never_disarms():
    f = Flight()
    assert f.verdict(SetParam("COM_DISARM_LAND", 0.0)).accepted and f.c.config.disarm_land_s == 0.0
    f.airborne(1.0, 6.0)
    f.step(Land())
    f.fly(20.0)
    assert f.out.armed and f.out.landed_state == "ON_GROUND"
    assert not f.verdict(SetParam("COM_DISARM_LAND", 30.0)).accepted


def test_landed_state_follows_the_land_detector_and_a_landing_never_bounces_to_in_air():
    f = Flight()
    f.airborne(1.0, 6.0)
    f.step(Land())
    f.fly(1.0)
    f.s[2] = 0.0  # on the ground, but the detector is not sure yet
    f.landed = False
    assert f.step().landed_state == "LANDING"
    f.landed = True
    assert f.step().landed_state == "ON_GROUND"
    f.landed = False  # an estimate glitch at touchdown (GPS rejected): still landing, never IN_AIR
    assert f.step().landed_state == "LANDING" and f.out.mode == "LAND"


def test_armed_on_the_ground_the_reference_presses_down_until_a_takeoff():
    cfg = CommanderConfig()
    f = Flight()
    f.step(Arm())
    out = f.fly(1.0)[-1]
    assert out.mode == "HOLD" and out.landed_state == "ON_GROUND"
    assert out.reference[8] == -cfg.land_speed_m_s and out.reference[2] == pytest.approx(-cfg.land_below_m)
    f.step(Takeoff(2.0))
    climb = f.fly(1.0)
    assert all(o.reference[8] >= 0 for o in climb) and climb[-1].reference[2] > 0


@pytest.mark.parametrize("command", [None, Land()])
def test_auto_disarm_when_armed_on_the_ground_without_takeoff(command):
    f = Flight(CommanderConfig(auto_disarm_s=2.0))
    f.step(Arm())
    if command is not None:
        f.step(command)
    f.fly(1.5, track=False)
    assert f.out.armed
    f.fly(1.0, track=False)
    assert not f.out.armed and any("auto-disarm" in e for e in f.events)


def test_arming_waits_for_a_converged_estimate():
    cfg = CommanderConfig()
    f = Flight(healthy=False)
    f.healthy = True
    v = f.verdict(Arm())  # healthy only now
    assert not v.accepted and "converging" in v.reason and not f.out.estimate_converged
    f.fly(cfg.arm_converged_s)
    assert f.out.estimate_converged and f.verdict(Arm()).accepted
    big = np.full(12, 0.01)
    big[0] = 2 * cfg.arm_pos_std_m
    f = Flight(std=big)
    v = f.verdict(Arm())
    assert not v.accepted and "position std" in v.reason and not f.out.estimate_converged
    f.std = np.full(12, 0.01)
    assert f.verdict(Arm()).accepted
    f = Flight()
    f.s[6] = 1.0
    assert "moving" in f.verdict(Arm()).reason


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
    sp = Setpoint((1.0, -1.0, 2.5), 0.3)
    out = f.step(sp, SetMode("OFFBOARD"))
    assert all(x.accepted for x in out.verdicts) and out.mode == "OFFBOARD"
    # shaped, not a step: it starts where the vehicle is and arrives within a few seconds
    assert np.linalg.norm(out.reference[0:3] - f.s[0:3]) < 0.01
    assert out.reference[5] == pytest.approx(np.radians(45.0) * DT)  # turning at MPC_YAWRAUTO_MAX, 45 deg/s
    refs = np.array([f.step(sp).reference for _ in range(int(4.0 / DT))])
    np.testing.assert_allclose(refs[-1, [0, 1, 2, 5]], [1.0, -1.0, 2.5, 0.3], atol=1e-6)
    acc = np.linalg.norm(np.diff(refs[:, 6:8], axis=0), axis=1) / DT
    assert acc.max() <= cfg.acc_hor_m_s2 + 1e-6
    f.fly(cfg.offboard_timeout_s + 0.1)  # setpoints stop
    assert f.out.mode == "HOLD" and any("offboard" in e for e in f.events)


def test_offboard_velocity_and_yaw_rate_setpoints_are_flown_and_far_targets_refused():
    cfg = CommanderConfig()
    f = Flight()
    f.airborne(2.0, 8.0)
    north = Setpoint((np.nan, np.nan, 2.0), vel_m_s=(1.0, 0.0, np.nan), yaw_rate_rad_s=0.2)
    f.step(north, SetMode("OFFBOARD"))
    refs = np.array([f.step(north).reference for _ in range(int(3.0 / DT))])
    np.testing.assert_allclose(refs[-1, 6:9], [1.0, 0.0, 0.0], atol=1e-9)  # 1 m/s north, height held
    assert refs[-1, 2] == pytest.approx(2.0, abs=1e-6) and refs[-1, 11] == pytest.approx(0.2)
    assert np.diff(np.unwrap(refs[:, 5])).mean() == pytest.approx(0.2 * DT, rel=1e-6)
    assert refs[-1, 0] - refs[0, 0] == pytest.approx(3.0 - 1.0 / (2 * cfg.acc_hor_m_s2), abs=0.02)
    far = f.verdict(Setpoint((2000.0, 0.0, 2.0)))
    assert not far.accepted and "GF_MAX_HOR_DIST" in far.reason
    assert f.verdict(Setpoint((100.0, 0.0, 2.0))).accepted
    assert not f.verdict(Setpoint((np.nan, 0.0, 2.0))).accepted  # x: neither a position nor a velocity
    assert not f.verdict(Goto((0.0, 5000.0, 2.0))).accepted


def test_a_governed_setpoint_is_flown_as_given_and_the_shaper_resumes_from_it():
    f = Flight()
    f.airborne(2.0, 8.0)
    out = f.step(Setpoint((0.3, 0.0, 2.0), governed=True), SetMode("OFFBOARD"))
    np.testing.assert_allclose(out.reference[[0, 1, 2, 6, 7, 8]], [0.3, 0, 2.0, 0, 0, 0])
    out = f.step(Setpoint((5.0, 0.0, 2.0)))  # a client's again: shaped from where the governed one was
    assert 0.3 < out.reference[0] < 0.31
    assert not f.verdict(Setpoint((0, 0, 2), vel_m_s=(1, 0, 0), governed=True)).accepted


def test_offboard_body_frame_velocity_turns_with_the_heading():
    f = Flight()
    f.airborne(2.0, 8.0)
    f.s[5] = np.pi / 2  # heading west (paper frame: yaw from x = north towards y = west)
    forward = Setpoint((np.nan, np.nan, np.nan), vel_m_s=(1.0, 0.0, 0.0), vel_frame="body")
    f.step(Setpoint((0.0, 0.0, 2.0)), SetMode("OFFBOARD"))
    refs = np.array([f.step(forward).reference for _ in range(int(2.0 / DT))])
    np.testing.assert_allclose(refs[-1, 6:9], [0.0, 1.0, 0.0], atol=1e-9)
    up = f.step(Setpoint((0.0, 2.0, 0.5), pos_frame="body")).reference  # 2 m left of a west-facing vehicle
    assert f.c._setpoint.pos_m == pytest.approx((f.s[0] - 2.0, f.s[1], f.s[2] + 0.5))
    assert up[2] >= refs[-1, 2] - 1e-9
    assert not f.verdict(Setpoint((0, 0, 2), pos_frame="global")).accepted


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
        f.c.update(1.0, CommanderInputs(np.zeros(9), True, True, landing=LandDetection.on_ground(1.0)))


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


def test_a_failsafe_pause_holds_and_the_resume_flies_the_takeoff_on_from_where_the_vehicle_is():
    f = Flight()
    f.step(Arm())
    f.step(Takeoff(3.0))
    f.fly(2.0)
    z_paused = f.s[2]
    assert 0.3 < z_paused < 2.7
    out = f.step(failsafe=[Pause()])
    assert out.mode == "HOLD" and out.verdicts == ()  # the failsafe's commands get no verdicts
    held = f.fly(1.0, track=False)
    assert all(o.reference[2] == pytest.approx(z_paused) for o in held)
    f.s[2] = z_paused - 0.1  # the vehicle sagged during the stall: resume from where it is
    out = f.step(failsafe=[Resume()])
    assert out.mode == "TAKEOFF" and out.reference[2] == pytest.approx(z_paused - 0.1, abs=1e-6)
    f.fly(10.0)
    assert f.out.mode == "HOLD" and f.out.reference[2] == pytest.approx(3.0) and "takeoff complete" in f.events


def _goto_paused_after(seconds):
    """In the air at 2 m, flying a goto to (4, 0, 2) m for ``seconds``, then paused by the failsafe."""
    f = Flight()
    f.airborne(2.0, 8.0)
    f.step(Goto((4.0, 0.0, 2.0)))
    f.fly(seconds)
    f.step(failsafe=[Pause()])
    return f


def test_a_paused_goto_and_mission_resume_to_their_targets():
    f = _goto_paused_after(3.0)
    f.fly(0.5)
    f.step(failsafe=[Resume()])
    f.fly(12.0)
    np.testing.assert_allclose(f.s[0:3], [4.0, 0.0, 2.0], atol=1e-6)
    wps = ((4.0, 3.0, 2.0), (0.0, 3.0, 2.0), (0.0, 0.0, 2.0))
    f.step(MissionUploaded(wps, (1, 2, 3)))
    f.step(SetMode("MISSION"))
    f.fly(8.0)  # past item 1 (6.6 s), on the way to item 2
    assert [e for e in f.events if e.startswith("reached")] == ["reached mission item 1"]
    f.step(failsafe=[Pause()])
    f.fly(0.5)
    assert f.out.mode == "HOLD"
    f.step(failsafe=[Resume()])
    assert f.out.mode == "MISSION" and f.out.mission_current == 2
    f.fly(20.0)
    assert [e for e in f.events if e.startswith("reached")] == [f"reached mission item {k}" for k in (1, 2, 3)]
    assert "mission finished" in f.events
    np.testing.assert_allclose(f.s[0:3], wps[-1], atol=1e-6)


def test_a_paused_return_resumes_and_lands():
    f = Flight()
    f.airborne(2.0, 8.0)
    f.step(Goto((5.0, 0.0, 2.0)))
    f.fly(12.0)
    f.step(ReturnToLaunch())
    f.fly(3.0)
    f.step(failsafe=[Pause()])
    f.fly(0.3)
    f.step(failsafe=[Resume()])
    assert f.out.mode == "RTL"
    f.fly(20.0)
    assert not f.out.armed and "landed, disarmed" in f.events
    np.testing.assert_allclose(f.s[0:2], [0.0, 0.0], atol=1e-6)


def test_a_landing_is_never_replaced_by_a_failsafe_hold_or_return_but_the_user_may():
    cfg = CommanderConfig()
    f = Flight()
    f.airborne(2.0, 8.0)
    f.step(Land())
    f.fly(0.5)
    for c in (Pause(), Hold(), ReturnToLaunch()):
        out = f.step(failsafe=[c])
        assert out.mode == "LAND" and out.reference[8] == -cfg.land_speed_m_s
    assert sum("landing goes on" in e for e in f.events) == 3
    f.step(failsafe=[Resume()])  # nothing was paused
    assert f.out.mode == "LAND"
    assert f.verdict(Hold()).accepted and f.out.mode == "HOLD"  # the user's hold is obeyed


def test_a_user_command_during_a_pause_cancels_the_resume():
    f = _goto_paused_after(2.0)
    f.step(Land())
    f.step(failsafe=[Resume()])
    assert f.out.mode == "LAND"


def test_a_paused_offboard_flight_resumes_offboard():
    f = Flight()
    f.airborne(2.0, 8.0)
    f.step(Setpoint((1.0, 0.0, 2.0)), SetMode("OFFBOARD"))
    f.step(failsafe=[Pause()])
    assert f.out.mode == "HOLD"
    out = f.step(Setpoint((1.0, 0.0, 2.0)), failsafe=[Resume()])
    assert out.mode == "OFFBOARD" and out.reference[0] < 0.01  # shaped again from where the vehicle is
    for _ in range(int(3.0 / DT)):
        out = f.step(Setpoint((1.0, 0.0, 2.0)))
    assert out.mode == "OFFBOARD" and out.reference[0] == pytest.approx(1.0)


@pytest.mark.parametrize("distance_m", [0.5, 2.0, 6.0])
def test_a_goto_at_a_high_cruise_speed_keeps_to_the_acceleration_limit(distance_m):
    """A short goto at MPC_XY_CRUISE 5 m/s: the speed alone would give it 0.88 s (2 m) and a 19 m/s^2
    peak (63 deg of tilt); it is stretched to MPC_ACC_HOR (3 m/s^2), the setpoint shaper's limit."""
    f = Flight(CommanderConfig(cruise_speed_m_s=5.0))
    f.airborne(2.0, 8.0)
    assert f.verdict(Goto((distance_m, 0.0, 2.0))).accepted
    ref = np.array([o.reference for o in f.fly(max(4.0, distance_m))])
    acc = np.diff(ref[:, 6], axis=0) / DT
    limit = CommanderConfig().acc_hor_m_s2
    assert limit * 0.9 < np.abs(acc).max() <= limit * 1.01  # at the limit, not far below it
    assert abs(ref[-1, 0] - distance_m) < 1e-6
    assert np.abs(ref[:, 6]).max() <= 5.0 + 1e-9
