"""MAVSDK-Python 4.x (the real library) and the parameters, against GcsFace + Commander + the
closed-loop model (tests/integration/gcs_harness.py): the return altitude through the Action plugin
(RTL_RETURN_ALT) and the RTL then climbing to it, the whole table through the Param plugin (INT32
decoded bytewise, as MAVSDK does from a PX4 autopilot), and refusals reported as MAVSDK's own results
at once instead of a timeout."""
from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from gcs_harness import Harness, free_udp_port

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.param import ParamError, ParamResult  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402
from test_gcs_mavsdk import _first, _ground_station, _run, _second_health  # noqa: E402

from rossgc_mav.gcs.param_table import vehicle_table  # noqa: E402


def test_mavsdk_reads_the_whole_table_and_sees_int32_bytewise(vehicle):
    port = free_udp_port()
    table = vehicle_table()
    with Harness(vehicle, targets=[("127.0.0.1", port)]):
        async def read():
            async with _ground_station(port) as system:
                param = ParamAsync(system)
                every = await asyncio.wait_for(param.get_all_params(), 20)
                ints = {p.name: p.value for p in every.int_params}
                floats = {p.name: p.value for p in every.float_params}
                assert len(ints) + len(floats) == len(table) >= 40
                assert set(ints) == {n for n in table.names if table.definition(n).type == "INT32"}
                assert ints["MAV_SYS_ID"] == 1 and ints["SYS_AUTOSTART"] == 4001 and ints["NAV_DLL_ACT"] == 2
                assert ints["CBRK_SUPPLY_CHK"] == 894281
                assert floats["RTL_RETURN_ALT"] == 1.0 and floats["MPC_XY_CRUISE"] == 1.0
                assert await asyncio.wait_for(param.get_param_int("COM_DL_LOSS_T"), 10) == 5
                with pytest.raises(ParamError) as e:  # the type is checked on MAVSDK's side
                    await asyncio.wait_for(param.get_param_float("MAV_SYS_ID"), 10)
                assert e.value.result == ParamResult.WRONG_TYPE
        _run(read(), 60)


def test_mavsdk_refusals_are_its_own_results_at_once_not_timeouts(vehicle):
    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        async def refuse():
            async with _ground_station(port) as system:
                param = ParamAsync(system)
                cases = [(param.set_param_float, "RTL_RETURN_ALT", 500.0, ParamResult.VALUE_OUT_OF_RANGE),
                         (param.set_param_int, "NAV_DLL_ACT", 3, ParamResult.READ_ONLY),
                         (param.set_param_int, "RTL_RETURN_ALT", 5, ParamResult.TYPE_MISMATCH),
                         (param.set_param_float, "NO_SUCH_PARAM", 1.0, ParamResult.DOES_NOT_EXIST)]
                for setter, name, value, result in cases:
                    t0 = time.monotonic()
                    with pytest.raises(ParamError) as e:
                        await asyncio.wait_for(setter(name, value), 10)
                    assert e.value.result == result, (name, e.value)
                    assert time.monotonic() - t0 < 1.5, name  # answered, not MAVSDK's 3 s timeout
                assert await asyncio.wait_for(param.get_param_float("RTL_RETURN_ALT"), 10) == 1.0
                assert await asyncio.wait_for(param.get_param_int("NAV_DLL_ACT"), 10) == 2
        _run(refuse(), 60)
        assert h.commander.config.rtl_return_alt_m == 1.0


def test_mavsdk_sets_the_return_altitude_and_the_rtl_climbs_to_it(vehicle):
    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        async def fly():
            async with _ground_station(port) as system:
                tel, act = TelemetryAsync(system), ActionAsync(system)
                assert (await _second_health(tel)).is_armable
                assert await asyncio.wait_for(act.get_return_to_launch_altitude(), 10) == 1.0
                await asyncio.wait_for(act.set_return_to_launch_altitude(4.0), 10)  # PARAM_SET RTL_RETURN_ALT
                assert await asyncio.wait_for(act.get_return_to_launch_altitude(), 10) == 4.0
                assert h.commander.config.rtl_return_alt_m == 4.0
                await asyncio.wait_for(act.set_takeoff_altitude(2.0), 10)
                await asyncio.wait_for(act.arm(), 10)
                await asyncio.wait_for(act.takeoff(), 10)
                loop = asyncio.get_running_loop()
                await loop.run_in_executor(None, h.wait_for, lambda t, s, o: o.mode == "HOLD" and s[2] > 1.8, 30,
                                           "takeoff to 2 m")
                await asyncio.wait_for(act.return_to_launch(), 10)
                await _first(tel.subscribe_flight_mode(), 5, lambda m: m == FlightMode.RETURN_TO_LAUNCH, "RTL mode")
                # the commander's reference climbs to 4 m above home in RTL (PX4's climb; the harness's
                # model lags it by about 1 m), then LAND starts up there
                _, s, out = await loop.run_in_executor(
                    None, h.wait_for, lambda t, s, o: o.mode == "RTL" and o.reference[2] > 4.0 - 1e-3, 30,
                    "RTL reference at 4 m")
                assert out.reference[2] < 4.0 + 1e-6 and np.hypot(*out.reference[0:2]) < 0.05 and s[2] > 2.5
                _, s, out = await loop.run_in_executor(None, h.wait_for, lambda t, s, o: o.mode == "LAND", 30,
                                                       "LAND after the RTL")
                assert s[2] > 3.0  # climbed from the 2 m takeoff
        _run(fly(), 120)
