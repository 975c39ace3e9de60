"""Geofence end to end: MAVSDK-Python 4.1's geofence plugin uploads an inclusion polygon to the real
flight service (INS EKF, the shipped certificate and policy, the failsafe) against the built-in SITL in
lockstep (the harness of test_gcs_service_mavsdk), downloads it back, is refused a goto outside it, and
flies out of it in OFFBOARD at 2 m/s north: GF_ACTION's default (2) holds, announced; back inside, with
GF_ACTION 3 set over MAVLink, the next breach returns, lands and disarms. Measured on the SITL truth: how
far past the fence the vehicle went. Rally points round-trip through MAVSDK's mission_raw on the
in-process test vehicle (gcs_harness). Waits run on the SITL's clock."""
from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.geofence import GeofenceAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.plugins.action import ActionError  # noqa: E402
from mavsdk.plugins.geofence import FenceType, GeofenceData, Point, Polygon  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem  # noqa: E402
from mavsdk.plugins.offboard import VelocityNedYaw  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN  # noqa: E402

import test_gcs_service_mavsdk as service_harness  # noqa: E402
from gcs_harness import Harness, free_udp_port  # noqa: E402
from test_gcs_mavsdk import _first, _ground_station, _run  # noqa: E402
from test_gcs_service_mavsdk import _connected, _land_and_disarm, _take_off, _until  # noqa: E402

flying_service = service_harness.flying_service  # the SITL and the service in a thread (a pytest fixture)

EARTH_R_M = 6371008.8
NORTH_EDGE_M = 8.0  # the fence's north edge, from home
FENCE_NE_M = [(-15.0, -15.0), (NORTH_EDGE_M, -15.0), (NORTH_EDGE_M, 15.0), (-15.0, 15.0)]  # north, east of home
SPEED_M_S = 2.0


def _latlon(home, n_m: float, e_m: float) -> tuple[float, float]:
    return (home.latitude_deg + math.degrees(n_m / EARTH_R_M),
            home.longitude_deg + math.degrees(e_m / (EARTH_R_M * math.cos(math.radians(home.latitude_deg)))))


async def _out_north(svc, off, mode: str) -> tuple[float, float]:
    """OFFBOARD north at SPEED_M_S until the commander leaves it for ``mode``; (SITL time [s] of that step,
    the truth's north [m] then)."""
    await asyncio.wait_for(off.set_velocity_ned(VelocityNedYaw(SPEED_M_S, 0.0, 0.0, 0.0)), 5)
    t0 = svc.sim.truth.time_s
    await asyncio.wait_for(off.start(), 10)

    def first(after: float, m: str):  # the recorded steps, not ref.last (set before its step is appended)
        return next((t for t, _, mode_, _ in list(svc.ref.steps) if t > after and mode_ == m), None)
    await _until(svc, lambda: first(t0, "OFFBOARD") is not None, 5, "OFFBOARD")
    await _until(svc, lambda: first(first(t0, "OFFBOARD"), mode) is not None, 20, f"the breach's {mode}")
    t = first(first(t0, "OFFBOARD"), mode)
    # the loop's history gets that step's record after the reference has recorded it
    await _until(svc, lambda: any(r.t_s >= t for r in list(svc.loop.history)), 5, "the step's record")
    return t, float(next(r.truth[0] for r in list(svc.loop.history) if r.t_s >= t))


def _north_after(svc, t0: float) -> np.ndarray:
    """The truth's north [m] of every step from t0 [s] on."""
    return np.array([r.truth[0] for r in list(svc.loop.history) if r.t_s >= t0])


@pytest.mark.parametrize("flying_service", ["ideal", "realistic"], indirect=True)  # realistic: delay, lag, GPS delay, wind
def test_mavsdk_geofence_round_trips_refuses_a_goto_outside_holds_then_returns_on_breach(flying_service):
    svc = flying_service
    texts, types, measured = [], {}, {}

    async def fly():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            tel, act = await _connected(sdk, svc)
            system = await sdk.first_autopilot(timeout_s=5)
            fence, off, param = GeofenceAsync(system), OffboardAsync(system), ParamAsync(system)

            async def listen():
                async for s in tel.subscribe_status_text():
                    texts.append(s.text)
                    types[s.text] = s.type.name
            listener = asyncio.ensure_future(listen())
            home = await _first(tel.subscribe_position(), 5)
            points = [Point(*_latlon(home, n, e)) for n, e in FENCE_NE_M]
            await asyncio.wait_for(fence.upload_geofence(GeofenceData([Polygon(points, FenceType.INCLUSION)], [])), 20)
            back = await asyncio.wait_for(fence.download_geofence(), 20)
            assert len(back.polygons) == 1 and not back.circles and back.polygons[0].fence_type == FenceType.INCLUSION
            got = [(p.latitude_deg, p.longitude_deg) for p in back.polygons[0].points]
            np.testing.assert_allclose(got, [(p.latitude_deg, p.longitude_deg) for p in points], atol=2e-7)
            assert await asyncio.wait_for(param.get_param_int("GF_ACTION"), 5) == 2  # PX4's default: hold

            await _take_off(svc, tel, act, 2.0)
            await _until(svc, lambda: svc.ref.last.mode == "HOLD", 10, "takeoff complete")
            with pytest.raises(ActionError):  # DO_REPOSITION outside: denied
                await asyncio.wait_for(act.goto_location(*_latlon(home, 20.0, 0.0), home.absolute_altitude_m + 2, 0), 10)
            assert svc.ref.last.mode == "HOLD" and svc.sim.truth.state[0] < 1.0

            # out of it: held, announced, once
            t_hold, x_hold = await _out_north(svc, off, "HOLD")
            await _until(svc, lambda: svc.sim.truth.time_s > t_hold + 4.0, 10, "4 s of hold")
            x = _north_after(svc, t_hold)
            measured["hold"] = (x_hold, float(x.max()), float(x[-1]))
            await asyncio.wait_for(off.stop(), 10)

            # back inside (a goto inside is accepted), then GF_ACTION 3: the next breach returns and lands
            await asyncio.wait_for(param.set_param_int("GF_ACTION", 3), 10)
            await asyncio.wait_for(act.goto_location(*_latlon(home, 3.0, 0.0), home.absolute_altitude_m + 2, 0), 10)
            await _until(svc, lambda: svc.sim.truth.state[0] < 4.0, 20, "back inside")
            t_in = svc.sim.truth.time_s
            await _until(svc, lambda: svc.sim.truth.time_s > t_in + 1.5, 5, "the breach action re-armed")
            t_rtl, x_rtl = await _out_north(svc, off, "RTL")
            await _land_and_disarm(svc, tel, 60.0)
            measured["rtl"] = (x_rtl, float(_north_after(svc, t_rtl).max()))
            for _ in range(20):  # the last STATUSTEXT may still be on its way
                if sum("geofence breached" in t for t in texts) >= 2:
                    break
                await asyncio.sleep(0.1)
            listener.cancel()

    asyncio.run(asyncio.wait_for(fly(), 300))
    (x_hold, x_max, x_end), (x_rtl, x_rtl_max) = measured["hold"], measured["rtl"]
    print(f"hold: breach seen at {x_hold - NORTH_EDGE_M:.3f} m past the fence, farthest {x_max - NORTH_EDGE_M:.3f} m, "
          f"held at {x_end - NORTH_EDGE_M:.3f} m; RTL: breach at {x_rtl - NORTH_EDGE_M:.3f} m, farthest "
          f"{x_rtl_max - NORTH_EDGE_M:.3f} m")
    breached = [t for t in texts if "geofence breached" in t]
    assert len(breached) == 2 and breached[0].endswith("; holding") and breached[1].endswith("; RTL"), texts
    assert {types[t] for t in breached} == {"CRITICAL"}  # as PX4's mavlink_log_critical: shown at once
    assert NORTH_EDGE_M - 0.5 < x_hold and x_max < NORTH_EDGE_M + 2.0 and abs(x_end - x_max) < 1.0
    assert x_rtl_max < NORTH_EDGE_M + 2.0
    s = svc.sim.truth.state
    assert np.hypot(s[0], s[1]) < 0.5 and s[2] < 0.05 and not svc.ref.last.armed


def test_mavsdk_rally_points_and_a_geofence_round_trip_through_mission_raw(vehicle):
    port = free_udp_port()
    o = PX4_SITL_ORIGIN
    rally = [MissionItem(k, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_RALLY_POINT, 0, 1, 0.0, 0.0, 0.0,
                         0.0, round((o.lat_deg + 1e-4 * (k + 1)) * 1e7), round(o.lon_deg * 1e7), 15.0 + k,
                         mav.MAV_MISSION_TYPE_RALLY) for k in range(2)]
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        async def round_trip():
            async with _ground_station(port) as system:
                raw = MissionRawAsync(system)
                await asyncio.wait_for(raw.upload_rally_points(rally), 20)
                back = await asyncio.wait_for(raw.download_rallypoints(), 20)
                assert [(i.x, i.y, i.z, i.command, i.frame) for i in back] == \
                    [(i.x, i.y, i.z, i.command, i.frame) for i in rally]
                circle = MissionItem(0, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0, 1, 30.0,
                                     0.0, 0.0, 0.0, round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), 0.0,
                                     mav.MAV_MISSION_TYPE_FENCE)
                await asyncio.wait_for(raw.upload_geofence([circle]), 20)
                fence = await asyncio.wait_for(raw.download_geofence(), 20)
                assert [(i.command, i.param1, i.x, i.y) for i in fence] == [(circle.command, 30.0, circle.x, circle.y)]
        _run(round_trip(), 90)
        fences = [c for c in h.commands if type(c).__name__ == "FenceUploaded"]
        assert len(fences) == 1 and fences[0].fence.circles[0].radius_m == 30.0
        assert not any("Rally" in type(c).__name__ for c in h.commands)  # rally points are kept, not flown
