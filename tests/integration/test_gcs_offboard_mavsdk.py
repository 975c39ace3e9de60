"""MAVSDK-Python 4.x offboard against the real flight service on the lockstep built-in SITL (the
``flying_service`` fixture of test_gcs_service_mavsdk.py: INS EKF, the shipped certificate and
policy, the monitor, the failsafe, the GCS face and the commander's setpoint shaper), one workflow
per MAVSDK offboard setter, judged on the SITL's truth:

    set_velocity_ned      1 m/s north followed within +-10 % from 2 s after the start (ideal profile:
                          each sample of the 2 s window; realistic: its mean, each sample within 20 %)
    set_velocity_body     1 m/s forward with a yawspeed of -5 deg/s: the heading turns counter-clockwise
                          (seen from above) at 5 deg/s +-10 % from 2 s on, the forward speed stays
                          1 m/s +-10 %; +5 deg/s turns it back clockwise; then (0.6 forward, 0.8 right)
                          without a turn at +10 deg: 1 m/s at 53.1 deg right of the heading, within
                          0.1 m/s (0.17 m/s from where NED axes would fly it)
    set_position_ned      5 m and 100 m steps (the 100 m one at the default MPC_XY_VEL_MAX, 12 m/s) never
                          tilt beyond MPC_TILTMAX_AIR (45 deg), stay within MPC_XY_VEL_MAX + 10 % and
                          arrive within 0.3 m
    set_position_global   a point 5 m north, 2 m above home (GLOBAL_RELATIVE_ALT_INT) is reached (0.3 m)
    set_attitude          refused with a STATUSTEXT (attitude control is not flown), counted; the
                          vehicle keeps hovering and OFFBOARD is denied

Every flight but the refusal runs on both SITL profiles, ideal and realistic (the estimator told the
realistic GPS delay, as ``rossgc serve --gps-delay-ms 200`` is). Waits run on the SITL's clock (its
simulated time); the wall clock only guards against a hang.
MAVSDK streams its setpoint at 20 Hz of the wall clock while the lockstep SITL runs faster, so the
setpoints arrive a few times per simulated second: well within COM_OF_LOSS_T (1 s), which stays at
its default."""
from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

import test_gcs_service_mavsdk as service_tests
from rossgc_mav.flight.commander import CommanderConfig

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.plugins.offboard import (Attitude, OffboardError, PositionGlobalYaw, PositionNedYaw,  # noqa: E402
                                     VelocityBodyYawspeed, VelocityNedYaw)
from test_gcs_mavsdk import _first  # noqa: E402

flying_service = service_tests.flying_service  # the SITL + service fixture, reused as it is
_until, _connected, _take_off = service_tests._until, service_tests._connected, service_tests._take_off


TILT_MAX_DEG = CommanderConfig().tilt_max_deg  # MPC_TILTMAX_AIR: 45 deg
TOLERANCE = 0.10  # +-10 % of the commanded speed / yaw rate
GUST_TOLERANCE = 0.20  # realistic profile: each sample (gusts of 0.5 m/s); the window's mean within TOLERANCE
SETTLE_S = 2.0  # the tracking is judged from this long after a setpoint changes [s, SITL time] ...
JUDGED_S = 2.0  # ... for this long
# The turns stay within +-20 deg of north: the control law is linear about yaw 0 (world-frame errors
# through a gain linearised at psi = 0), and away from it the horizontal loop loses damping (measured on
# the ideal profile: 2 s after a (1, 0) -> (0.6, 0.8) body step 0.08 m/s off at psi = -20 deg, a slow
# 0.16 m/s swing at -32 deg; a 30 deg/s turn diverged past psi = -105 deg and crashed; yaw steps in a
# position hover: 45 deg tilt 1.6 deg, 60 deg 5.2 deg, 90 deg flipped it at psi = -70 deg). 10 deg still
# tells body axes from NED (0.17 m/s apart at 1 m/s).
YAW_RATE_DEG_S = 5.0
BODY_HEADING_DEG = 10.0  # where the body-frame velocity is judged (the counter-clockwise turn reaches +20)


def _ground_station():
    return Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))


def _records(svc, t0: float, t1: float = math.inf):
    """The loop's step records with t0 <= t < t1 [s] (SITL time)."""
    return [r for r in list(svc.loop.history) if t0 <= r.t_s < t1]


def _tilt_deg(truth) -> float:
    """Angle between body up and world up [deg] of a truth state (12,)."""
    return math.degrees(math.acos(np.clip(math.cos(truth[3]) * math.cos(truth[4]), -1.0, 1.0)))


async def _offboard_started(svc, off) -> float:
    """Start OFFBOARD (a setpoint already set); the SITL time [s] of the commander's first OFFBOARD step."""
    t_cmd = svc.sim.truth.time_s
    await asyncio.wait_for(off.start(), 10)
    # the recorded steps, not ref.last: the service thread sets last before it appends the step
    await _until(svc, lambda: any(mode == "OFFBOARD" and t >= t_cmd for t, _, mode, _ in list(svc.ref.steps)), 5,
                 "OFFBOARD")
    return next(t for t, _, mode, _ in list(svc.ref.steps) if t >= t_cmd and mode == "OFFBOARD")


async def _judge_window(svc, t_change: float):
    """Wait for the window [t_change + SETTLE_S, + JUDGED_S) of SITL time; its truth states (N, 12) and
    times [s]."""
    t0 = t_change + SETTLE_S
    await _until(svc, lambda: svc.sim.truth.time_s > t0 + JUDGED_S + 0.1, SETTLE_S + JUDGED_S + 5, "judged window")
    assert svc.ref.last.mode == "OFFBOARD", svc.loop.events
    recs = _records(svc, t0, t0 + JUDGED_S)
    return np.array([r.truth for r in recs]), np.array([r.t_s for r in recs])


async def _flying_at_2_m(sdk, svc):
    """Connected, taken off to 2 m: (telemetry, offboard plugin, system)."""
    tel, act = await _connected(sdk, svc)
    await _take_off(svc, tel, act, 2.0)
    system = await sdk.first_autopilot(5)
    return tel, OffboardAsync(system), system


def _yaw_rate(psi, t) -> float:
    """Slope of the unwrapped yaw [rad/s] (least squares)."""
    return float(np.polyfit(t, np.unwrap(psi), 1)[0])


@pytest.mark.parametrize("flying_service", ["ideal", "realistic"], indirect=True)
def test_mavsdk_offboard_velocity_ned_body_and_yawspeed_are_followed(flying_service):
    svc = flying_service
    measured = {}

    async def fly():
        async with _ground_station() as sdk:
            tel, off, _ = await _flying_at_2_m(sdk, svc)
            # 1 m/s north (NED), facing north
            await asyncio.wait_for(off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0)), 5)
            t_start = await _offboard_started(svc, off)
            measured["north"] = await _judge_window(svc, t_start)
            # forward 1 m/s turning counter-clockwise (NED yawspeed < 0) at 5 deg/s: judged from 2 s on
            t_yaw = svc.sim.truth.time_s
            await asyncio.wait_for(off.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, -YAW_RATE_DEG_S)), 5)
            measured["turn"] = await _judge_window(svc, t_yaw)
            # clockwise (NED yawspeed > 0) back to BODY_HEADING_DEG
            t_back = svc.sim.truth.time_s
            await asyncio.wait_for(off.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, YAW_RATE_DEG_S)), 5)
            await _until(svc, lambda: svc.sim.truth.state[5] < math.radians(BODY_HEADING_DEG), 10, "turned back")
            measured["back_s"] = svc.sim.truth.time_s - t_back
            # then no turn, 1 m/s at 53.1 deg right of the heading reached (0.6 forward, 0.8 right)
            t_body = svc.sim.truth.time_s
            await asyncio.wait_for(off.set_velocity_body(VelocityBodyYawspeed(0.6, 0.8, 0.0, 0.0)), 5)
            measured["body"] = await _judge_window(svc, t_body)
            await asyncio.wait_for(off.stop(), 10)

    asyncio.run(asyncio.wait_for(fly(), 240))
    s, _ = measured["north"]
    _judge_velocity(svc, "NED 1 m/s north", s[:, 6:9], np.array([1.0, 0.0, 0.0]))
    s, t = measured["turn"]
    rate = _yaw_rate(s[:, 5], t)
    heading = np.stack([np.cos(s[:, 5]), np.sin(s[:, 5]), np.zeros(len(s))], axis=1)
    forward = np.sum(heading[:, 0:2] * s[:, 6:8], axis=1)
    print(f"{svc.profile} yawspeed -{YAW_RATE_DEG_S:g} deg/s (NED): psi rate {math.degrees(rate):+.2f} deg/s (NWU), "
          f"truth r {np.degrees(s[:, 11]).min():.1f}..{np.degrees(s[:, 11]).max():.1f} deg/s, forward speed "
          f"{forward.min():.3f}..{forward.max():.3f} m/s, back to +{BODY_HEADING_DEG:g} deg in {measured['back_s']:.2f} s")
    want = math.radians(YAW_RATE_DEG_S)  # NED counter-clockwise (yawspeed < 0) = NWU positive
    assert abs(rate - want) <= TOLERANCE * want
    _judge_velocity(svc, "body 1 m/s forward while turning", s[:, 6:9], heading)
    assert measured["back_s"] < 3.0  # NED yawspeed > 0 turned it clockwise (NWU psi decreasing)
    s, _ = measured["body"]
    psi = s[:, 5]
    direction = psi - math.atan2(0.8, 0.6)  # to the right of the heading: clockwise, NWU negative
    want = np.stack([np.cos(direction), np.sin(direction), np.zeros(len(s))], axis=1)
    print(f"{svc.profile} body at heading {np.degrees(psi.mean()):+.1f} deg (NWU, {np.degrees(np.ptp(psi)):.2f} deg "
          f"of drift); NED axes would fly {np.linalg.norm(want[0, 0:2] - [0.6, -0.8]):.3f} m/s off")
    assert abs(psi.mean()) > math.radians(8.0)  # the heading is away from north: body != NED
    _judge_velocity(svc, "body (0.6 forward, 0.8 right)", s[:, 6:9], want)


def _judge_velocity(svc, what: str, v, want):
    """Truth velocities (N, 3) against the commanded (3,) or (N, 3), 1 m/s: on the ideal profile every
    sample within TOLERANCE; on the realistic one (gusts of 0.5 m/s) the window's mean within TOLERANCE
    and every sample within GUST_TOLERANCE."""
    err = np.linalg.norm(v - want, axis=1)
    mean = float(np.linalg.norm(np.mean(v - want, axis=0)))
    print(f"{svc.profile} {what}: |v - v_cmd| <= {err.max():.3f} m/s per sample, {mean:.3f} m/s on the mean "
          f"(|v| {np.linalg.norm(v, axis=1).min():.3f}..{np.linalg.norm(v, axis=1).max():.3f} m/s)")
    if svc.profile == "ideal":
        assert err.max() <= TOLERANCE, what
    else:
        assert mean <= TOLERANCE and err.max() <= GUST_TOLERANCE, what


def _flight_stats(svc, t0: float, t1: float):
    recs = _records(svc, t0, t1)
    tilt = max(_tilt_deg(r.truth) for r in recs)
    speed = max(float(np.hypot(*r.truth[6:8])) for r in recs)
    return tilt, speed


def _position_step(svc, north_m: float, arrived_m: float, budget_s: float, yaw_deg: float = 0.0):
    """Take off to 2 m, offboard set_position_ned north_m [m] north at 2 m, facing yaw_deg (NED); fly until within
    arrived_m [m] horizontally (budget_s [s] of SITL time), then 3 s more. What was measured."""
    out = {}

    async def fly():
        async with _ground_station() as sdk:
            tel, off, system = await _flying_at_2_m(sdk, svc)
            out["MPC_XY_VEL_MAX"] = await asyncio.wait_for(ParamAsync(system).get_param_float("MPC_XY_VEL_MAX"), 10)
            n0, w0 = svc.sim.truth.state[0:2]
            target = np.array([n0 + north_m, w0, 2.0])
            await asyncio.wait_for(off.set_position_ned(PositionNedYaw(target[0], -w0, -2.0, yaw_deg)), 5)
            t0 = await _offboard_started(svc, off)
            await _until(svc, lambda: np.hypot(*(svc.sim.truth.state[0:2] - target[0:2])) < arrived_m, budget_s,
                         f"{north_m:g} m north")
            t_arrived = svc.sim.truth.time_s
            await _until(svc, lambda: svc.sim.truth.time_s > t_arrived + 3.0, 5, "3 s at the target")
            out["arrival_s"] = t_arrived - t0
            out["tilt"], out["speed"] = _flight_stats(svc, t0, math.inf)
            s, est = svc.sim.truth.state, svc.loop.history[-1].estimate.state
            out["horizontal"], out["vertical"] = float(np.hypot(*(s[0:2] - target[0:2]))), float(s[2] - target[2])
            out["estimate_z"] = float(est[2])

    asyncio.run(asyncio.wait_for(fly(), 240))
    print(f"{svc.profile} {north_m:g} m step (MPC_XY_VEL_MAX {out['MPC_XY_VEL_MAX']:g} m/s): within {arrived_m:g} m after "
          f"{out['arrival_s']:.2f} s, max tilt {out['tilt']:.2f} deg, max speed {out['speed']:.2f} m/s; 3 s later "
          f"{out['horizontal']:.3f} m off horizontally, {out['vertical']:+.3f} m vertically (estimate z "
          f"{out['estimate_z']:.3f} m)")
    assert out["tilt"] <= TILT_MAX_DEG
    assert out["horizontal"] < 0.3 and abs(out["vertical"]) < 0.3  # (the estimate: 0.15-0.18 m high, measured)
    assert out["speed"] <= out["MPC_XY_VEL_MAX"] * (1 + TOLERANCE)
    return out


@pytest.mark.parametrize("flying_service", ["ideal", "realistic"], indirect=True)
def test_mavsdk_offboard_5_m_position_step_stays_within_the_tilt_limit(flying_service):
    _position_step(flying_service, 5.0, 0.2, 20.0)


@pytest.mark.parametrize("flying_service", ["realistic"], indirect=True)
def test_mavsdk_offboard_step_with_a_90_deg_turn_is_flown_in_the_heading_frame(flying_service):
    """A 5 m step while turning to face east: the errors go through the gain in the reference's heading
    axes (controller.deviation); in world axes the yaw-0 gain flipped the vehicle at a 90 deg yaw step."""
    _position_step(flying_service, 5.0, 0.2, 20.0, yaw_deg=90.0)
    assert abs(math.degrees(flying_service.sim.truth.state[5]) + 90.0) < 5.0  # NED 90 = east = paper -90


@pytest.mark.parametrize("flying_service", ["ideal", "realistic"], indirect=True)
def test_mavsdk_offboard_100_m_position_step_stays_within_the_tilt_limit(flying_service):
    """At the default MPC_XY_VEL_MAX, 12 m/s: the shaper's cruise, the vehicle's drag (0.25 N s/m) needs
    about 12 deg of tilt for it; 60 s of SITL time is five times the flight."""
    out = _position_step(flying_service, 100.0, 0.5, 60.0)
    assert out["speed"] > 0.9 * out["MPC_XY_VEL_MAX"]  # it did cruise at MPC_XY_VEL_MAX


@pytest.mark.parametrize("flying_service", ["ideal", "realistic"], indirect=True)
def test_mavsdk_offboard_global_position_5_m_north_is_reached(flying_service):
    svc = flying_service
    out = {}

    async def fly():
        async with _ground_station() as sdk:
            tel, off, _ = await _flying_at_2_m(sdk, svc)
            here = await _first(tel.subscribe_position(), 5)
            home_z = float(svc.ref.last.home_m[2])
            n0, w0 = svc.sim.truth.state[0:2]
            north = here.latitude_deg + math.degrees(5.0 / 6371008.8)
            await asyncio.wait_for(off.set_position_global(PositionGlobalYaw(
                north, here.longitude_deg, 2.0, 0.0, PositionGlobalYaw.AltitudeType.REL_HOME)), 5)
            t0 = await _offboard_started(svc, off)
            target = np.array([n0 + 5.0, w0, home_z + 2.0])
            await _until(svc, lambda: np.hypot(*(svc.sim.truth.state[0:2] - target[0:2])) < 0.3, 20, "5 m north")
            t_arrived = svc.sim.truth.time_s
            await _until(svc, lambda: svc.sim.truth.time_s > t_arrived + 3.0, 5, "3 s at the target")
            out["arrival_s"] = t_arrived - t0
            s = svc.sim.truth.state
            out["horizontal"], out["vertical"] = float(np.hypot(*(s[0:2] - target[0:2]))), float(s[2] - target[2])

    asyncio.run(asyncio.wait_for(fly(), 240))
    print(f"{svc.profile} GLOBAL_INT 5 m north, 2 m above home: within 0.3 m after {out['arrival_s']:.2f} s; 3 s later "
          f"{out['horizontal']:.3f} m off horizontally, {out['vertical']:+.3f} m vertically")
    assert out["horizontal"] < 0.3 and abs(out["vertical"]) < 0.3
    assert svc.ref.face.counters["unsupported:setpoint (no home)"] == 0


def test_mavsdk_offboard_attitude_is_refused_with_a_statustext(flying_service):
    svc = flying_service
    out = {}

    async def fly():
        async with _ground_station() as sdk:
            tel, off, _ = await _flying_at_2_m(sdk, svc)
            said = asyncio.ensure_future(_first(tel.subscribe_status_text(), 10,
                                                lambda st: "SET_ATTITUDE_TARGET refused" in st.text, "the refusal"))
            await asyncio.sleep(0.1)
            await asyncio.wait_for(off.set_attitude(Attitude(10.0, 0.0, 0.0, 0.5)), 5)
            out["text"] = (await said).text
            with pytest.raises(OffboardError):
                await asyncio.wait_for(off.start(), 10)  # no setpoint the commander flies: OFFBOARD denied
            out["mode"] = svc.ref.last.mode

    asyncio.run(asyncio.wait_for(fly(), 120))
    counters = svc.ref.face.counters
    print(f"attitude refusal: {out['text']!r}, refused {counters['unsupported:SET_ATTITUDE_TARGET (attitude control not flown)']} "
          f"times, {counters['refusal_held']} STATUSTEXTs held back")
    assert counters["unsupported:SET_ATTITUDE_TARGET (attitude control not flown)"] >= 1
    assert out["mode"] != "OFFBOARD" and svc.ref.last.armed
    assert abs(svc.sim.truth.state[2] - 2.0) < 0.3 and _tilt_deg(svc.sim.truth.state) < 5.0
