"""Missions end to end: MAVSDK-Python 4.1 uploads and flies a mission on the real flight service
(INS EKF, the shipped certificate and policy, the failsafe) against the built-in SITL in lockstep
(the harness of test_gcs_service_mavsdk), and is refused what cannot be flown (the in-process test
vehicle of test_gcs_mavsdk).

The flown mission: climb from the ground to 3 m above home (the first item, a stop), 2 m/s from
there (MissionItem.speed_m_s: a DO_CHANGE_SPEED after the item), 20 m north, 15 m east, then back
south-west to 5 m N 5 m E (a 90 deg and a 124 deg fly-through corner, acceptance radius 1 m),
then, set_return_to_launch_after_mission(True), the RTL home, landing and disarm. Measured on the
SITL truth: the speed on the straight middle of the 20 m leg, the largest distance from the legs
and how close each corner is passed; MAVSDK's mission_progress must reach 4/4 and
is_mission_finished() turn True. Waits run on the SITL's clock."""
from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync  # noqa: E402
from mavsdk.plugins.mission import MissionError, MissionItem, MissionPlan, MissionResult  # noqa: E402

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN  # noqa: E402

import test_gcs_service_mavsdk as service_harness  # noqa: E402
from gcs_harness import Harness, free_udp_port  # noqa: E402
from test_gcs_mavsdk import _first, _ground_station, _run  # noqa: E402
from test_gcs_service_mavsdk import _connected, _land_and_disarm, _until  # noqa: E402

flying_service = service_harness.flying_service  # the SITL and the service in a thread (a pytest fixture)

EARTH_R_M = 6371008.8
ALT_M, SPEED_M_S, RADIUS_M = 3.0, 2.0, 1.0
CORNERS_NE_M = [(0.0, 0.0), (20.0, 0.0), (20.0, 15.0), (5.0, 5.0)]  # north, east of home


def _item(lat, lon, *, fly_through, camera=MissionItem.CameraAction.NONE):
    return MissionItem(lat, lon, ALT_M, SPEED_M_S, fly_through, float("nan"), float("nan"), camera, float("nan"),
                       float("nan"), RADIUS_M, float("nan"), float("nan"), MissionItem.VehicleAction.NONE)


def _plan(home_lat, home_lon, camera_on=None) -> MissionPlan:
    items = []
    for k, (n, e) in enumerate(CORNERS_NE_M):
        lat = home_lat + math.degrees(n / EARTH_R_M)
        lon = home_lon + math.degrees(e / (EARTH_R_M * math.cos(math.radians(home_lat))))
        items.append(_item(lat, lon, fly_through=k in (1, 2),
                           camera=MissionItem.CameraAction.TAKE_PHOTO if k == camera_on else MissionItem.CameraAction.NONE))
    return MissionPlan(items)


def _dist_to_legs(p_xy, legs_xy) -> float:
    best = math.inf
    for a, b in zip(legs_xy[:-1], legs_xy[1:]):
        ab = b - a
        t = float(np.clip((p_xy - a) @ ab / (ab @ ab), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p_xy - (a + t * ab))))
    return best


def test_mavsdk_mission_with_return_after_it_flies_the_speed_and_corners_returns_lands_and_finishes(flying_service):
    svc = flying_service
    progress, finished = [], []

    async def fly():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            tel, act = await _connected(sdk, svc)
            mission = MissionAsync(await sdk.first_autopilot(timeout_s=5))
            home = await _first(tel.subscribe_position(), 5)
            await asyncio.wait_for(mission.set_return_to_launch_after_mission(True), 5)
            await asyncio.wait_for(mission.upload_mission(_plan(home.latitude_deg, home.longitude_deg)), 20)

            async def watch():
                async for p in mission.subscribe_mission_progress():
                    progress.append((p.current, p.total))
            watcher = asyncio.ensure_future(watch())
            await asyncio.wait_for(act.arm(), 10)
            await asyncio.wait_for(mission.start_mission(), 10)
            await _until(svc, lambda: svc.sim.truth.state[0] > 10.0, 60, "half way up the first leg")
            finished.append(await asyncio.wait_for(mission.is_mission_finished(), 5))
            await _until(svc, lambda: svc.ref.last.mode == "RTL", 120, "the mission flown to its return")
            await _land_and_disarm(svc, tel, 60.0)
            for _ in range(50):  # MISSION_CURRENT at most a second later (the stream, and sent at once)
                finished.append(await asyncio.wait_for(mission.is_mission_finished(), 5))
                if finished[-1] and progress and progress[-1] == (4, 4):
                    break
                await asyncio.sleep(0.1)
            watcher.cancel()

    asyncio.run(asyncio.wait_for(fly(), 400))
    assert not finished[0] and finished[-1], finished  # not while flying it; at the end, yes
    assert progress[-1] == (4, 4) and [c for c, _ in progress] == sorted(c for c, _ in progress), progress
    assert {t for _, t in progress} == {4}

    # the flight, on the SITL truth (NWU, z up): the mission part is from MISSION to RTL
    steps = svc.ref.steps
    t0 = next(t for t, _, mode, _ in steps if mode == "MISSION")
    t1 = next(t for t, _, mode, _ in steps if t > t0 and mode == "RTL")
    hist = [r for r in svc.loop.history if t0 <= r.t_s <= t1]
    X = np.array([r.truth[0:3] for r in hist])
    V = np.array([r.truth[6:9] for r in hist])
    legs = np.array([(n, -e) for n, e in CORNERS_NE_M])  # north, east -> x, y (NWU)
    up = X[:, 2] > ALT_M - 0.4  # past the climb
    straight = up & (X[:, 0] > 6.0) & (X[:, 0] < 14.0) & (np.abs(X[:, 1]) < RADIUS_M)
    speed = np.hypot(V[straight, 0], V[straight, 1])
    dev = np.array([_dist_to_legs(p[0:2], legs) for p in X[up]])
    passed = [float(np.min(np.linalg.norm(X[up, 0:2] - c, axis=1))) for c in legs[1:3]]
    at_corner = np.min([np.linalg.norm(X[up, 0:2] - c, axis=1) for c in legs[1:3]], axis=0) < 3.0
    print(f"leg speed {speed.min():.3f}-{speed.max():.3f} m/s (mean {speed.mean():.3f}, {len(speed)} steps); "
          f"distance from the legs: max {dev.max():.3f} m, within 3 m of the corners {dev[at_corner].max():.3f} m; "
          f"corners passed at {passed[0]:.3f}, {passed[1]:.3f} m; peak speed {np.hypot(V[:, 0], V[:, 1]).max():.3f} m/s")
    assert len(speed) > 500 and np.all(np.abs(speed - SPEED_M_S) <= 0.2), (speed.min(), speed.max())
    assert dev.max() <= RADIUS_M and max(passed) <= RADIUS_M
    s = svc.sim.truth.state
    assert np.hypot(s[0], s[1]) < 0.5 and s[2] < 0.05 and not svc.ref.last.armed


def test_mavsdk_mission_with_an_item_not_flown_here_is_refused_unsupported(vehicle):
    port = free_udp_port()
    o = PX4_SITL_ORIGIN
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        async def refuse():
            async with _ground_station(port) as system:
                mission = MissionAsync(system)
                await asyncio.wait_for(mission.set_return_to_launch_after_mission(True), 5)
                await asyncio.wait_for(mission.upload_mission(_plan(o.lat_deg, o.lon_deg)), 20)
                with pytest.raises(MissionError) as e:  # a photo at the third corner: no camera here
                    await asyncio.wait_for(mission.upload_mission(_plan(o.lat_deg, o.lon_deg, camera_on=2)), 20)
                assert e.value.result == MissionResult.UNSUPPORTED
                back = await asyncio.wait_for(mission.download_mission(), 20)  # the accepted one stays
                assert len(back.mission_items) == 4 and await mission.get_return_to_launch_after_mission()
        _run(refuse(), 90)
        uploaded = [c for c in h.commands if type(c).__name__ == "MissionUploaded"]
        assert len(uploaded) == 1 and type(uploaded[0].items[-1]).__name__ == "MissionReturn"
