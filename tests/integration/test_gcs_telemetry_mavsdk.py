"""MAVSDK-Python 4.x reads the telemetry PX4 SITL gives it: rate setters that succeed, a sensible
battery, odometry, GPS fix and origin, a long STATUSTEXT whole; against the in-process test vehicle
(gcs_harness) and against the real service on the built-in SITL, with a pymavlink ground station
beside MAVSDK counting the service's sequence numbers as QGroundControl does.

Waits on the SITL run on its clock; the wall clock only guards a hang (and sets the pymavlink
station's collection window, which no assertion times)."""
from __future__ import annotations

import asyncio
import math
import queue
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from gcs_harness import Harness, free_udp_port
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.telemetry import FixType  # noqa: E402
from test_gcs_mavsdk import _first, _ground_station, _run, _second_health  # noqa: E402
from test_gcs_service_mavsdk import _connected, flying_service  # noqa: E402
from test_gcs_telemetry_link import RawPeer, kind, seq  # noqa: E402

_FIXTURES = (flying_service,)  # the real service on the SITL (test_gcs_service_mavsdk), used by name below
LONG_TEXT = "".join(f"{i:03d}," for i in range(30))  # 120 characters


class _AnnouncingHarness(Harness):
    """The GCS-test vehicle; texts the test queues are announced from the vehicle's own loop (the
    face is used from one thread only)."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.to_announce: queue.SimpleQueue = queue.SimpleQueue()

    def _step(self):
        while not self.to_announce.empty():
            self.face.announce(*self.to_announce.get())
        super()._step()


async def _rates_battery_odometry_gps(tel, truth_ned):
    """The checks both vehicles pass; ``truth_ned()`` is the true position (north, east, down) [m]."""
    for set_rate, hz in ((tel.set_rate_odometry, 20.0), (tel.set_rate_battery, 1.0),
                         (tel.set_rate_altitude, 2.0), (tel.set_rate_gps_info, 2.0)):
        await asyncio.wait_for(set_rate(hz), 10)  # TelemetryError unless the vehicle acked SUCCESS
    bat = await _first(tel.subscribe_battery(), 10, what="battery")
    assert 14.8 <= bat.voltage_v <= 16.8 and 0.0 <= bat.remaining_percent <= 100.0, bat  # 4S
    assert bat.current_battery_a >= 0.0
    odo = await _first(tel.subscribe_odometry(), 5, what="odometry")
    n, e, d = truth_ned()
    assert abs(odo.position_body.x_m - n) < 0.3 and abs(odo.position_body.y_m - e) < 0.3
    assert abs(odo.position_body.z_m - d) < 0.3
    assert math.isclose(math.hypot(odo.q.w, math.hypot(odo.q.x, math.hypot(odo.q.y, odo.q.z))), 1.0, abs_tol=1e-3)
    gps = await _first(tel.subscribe_gps_info(), 5, what="GPS info")
    assert gps.fix_type == FixType.FIX_3D
    origin = await asyncio.wait_for(tel.get_gps_global_origin(), 10)  # REQUEST_MESSAGE 49
    assert abs(origin.latitude_deg - PX4_SITL_ORIGIN.lat_deg) < 1e-6
    assert abs(origin.longitude_deg - PX4_SITL_ORIGIN.lon_deg) < 1e-6
    assert abs(origin.altitude_m - PX4_SITL_ORIGIN.alt_m) < 0.01


def test_mavsdk_rate_setters_battery_odometry_gps_and_a_long_statustext(vehicle):
    port = free_udp_port()
    with _AnnouncingHarness(vehicle, targets=[("127.0.0.1", port)]) as h:
        def truth_ned():
            _, s, _ = h.snapshot()
            return s[0], -s[1], -s[2]

        async def check():
            async with _ground_station(port) as system:
                tel = TelemetryAsync(system)
                await _second_health(tel)
                await _rates_battery_odometry_gps(tel, truth_ned)
                # ODOMETRY at the 20 Hz asked for (the harness's face runs on the wall clock)
                count, end = 0, time.monotonic() + 2.0
                async for _ in tel.subscribe_odometry():
                    count += 1
                    if time.monotonic() > end:
                        break
                assert 24 <= count <= 56, count
                # a 120-character reason arrives whole (MAVLink 2 STATUSTEXT chunks, joined by MAVSDK)
                text = asyncio.ensure_future(_first(tel.subscribe_status_text(), 10,
                                                    lambda st: st.text.startswith("000,"), "long STATUSTEXT"))
                await asyncio.sleep(0.5)  # let the subscription register
                h.to_announce.put((LONG_TEXT, mav.MAV_SEVERITY_WARNING))
                assert (await text).text == LONG_TEXT

        _run(check(), 90)
        c = h.face.counters
        assert c["interval:ODOMETRY=50000us"] == 1 and c["interval:BATTERY_STATUS=1000000us"] == 1
        assert c["request:GPS_GLOBAL_ORIGIN"] >= 1 and c["malformed"] == 0


def test_service_on_the_sitl_sends_px4_telemetry_with_per_link_sequence_numbers(flying_service):
    svc = flying_service

    def truth_ned():
        s = svc.sim.truth.state
        return s[0], -s[1], -s[2]

    async def check():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            tel, _ = await _connected(sdk, svc)
            await _rates_battery_odometry_gps(tel, truth_ned)

    asyncio.run(asyncio.wait_for(check(), 180))

    # a second ground station, pymavlink, beside MAVSDK: what QGroundControl sends on connect
    peer = RawPeer()
    peer.face_addr = svc.ref.face.address
    try:
        peer.send(peer.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE))
        peer.command(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)
        peer.command(mav.MAV_CMD_GET_MESSAGE_INTERVAL, mav.MAVLINK_MSG_ID_ODOMETRY)
        wall_end = time.monotonic() + 30.0  # hang guard
        while len(peer.frames) < 300 or not any(kind(m) == "MESSAGE_INTERVAL" for m in peer.frames):
            assert time.monotonic() < wall_end and svc.alive(), f"{len(peer.frames)} frames from the service"
            peer.read()
            time.sleep(0.005)
    finally:
        peer.close()
    numbers = [seq(m) for m in peer.frames]
    assert numbers[0] == 0 and {(y - x) % 256 for x, y in zip(numbers, numbers[1:])} == {1}
    pv = next(m for m in peer.frames if kind(m) == "PROTOCOL_VERSION")
    assert (pv["version"], pv["max"]) == (200, 200)
    interval = next(m for m in peer.frames if kind(m) == "MESSAGE_INTERVAL")
    assert (interval.message_id, interval.interval_us) == (mav.MAVLINK_MSG_ID_ODOMETRY, 50000)  # MAVSDK's 20 Hz
    kinds = {kind(m) for m in peer.frames}
    assert {"GPS_RAW_INT", "ODOMETRY", "BATTERY_STATUS", "ALTITUDE", "SYS_STATUS"} <= kinds, kinds
