"""The real thing end to end: MAVSDK-Python 4.x on udpin://0.0.0.0:PORT flies the flight service
(INS EKF on HIL_SENSOR/HIL_GPS, the shipped certificate and policy, the monitor) against the
built-in SITL over loopback UDP, through the GCS face and the commander."""
from __future__ import annotations

import asyncio
import math
import socket
import threading

import pytest

from rossgc_mav.core import paths
from rossgc_mav.artifacts.flight_setup import default_vehicle, load_setup
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.reference import CommandedReference
from rossgc_mav.links.px4 import Px4Link
from sim.px4_sim import Px4Sim

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.telemetry import LandedState  # noqa: E402
from test_gcs_mavsdk import _first  # noqa: E402  (one "first matching telemetry item" helper)


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def flying_service():
    cert = str(paths.CERTIFICATES / "iris.json")
    setup = load_setup(default_vehicle(cert), cert, str(paths.POLICIES / "iris.npz"))
    sim_port, api_port = _free_port(), _free_port()
    sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", sim_port), lockstep=True, seed=0)
    sim.start_thread()
    link = Px4Link(f"udpout:127.0.0.1:{sim_port}", lockstep=True)
    n, e, _ = sim.sensors.earth_field_ned
    face = GcsFace(targets=(("127.0.0.1", api_port),))
    stack = build_stack(setup, link, gcs=lambda arming: CommandedReference(face, arming, certificate_ok=True),
                        mag_declination_rad=math.atan2(e, n), announce=face.announce)
    ref = stack.commanded
    stop = threading.Event()
    service = threading.Thread(target=lambda: stack.service.run(wall_timeout_s=120, stop=stop), daemon=True)
    service.start()
    yield sim, ref, api_port
    stop.set()
    service.join(10)
    ref.close()
    link.close()
    sim.close()


def test_mavsdk_flies_the_service_on_the_builtin_sitl(flying_service):
    sim, ref, port = flying_service

    async def fly():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await sdk.add_any_connection(f"udpin://0.0.0.0:{port}")
            system = await asyncio.wait_for(sdk.first_autopilot(timeout_s=15), 20)
            tel, act = TelemetryAsync(system), ActionAsync(system)
            seen = []
            health = await _first(tel.subscribe_health(), 30, lambda h: seen.append(h) or (
                len(seen) >= 3 and h.is_armable), "armable health (estimator converged)")
            assert health.is_local_position_ok and health.is_global_position_ok
            await asyncio.wait_for(act.set_takeoff_altitude(2.0), 10)
            await asyncio.wait_for(act.arm(), 10)
            await _first(tel.subscribe_armed(), 5, bool, "armed")
            await asyncio.wait_for(act.takeoff(), 10)

            async def truth_above(z, timeout_s):
                for _ in range(int(timeout_s * 10)):
                    if sim.truth.state[2] > z:
                        return
                    await asyncio.sleep(0.1)
                raise AssertionError(f"SITL truth never above {z} m (z = {sim.truth.state[2]:.2f})")

            await truth_above(1.8, 60)
            for _ in range(5):  # MAVSDK's position against the SITL truth (NED vs paper NWU z up)
                pv = await _first(tel.subscribe_position_velocity_ned(), 5)
                s = sim.truth.state
                assert abs(-pv.position.down_m - s[2]) < 0.3
                assert abs(pv.position.north_m - s[0]) < 0.3 and abs(pv.position.east_m + s[1]) < 0.3
                await asyncio.sleep(0.2)
            await asyncio.wait_for(act.land(), 10)
            await _first(tel.subscribe_landed_state(), 90, lambda x: x == LandedState.ON_GROUND, "on ground")
            await _first(tel.subscribe_armed(), 30, lambda a: not a, "auto-disarm")
            assert sim.truth.state[2] < 0.1

    asyncio.run(asyncio.wait_for(fly(), 200))
    assert ref.last is not None and not ref.last.armed


def test_serve_gcs_refuses_bad_targets(capsys):
    from rossgc_mav.apps.cli import main
    assert main(["serve", "--gcs", "--gcs-targets", "localhost", "--duration", "1"]) == 2
    assert "--gcs-targets" in capsys.readouterr().err


def test_serve_signing_key_is_checked(tmp_path, capsys):
    from rossgc_mav.apps.cli import main
    bad = tmp_path / "fleet.key"
    bad.write_text("not a key")
    assert main(["serve", "--gcs", "--signing-key", str(bad), "--duration", "1"]) == 2
    assert "fleet.key" in capsys.readouterr().err
    assert main(["serve", "--signing-key", str(bad), "--duration", "1"]) == 2  # signing needs --gcs
