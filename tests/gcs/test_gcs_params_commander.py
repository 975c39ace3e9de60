"""The acting parameters act: the commander (rossgc_mav/flight/commander.py), configured from the
parameter table or set by SetParam as the GCS face sets them, flies RTL_RETURN_ALT, RTL_DESCEND_ALT,
RTL_LAND_DELAY, MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/_DN and COM_OF_LOSS_T. A perfect-tracking plant (the
next state is the reference; the ground at z = 0) with a fake clock, as tests/flight/test_commander.py."""
from __future__ import annotations

import numpy as np
import pytest

from rossgc_mav.flight.commander import (Arm, Commander, CommanderConfig, CommanderInputs, Goto, ReturnToLaunch,
                                         SetMode, SetParam, Setpoint, Takeoff)
from rossgc_mav.flight.land_detector import LandDetection
from rossgc_mav.gcs.param_table import vehicle_table

DT = 0.02


class Flight:
    def __init__(self, config: CommanderConfig | None = None):
        self.c = Commander(config)
        self.t, self.s = 0.0, np.zeros(12)
        self.outs = []
        self.fly(self.c.config.arm_converged_s + DT)

    def step(self, *commands):
        ground = bool(self.s[2] <= 0.0)
        out = self.c.update(self.t, CommanderInputs(self.s, True, True, tuple(commands), state_std=None,
                                                    landing=LandDetection(self.t, ground, ground, ground, False)))
        self.outs.append(out)
        self.t += DT
        if out.armed:
            self.s = out.reference.copy()
            if self.s[2] <= 0.0:
                self.s = np.array([self.s[0], self.s[1], 0, 0, 0, self.s[5], 0, 0, 0, 0, 0, 0])
        return out

    def fly(self, seconds, *first):
        outs = [self.step(*first)]
        outs += [self.step() for _ in range(int(round(seconds / DT)) - 1)]
        return outs

    def airborne(self, goto, seconds=20.0):
        assert self.step(Arm()).armed
        self.step(Takeoff(goto[2]))
        self.fly(15.0)
        self.step(Goto(goto))
        self.fly(seconds)
        np.testing.assert_allclose(self.s[0:3], goto, atol=1e-6)


def _param(f: Flight, name: str, value: float):
    assert f.step(SetParam(name, value)).verdicts[0].accepted


def test_default_rtl_returns_at_the_current_altitude_as_before():
    f = Flight()
    f.airborne((4.0, 2.0, 3.0))
    outs = f.fly(20.0, ReturnToLaunch())
    rtl = [o for o in outs if o.mode == "RTL"]
    assert max(o.reference[2] for o in rtl) == pytest.approx(3.0, abs=1e-6)  # no climb: 3 m > 1 m above home
    land = next(o for o in outs if o.mode == "LAND")
    np.testing.assert_allclose(land.reference[0:2], [0.0, 0.0], atol=1e-6)


def test_rtl_climbs_to_rtl_return_alt_first_then_returns_then_lands():
    f = Flight()
    f.airborne((4.0, 2.0, 2.0))
    _param(f, "RTL_RETURN_ALT", 6.0)
    outs = f.fly(40.0, ReturnToLaunch())
    rtl = np.array([o.reference[0:3] for o in outs if o.mode == "RTL"])
    climbing = rtl[rtl[:, 2] < 6.0 - 1e-6]
    assert len(climbing) > 10
    # PX4's legs, each from rest: straight up where the vehicle is, then home at the return altitude
    np.testing.assert_allclose(climbing[:, 0:2], np.tile([4.0, 2.0], (len(climbing), 1)), atol=1e-6)
    assert climbing[-1, 2] > 5.9 and rtl[:, 2].max() == pytest.approx(6.0, abs=1e-6)
    returning = rtl[np.hypot(rtl[:, 0] - 4.0, rtl[:, 1] - 2.0) > 1e-3]
    np.testing.assert_allclose(returning[:, 2], 6.0, atol=1e-6)
    land = next(o for o in outs if o.mode == "LAND")
    np.testing.assert_allclose(land.reference[0:3], [0.0, 0.0, 6.0], atol=0.02)  # (one step of descent)


def _rtl_flight(delay_s: float):
    table = vehicle_table()
    for name, value in (("RTL_RETURN_ALT", 8.0), ("RTL_DESCEND_ALT", 3.0), ("RTL_LAND_DELAY", delay_s)):
        table.set(name, value)
    f = Flight(table.commander_config())  # as rossgc serve builds it from --params
    f.airborne((3.0, 0.0, 2.0))
    t0 = f.t
    return [o for o in f.fly(60.0, ReturnToLaunch())], t0


def test_rtl_descends_to_rtl_descend_alt_and_waits_rtl_land_delay():
    outs, t0 = _rtl_flight(4.0)
    rtl = [o for o in outs if o.mode == "RTL"]
    assert max(o.reference[2] for o in rtl) == pytest.approx(8.0, abs=1e-6)
    land = next(o for o in outs if o.mode == "LAND")
    np.testing.assert_allclose(land.reference[0:3], [0.0, 0.0, 3.0], atol=0.02)  # from RTL_DESCEND_ALT
    hover = [o.reference[0:3] for o in rtl if o.time_s >= land.time_s - 4.0 + DT]
    np.testing.assert_allclose(hover, np.tile([0.0, 0.0, 3.0], (len(hover), 1)), atol=1e-5)  # still there
    no_delay, t0_no_delay = _rtl_flight(0.0)
    land_no_delay = next(o for o in no_delay if o.mode == "LAND")
    assert (land.time_s - t0) - (land_no_delay.time_s - t0_no_delay) == pytest.approx(4.0, abs=1.5 * DT)
    assert not outs[-1].armed  # landed and disarmed


def test_rtl_land_delay_minus_one_holds_at_the_descend_altitude_instead_of_landing():
    f = Flight(CommanderConfig(rtl_land_delay_s=-1.0, rtl_return_alt_m=5.0, rtl_descend_alt_m=4.0))
    f.airborne((2.0, 0.0, 2.0))
    outs = f.fly(40.0, ReturnToLaunch())
    assert not any(o.mode == "LAND" for o in outs) and outs[-1].mode == "HOLD" and outs[-1].armed
    np.testing.assert_allclose(outs[-1].reference[0:3], [0.0, 0.0, 4.0], atol=1e-6)


def test_mpc_xy_vel_max_caps_the_cruise_speed():
    f = Flight(CommanderConfig(cruise_speed_m_s=2.0))
    f.airborne((0.0, 0.0, 2.0))
    _param(f, "MPC_XY_VEL_MAX", 0.5)
    outs = f.fly(30.0, Goto((6.0, 0.0, 2.0)))
    peak = max(np.linalg.norm(o.reference[6:9]) for o in outs)
    assert 0.49 < peak <= 0.5 + 1e-9  # PX4's MPC_XY_VEL_MAX, not the 2 m/s cruise


def test_mpc_z_vel_max_up_and_dn_cap_climb_and_descent():
    f = Flight(CommanderConfig(cruise_speed_m_s=3.0))
    _param(f, "MPC_Z_VEL_MAX_UP", 0.6)
    _param(f, "MPC_Z_VEL_MAX_DN", 0.8)
    f.step(Arm())
    outs = f.fly(15.0, Takeoff(3.0))
    assert 0.59 < max(o.reference[8] for o in outs) <= 0.6 + 1e-9
    outs = f.fly(15.0, Goto((0.0, 0.0, 0.5)))
    assert -0.8 - 1e-9 <= min(o.reference[8] for o in outs) < -0.79


def test_com_of_loss_t_is_the_offboard_timeout():
    f = Flight()
    f.airborne((0.0, 0.0, 2.0))
    _param(f, "COM_OF_LOSS_T", 3.0)
    f.step(Setpoint((0.0, 0.0, 2.0)))
    assert f.step(SetMode("OFFBOARD")).mode == "OFFBOARD"
    assert f.fly(2.8)[-1].mode == "OFFBOARD"  # PX4's default 1 s would have held by now
    assert f.fly(0.4)[-1].mode == "HOLD"


def test_an_out_of_range_set_is_refused_and_changes_nothing():
    f = Flight()
    v = f.step(SetParam("RTL_RETURN_ALT", 200.0)).verdicts[0]
    assert not v.accepted and v.reason == "RTL_RETURN_ALT = 200 outside [0, 150]"
    assert f.c.config.rtl_return_alt_m == 1.0
