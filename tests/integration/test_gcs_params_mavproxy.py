"""MAVProxy 1.8.75 (real, headless, on stdin; the harness of test_gcs_mavproxy.py) and the parameters:
the whole table fetched, ``param show`` of REAL32 and INT32 (bytewise, as MAVProxy decodes a PX4
vehicle's) values, ``param set`` of an acting parameter reaching the commander, and a read-only one
refused with MAVProxy seeing the value unchanged."""
from __future__ import annotations

import pytest

from gcs_harness import Harness, free_udp_port
from test_gcs_mavproxy import MAVPROXY, MavProxy

from rossgc_mav.gcs.param_table import vehicle_table


@pytest.fixture
def mavproxy(vehicle, tmp_path):
    assert MAVPROXY is not None, "mavproxy.py not on PATH: pip install -e '.[test]'"
    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        mp = MavProxy(port, tmp_path)
        try:
            mp.wait_output("Detected vehicle 1:1", 20)
            mp.wait_output(f"Received {len(vehicle_table())} parameters", 30)
            yield mp, h
        finally:
            mp.close()


def test_mavproxy_shows_real32_and_int32_parameters(mavproxy):
    mp, _ = mavproxy
    mp.send("param show RTL_RETURN_ALT")
    assert mp.wait_output("RTL_RETURN_ALT", 10).split()[-1] == "1.0"
    mp.send("param show SYS_AUTOSTART")
    assert mp.wait_output("SYS_AUTOSTART", 10).split()[-1] == "4001"  # bytewise INT32, not 5.6e-42
    mp.send("param show MAV_SYS_ID")
    assert mp.wait_output("MAV_SYS_ID", 10).split()[-1] == "1"


def test_mavproxy_param_set_reaches_the_commander_and_a_read_only_set_is_refused(mavproxy):
    mp, h = mavproxy
    mp.send("param set RTL_RETURN_ALT 6.5")
    h.wait_for(lambda t, s, o: h.commander.config.rtl_return_alt_m == 6.5, 10, "RTL_RETURN_ALT set by MAVProxy")
    mp.send("param show RTL_RETURN_ALT")
    mp.wait_output("RTL_RETURN_ALT   6.5", 10)
    mp.send("param set NAV_DLL_ACT 3")  # INT32, sent bytewise by MAVProxy; read-only here
    mp.wait_output("NAV_DLL_ACT read-only: set by --gcs-loss-action", 10)  # the STATUSTEXT
    line = mp.wait_output("Failed to set NAV_DLL_ACT", 15)  # MAVProxy retried and saw the old value
    assert "invalid returned value 2" in line
    mp.send("param set MPC_LAND_SPEED 9")
    mp.wait_output("MPC_LAND_SPEED = 9 outside [0.1, 2]", 10)
    assert h.commander.config.land_speed_m_s == 0.5
