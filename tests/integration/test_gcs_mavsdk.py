"""MAVSDK-Python 4.x (the real library, its bundled C++ core) against GcsFace + Commander + the
closed-loop model, over loopback UDP, the way a PX4 SITL user connects: udpin://0.0.0.0:PORT."""
from __future__ import annotations

import asyncio
import contextlib
import math

import numpy as np
import pytest

from gcs_harness import Harness, free_udp_port

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.action import ActionError, ActionResult  # noqa: E402
from mavsdk.plugins.mission import MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN  # noqa: E402


async def _first(agen, timeout_s: float, pred=lambda x: True, what: str = "telemetry"):
    """First item of an async generator that satisfies ``pred``, within ``timeout_s``."""
    async def scan():
        async for x in agen:
            if pred(x):
                return x
    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except asyncio.TimeoutError:
        raise AssertionError(f"MAVSDK: no {what} within {timeout_s} s") from None


@contextlib.asynccontextmanager
async def _ground_station(port):
    """A MAVSDK ground station listening on udpin://0.0.0.0:port: yields the first autopilot's System."""
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
        yield await asyncio.wait_for(sdk.first_autopilot(timeout_s=10), 15)


async def _second_health(tel):
    """MAVSDK's first Health is all False before any SYS_STATUS: use the second one after that."""
    seen = []
    return await _first(tel.subscribe_health(), 10, lambda h: seen.append(h) or len(seen) >= 3, "second health")


def _run(coro, timeout_s):
    asyncio.run(asyncio.wait_for(coro, timeout_s))


def test_mavsdk_arms_takes_off_reports_position_and_lands(vehicle):
    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        async def fly():
            async with _ground_station(port) as system:
                tel, act = TelemetryAsync(system), ActionAsync(system)
                health = await _second_health(tel)
                assert health.is_armable and health.is_gyrometer_calibration_ok and health.is_local_position_ok
                assert health.is_global_position_ok and health.is_home_position_ok
                assert await _first(tel.subscribe_flight_mode(), 5) == FlightMode.HOLD

                await asyncio.wait_for(act.set_takeoff_altitude(2.0), 10)  # PARAM_SET MIS_TAKEOFF_ALT
                assert math.isclose(await asyncio.wait_for(act.get_takeoff_altitude(), 10), 2.0)
                await asyncio.wait_for(act.arm(), 10)
                await _first(tel.subscribe_armed(), 5, bool, "armed")
                await asyncio.wait_for(act.takeoff(), 10)
                await _first(tel.subscribe_flight_mode(), 5, lambda m: m == FlightMode.TAKEOFF, "TAKEOFF mode")

                await asyncio.get_running_loop().run_in_executor(
                    None, h.wait_for, lambda t, s, o: s[2] > 1.5, 40, "climb above 1.5 m")
                # MAVSDK's view vs the truth: NED local position and the global one
                pv = await _first(tel.subscribe_position_velocity_ned(), 5)
                _, s, _ = h.snapshot()
                assert abs(-pv.position.down_m - s[2]) < 0.3
                assert abs(pv.position.north_m - s[0]) < 0.3 and abs(pv.position.east_m + s[1]) < 0.3
                pos = await _first(tel.subscribe_position(), 5)
                _, s, _ = h.snapshot()
                assert abs(pos.relative_altitude_m - s[2]) < 0.3
                assert abs(pos.absolute_altitude_m - (PX4_SITL_ORIGIN.alt_m + s[2])) < 0.3
                local = PX4_SITL_ORIGIN.to_local(pos.latitude_deg, pos.longitude_deg, 0.0)
                assert np.hypot(local[0] - s[0], local[1] - s[1]) < 0.3
                assert await _first(tel.subscribe_in_air(), 5)
                _, _, out = h.snapshot()
                assert out.armed and out.reference[2] == pytest.approx(2.0, abs=0.6)

                await asyncio.wait_for(act.land(), 10)
                await _first(tel.subscribe_landed_state(), 5, lambda x: x == LandedState.LANDING, "LANDING")
                await _first(tel.subscribe_armed(), 45, lambda a: not a, "disarm after landing")
                assert await _first(tel.subscribe_landed_state(), 5,
                                    lambda x: x == LandedState.ON_GROUND, "ON_GROUND") == LandedState.ON_GROUND
        _run(fly(), 110)
        _, s, out = h.snapshot()
        assert s[2] < 0.05 and not out.armed
        assert h.face.counters["malformed"] == 0


def test_mavsdk_arm_is_denied_with_reason_without_certificate(vehicle):
    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)], certificate_ok=False) as h:
        async def refuse():
            async with _ground_station(port) as system:
                tel, act = TelemetryAsync(system), ActionAsync(system)
                health = await _second_health(tel)
                assert health.is_gyrometer_calibration_ok and not health.is_armable
                texts = asyncio.ensure_future(_first(tel.subscribe_status_text(), 15,
                                                     lambda st: "certificate" in st.text, "denial STATUSTEXT"))
                await asyncio.sleep(0.5)  # let the subscription register before the text is sent
                for _ in range(3):  # each denial sends the text again, should the first one beat the subscription
                    with pytest.raises(ActionError) as e:
                        await asyncio.wait_for(act.arm(), 10)
                    assert e.value.result == ActionResult.COMMAND_DENIED
                    await asyncio.wait([texts], timeout=2)
                    if texts.done():
                        break
                assert "arming denied" in (await texts).text
                assert not await _first(tel.subscribe_armed(), 5)
        _run(refuse(), 60)
        assert not h.snapshot()[2].armed


def test_mavsdk_mission_upload_reaches_commander_and_downloads_back(vehicle):
    port = free_udp_port()
    o = PX4_SITL_ORIGIN
    # 10 m north at 3 m, then 5 m east at 4 m (relative altitudes), 2 m/s
    lat1 = o.lat_deg + math.degrees(10.0 / 6371008.8)
    lon2 = o.lon_deg + math.degrees(5.0 / (6371008.8 * math.cos(math.radians(o.lat_deg))))
    items = [MissionItem(lat1, o.lon_deg, 3.0, 2.0, True, float("nan"), float("nan"), MissionItem.CameraAction.NONE,
                         float("nan"), 1.0, 1.0, float("nan"), float("nan"), MissionItem.VehicleAction.NONE),
             MissionItem(lat1, lon2, 4.0, 2.0, False, float("nan"), float("nan"), MissionItem.CameraAction.NONE,
                         float("nan"), 1.0, 1.0, float("nan"), float("nan"), MissionItem.VehicleAction.NONE)]
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        async def roundtrip():
            async with _ground_station(port) as system:
                mission = MissionAsync(system)
                await asyncio.wait_for(mission.upload_mission(MissionPlan(items)), 20)
                back = await asyncio.wait_for(mission.download_mission(), 20)
                got = back.mission_items
                assert len(got) == 2
                for a, b in zip(items, got):
                    assert a.latitude_deg == pytest.approx(b.latitude_deg, abs=1e-7)
                    assert a.longitude_deg == pytest.approx(b.longitude_deg, abs=1e-7)
                    assert a.relative_altitude_m == pytest.approx(b.relative_altitude_m, abs=1e-3)
                    assert b.speed_m_s == pytest.approx(2.0)
                # start it: MAVSDK switches to AUTO.MISSION; progress comes from MISSION_CURRENT
                tel, act = TelemetryAsync(system), ActionAsync(system)
                await _second_health(tel)
                await asyncio.wait_for(act.arm(), 10)
                await asyncio.wait_for(mission.start_mission(), 10)
                await _first(tel.subscribe_flight_mode(), 5, lambda m: m == FlightMode.MISSION, "MISSION mode")
                progress = await _first(mission.subscribe_mission_progress(), 5, lambda p: p.total == 2, "progress")
                assert progress.current == 0
        _run(roundtrip(), 60)
        uploaded = [c for c in h.commands if type(c).__name__ == "MissionUploaded"]
        assert len(uploaded) == 1
        wp = np.array(uploaded[0].waypoints_m)
        np.testing.assert_allclose(wp, [[10.0, 0.0, 3.0], [10.0, -5.0, 4.0]], atol=0.01)
        assert uploaded[0].speed_m_s == pytest.approx(2.0)
        _, _, out = h.snapshot()
        assert out.mission_count > 0 and out.mode == "MISSION" and out.armed


def test_mavsdk_offboard_position_setpoints_drive_the_reference(vehicle):
    from mavsdk.asyncio.plugins.offboard import OffboardAsync
    from mavsdk.plugins.offboard import PositionNedYaw

    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        async def offboard():
            async with _ground_station(port) as system:
                tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
                await _second_health(tel)
                await asyncio.wait_for(act.arm(), 10)
                await asyncio.wait_for(off.set_position_ned(PositionNedYaw(0.5, -0.25, -1.5, 30.0)), 5)
                await asyncio.wait_for(off.start(), 10)
                await _first(tel.subscribe_flight_mode(), 5, lambda m: m == FlightMode.OFFBOARD, "OFFBOARD mode")
                _, _, out = await asyncio.get_running_loop().run_in_executor(
                    None, h.wait_for, lambda t, s, o: o.mode == "OFFBOARD" and s[2] > 0.05, 10, "offboard climb")
                # NED (0.5, -0.25, -1.5), yaw 30 deg  ->  NWU (0.5, 0.25, 1.5), psi -30 deg
                np.testing.assert_allclose(out.reference[[0, 1, 2]], [0.5, 0.25, 1.5], atol=1e-6)
                assert out.reference[5] == pytest.approx(-math.radians(30.0), abs=1e-6)
                await asyncio.wait_for(off.stop(), 10)  # MAVSDK switches to HOLD
                await _first(tel.subscribe_flight_mode(), 5, lambda m: m == FlightMode.HOLD, "HOLD after stop")
        _run(offboard(), 60)
        assert h.face.counters["unsupported:setpoint (only LOCAL_NED positions)"] == 0
        print(sorted(h.face.counters.items()))
