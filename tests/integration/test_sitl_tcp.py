"""The TCP 4560 layout: the simulator listens, a pymavlink autopilot connects as the client."""
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.core.actuators import command_from_thrust
from sim.px4_sim import SIM_COMPONENT_ID, Px4Sim
from sim.sensors import SensorNoise

ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
Z10 = [0, 0, 10.0] + [0] * 9


@pytest.fixture
def tcp_sim(vehicle):
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), transport="tcp", noise=SensorNoise.none(), initial_state=Z10,
                             initial_thrusts_N=[vehicle.hover_thrust_N] * 4)
    sim.start_thread()
    yield sim
    sim.close()


def _connect(sim, sysid=3):
    return mavutil.mavlink_connection(f"tcp:{sim.address[0]}:{sim.address[1]}", source_system=sysid)


def _wait(cond, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        time.sleep(0.01)
    return cond()


def _fly(ap, n, cmd, armed=True):
    times = []
    for _ in range(n):
        m = ap.recv_match(type="HIL_SENSOR", blocking=True, timeout=2.0)
        assert m is not None
        times.append(m.time_usec)
        ap.mav.hil_actuator_controls_send(m.time_usec, [cmd] * 4 + [0.0] * 12, ARMED if armed else 0, 1)
    return times


def test_tcp_lockstep_session(tcp_sim, vehicle):
    ap = _connect(tcp_sim)
    assert ap.recv_match(type="HIL_SENSOR", blocking=True, timeout=0.3) is None  # connected, no heartbeat yet
    ap.mav.heartbeat_send(2, 12, ARMED, 0, 4)
    cmd = float(command_from_thrust(vehicle, vehicle.hover_thrust_N))
    times = _fly(ap, 100, cmd)
    assert times == [4000 * i for i in range(100)]
    assert _wait(lambda: tcp_sim.stats().lockstep_steps == 100)
    st = tcp_sim.stats()
    assert st.armed and st.peer_sysid == 3 and st.malformed == 0
    np.testing.assert_allclose(tcp_sim.truth.state, Z10, atol=1e-4)  # hover holds
    ap.mav.command_long_send(3, SIM_COMPONENT_ID, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115, 0, 0, 0, 0, 0, 0)
    ack = ap.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    ap.close()


def test_tcp_disconnect_ends_session_and_a_new_client_takes_over(tcp_sim, vehicle):
    ap = _connect(tcp_sim)
    ap.mav.heartbeat_send(2, 12, ARMED, 0, 4)
    _fly(ap, 10, 0.6)
    assert _wait(lambda: tcp_sim.truth.thrusts_N.min() > 0)
    ap.close()
    assert _wait(lambda: tcp_sim.stats().peer is None)
    assert _wait(lambda: tcp_sim.truth.thrusts_N.max() == 0.0 or not tcp_sim.stats().armed)
    assert not tcp_sim.stats().armed
    again = _connect(tcp_sim, sysid=4)
    again.write(b"\x00garbage\xfe\x05bytes")  # a bad byte run on the stream (it swallows what follows)
    for _ in range(10):  # heartbeats until the stream resynchronises and the session starts
        again.mav.heartbeat_send(2, 12, 0, 0, 4)
        if _wait(lambda: tcp_sim.stats().peer is not None, timeout=0.2):
            break
    times = _fly(again, 5, 0.0, armed=False)
    assert times == [40_000 + 4000 * i for i in range(5)]  # simulated time continues where it stopped
    assert tcp_sim.stats().peer_sysid == 4 and tcp_sim.stats().malformed >= 1
    again.close()
