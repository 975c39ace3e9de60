"""The low-battery failsafe end to end, as a PX4 user tries it: MAVSDK-Python 4.x sets COM_LOW_BAT_ACT
to 3 (return at critical, land at emergency) with its param plugin, takes off and flies 2 m north on a
small simulated pack; the pack's LOW, CRITICAL and EMERGENCY levels arrive as STATUSTEXTs, the
vehicle returns (RTL), lands and disarms, MAVSDK's battery telemetry falls all the way, and arming is
refused afterwards (PX4's battery prearm check). The real service (INS on HIL_SENSOR/HIL_GPS, the
shipped certificate and policy, the failsafe) against the built-in SITL over loopback UDP in lockstep.

The pack: 100 mAh with LOW / CRITICAL / EMERGENCY at 50 / 30 / 10 % (PX4's 15 / 7 / 5 % leave 0.4 s of
hover between CRITICAL and EMERGENCY on a pack this small: the return would be cut short at once). In
hover it drains about 3.2 %/s. Waits run on the SITL's clock; the wall clock only guards a hang."""
from __future__ import annotations

import asyncio
import math
import threading

import numpy as np
import pytest

from rossgc_mav.core import paths
from rossgc_mav.artifacts.flight_setup import default_vehicle, load_setup
from rossgc_mav.flight.failsafe.policy import FailsafeConfig
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.gcs.battery import BatteryParams
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.param_table import vehicle_table
from rossgc_mav.links.px4 import Px4Link
from sim.px4_sim import Px4Sim

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.plugins.action import ActionError, ActionResult  # noqa: E402
from test_gcs_mavsdk import _first  # noqa: E402
from test_gcs_service_mavsdk import (_RecordingReference, _connected, _free_port, _land_and_disarm,  # noqa: E402
                                     _take_off, _until)

PACK = BatteryParams(capacity_mah=100.0, low_thr=0.5, crit_thr=0.3, emergen_thr=0.1)


@pytest.fixture
def small_pack_service():
    """The ideal SITL and the GCS-mode service in a thread, its face on the small PACK; what the
    harness of test_gcs_service_mavsdk.py reads (sim, ref, loop, port, alive) and the face."""
    from types import SimpleNamespace

    cert = str(paths.CERTIFICATES / "iris.json")
    setup = load_setup(default_vehicle(cert), cert, str(paths.POLICIES / "iris.npz"))
    api_port = _free_port()
    sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", 0), lockstep=True, seed=0)
    sim.start_thread()
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", lockstep=True)
    n, e, _ = sim.sensors.earth_field_ned
    face = GcsFace(targets=(("127.0.0.1", api_port),), battery=PACK, params=vehicle_table(battery=PACK))
    stack = build_stack(setup, link, gcs=lambda arming: _RecordingReference(face, arming, certificate_ok=True),
                        mag_declination_rad=math.atan2(e, n), announce=face.announce, failsafe=FailsafeConfig(),
                        keep_history=True, truth=lambda: sim.truth.state)
    stop = threading.Event()
    service = threading.Thread(target=lambda: stack.service.run(wall_timeout_s=300, stop=stop), daemon=True)
    service.start()
    yield SimpleNamespace(sim=sim, ref=stack.commanded, loop=stack.loop, port=api_port, alive=service.is_alive,
                          face=face)
    stop.set()
    service.join(10)
    stack.commanded.close()
    link.close()
    sim.close()


def test_mavsdk_com_low_bat_act_3_returns_at_critical_lands_disarms_and_arming_is_refused(small_pack_service):
    svc = small_pack_service
    texts, percents = [], []  # STATUSTEXTs; (STATUSTEXTs so far, MAVSDK remaining [%]): both in arrival order
    out = {}

    async def fly():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            tel, act = await _connected(sdk, svc)
            system = await sdk.first_autopilot(timeout_s=5)
            params = ParamAsync(system)
            await asyncio.wait_for(params.set_param_int("COM_LOW_BAT_ACT", 3), 10)
            assert await asyncio.wait_for(params.get_param_int("COM_LOW_BAT_ACT"), 10) == 3
            assert await asyncio.wait_for(params.get_param_float("BAT1_CAPACITY"), 10) == 100.0

            async def record():
                async for st in tel.subscribe_status_text():
                    texts.append(st.text)

            async def battery():
                async for b in tel.subscribe_battery():
                    percents.append((len(texts), b.remaining_percent))

            watchers = [asyncio.ensure_future(record()), asyncio.ensure_future(battery())]
            await asyncio.sleep(0.3)  # let the subscriptions register
            await _take_off(svc, tel, act, 2.0)
            here = await _first(tel.subscribe_position(), 5)
            north = here.latitude_deg + math.degrees(2.0 / 6371008.8)
            await asyncio.wait_for(act.goto_location(north, here.longitude_deg, here.absolute_altitude_m, 0.0), 10)
            await _until(svc, lambda: svc.ref.last.mode == "RTL", 40, "the battery failsafe's RTL")
            out["north_at_rtl_m"] = svc.sim.truth.state[0]
            await _until(svc, lambda: svc.ref.last.mode == "LAND", 20, "back above home, landing")
            out["touchdown_s"], out["disarm_s"] = await _land_and_disarm(svc, tel, 30.0)
            await asyncio.sleep(0.5)  # the last texts and battery readings
            with pytest.raises(ActionError) as e:  # a critical pack: PX4's prearm check refuses arming
                await asyncio.wait_for(act.arm(), 10)
            assert e.value.result == ActionResult.COMMAND_DENIED
            health = await _first(tel.subscribe_health(), 5)
            assert not health.is_armable
            await asyncio.sleep(0.3)
            for w in watchers:
                w.cancel()

    asyncio.run(asyncio.wait_for(fly(), 120))
    decided = {d.level: d for d in svc.face.battery_decisions}
    assert list(decided) == ["LOW", "CRITICAL", "EMERGENCY"], decided
    t_crit = decided["CRITICAL"].time_s
    t_rtl = next(t for t, _, mode, _ in svc.ref.steps if mode == "RTL")
    t_land = next(t for t, _, mode, _ in svc.ref.steps if t > t_rtl and mode == "LAND")
    print(f"\nCRITICAL at {t_crit:.2f} s; RTL {t_rtl - t_crit:.3f} s later, {out['north_at_rtl_m']:.2f} m north; "
          f"LAND {t_land - t_crit:.2f} s, touchdown {out['touchdown_s'] - t_crit:.2f} s, disarmed "
          f"{out['disarm_s'] - t_crit:.2f} s after CRITICAL; EMERGENCY at {decided['EMERGENCY'].time_s - t_crit:.2f} s "
          f"(mode then {next(m for t, _, m, _ in svc.ref.steps if t >= decided['EMERGENCY'].time_s)})")
    shown = {}  # MAVSDK's last remaining [%] before each level's STATUSTEXT arrived
    for i, text in enumerate(texts):
        level = next((d.level for d in decided.values() if d.text == text), None)
        if level is not None:
            shown[level] = next((p for n, p in reversed(percents) if n <= i), None)
    print("MAVSDK remaining % shown when each level's text arrived:", shown)
    assert 0.0 < t_rtl - t_crit < 0.1  # the next step or the one after: the order goes with the next poll
    assert out["north_at_rtl_m"] > 1.0  # it had gone north, and came back
    s = svc.sim.truth.state
    assert np.hypot(s[0], s[1]) < 0.5 and s[2] < 0.05 and not svc.ref.last.armed
    for want in ("Low battery level! Return advised", "Critical battery level! Returning",
                 "Emergency battery level! Landing", "arming denied: battery"):
        assert any(want in t for t in texts), (want, texts)
    pct = [p for _, p in percents]
    assert pct[0] >= 55.0 and pct[-1] <= 15.0, pct  # MAVSDK's percent, 0-100
    assert all(b <= a + 1e-6 for a, b in zip(pct, pct[1:])), pct  # it only falls
