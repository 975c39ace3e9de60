"""The built-in SITL against a real pymavlink autopilot peer over loopback UDP (no mocks)."""
import dataclasses
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from rossgc_mav.core import frames
from rossgc_mav.core.actuators import command_from_thrust
from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from sim.plant import AlphaSpec
from sim.profile import IDEAL, REALISTIC
from sim.px4_sim import SIM_COMPONENT_ID, Px4Sim
from sim.sensors import SensorNoise

ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
HOVER_AT_10M = np.array([0, 0, 10.0, 0, 0, 0, 0, 0, 0, 0, 0, 0])


class Autopilot:
    """A minimal PX4-like autopilot: sends to the simulator's port from its own, as PX4 does."""

    def __init__(self, sim: Px4Sim, sysid: int = 7):
        host, port = sim.address
        self.conn = mavutil.mavlink_connection(f"udpout:{host}:{port}", source_system=sysid, source_component=1)

    def heartbeat(self, armed: bool = False) -> None:
        self.conn.mav.heartbeat_send(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                     ARMED if armed else 0, 0, mavlink2.MAV_STATE_ACTIVE)

    def actuators(self, time_usec: int, controls4, armed: bool = True) -> None:
        controls = list(map(float, controls4)) + [0.0] * 12
        self.conn.mav.hil_actuator_controls_send(time_usec, controls, ARMED if armed else 0, 1)

    def recv(self, kind: str, timeout: float = 2.0):
        m = self.conn.recv_match(type=kind, blocking=True, timeout=timeout)
        assert m is not None, f"no {kind} within {timeout} s"
        return m

    def fly(self, n: int, controls4, armed: bool = True) -> list:
        """Lockstep loop: answer n HIL_SENSOR messages with the given controls."""
        got = []
        for i in range(n):
            s = self.recv("HIL_SENSOR")
            got.append(s)
            if i % 100 == 0:
                self.heartbeat(armed)
            self.actuators(s.time_usec, controls4, armed)
        return got

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def make_sim(vehicle):
    sims, pilots = [], []

    def make(**kw):
        kw.setdefault("noise", SensorNoise.none())
        sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), **kw)
        sim.start_thread()
        pilot = Autopilot(sim)
        sims.append(sim)
        pilots.append(pilot)
        return sim, pilot

    yield make
    for s in sims:
        s.close()
    for p in pilots:
        p.close()


def _wait(cond, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_silent_until_heartbeat_then_adopts_sysid(make_sim):
    sim, ap = make_sim()
    assert ap.conn.recv_match(type="HIL_SENSOR", blocking=True, timeout=0.5) is None
    assert sim.stats().sensor_sent == 0 and sim.truth.time_s == 0.0  # lockstep: no peer, no time
    ap.heartbeat()
    m = ap.recv("HIL_SENSOR")
    assert (m.get_srcSystem(), m.get_srcComponent()) == (7, SIM_COMPONENT_ID)
    assert m.time_usec == 0
    assert sim.stats().peer_sysid == 7


def test_sensor_stream_at_rest_on_the_ground(make_sim, vehicle):
    sim, ap = make_sim(lockstep=False)
    ap.heartbeat()
    s = ap.recv("HIL_SENSOR")
    np.testing.assert_allclose([s.xacc, s.yacc, s.zacc], [0, 0, -vehicle.gravity_m_s2], atol=1e-5)
    np.testing.assert_allclose([s.xgyro, s.ygyro, s.zgyro], 0, atol=1e-9)
    assert s.xmag > 0.1 and s.zmag > 0.3  # northern hemisphere field: north and down
    assert 950 < s.abs_pressure < 960 and s.pressure_alt == pytest.approx(488.0, abs=0.01)
    assert s.fields_updated & 0x1FF == 0x1FF
    g = ap.recv("HIL_GPS")
    assert g.fix_type == 3 and g.satellites_visible >= 6
    np.testing.assert_allclose(PX4_SITL_ORIGIN.to_local(g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3), 0, atol=0.02)
    assert (g.vn, g.ve, g.vd) == (0, 0, 0)


def test_realtime_sensor_and_gps_rates(make_sim):
    sim, ap = make_sim(lockstep=False)
    ap.heartbeat()
    ap.recv("HIL_SENSOR")
    times = {"HIL_SENSOR": [], "HIL_GPS": []}
    while len(times["HIL_SENSOR"]) < 300:
        m = ap.recv(["HIL_SENSOR", "HIL_GPS"])
        times[m.get_type()].append(m.time_usec)
    assert set(np.diff(times["HIL_SENSOR"])) == {4000}  # 250 Hz in simulated time
    assert len(times["HIL_GPS"]) >= 2 and set(np.diff(times["HIL_GPS"])) == {100_000}  # 10 Hz


def test_realtime_counts_the_periods_it_fell_behind(make_sim):
    import time

    sim, ap = make_sim(lockstep=False)
    ap.heartbeat()
    ap.recv("HIL_SENSOR")
    advance = sim.plant.advance
    calls = []

    def slow(n):  # one physics hiccup of 30 ms (about seven 4 ms periods)
        calls.append(n)
        if len(calls) == 10:
            time.sleep(0.03)
        advance(n)

    sim.plant.advance = slow
    while len(calls) < 40:
        ap.heartbeat()
        ap.recv("HIL_SENSOR")
    assert sim.stats().late_periods >= 1


def test_lockstep_advances_one_sensor_period_per_actuator_message(make_sim):
    sim, ap = make_sim()
    ap.heartbeat()
    got = ap.fly(50, [0, 0, 0, 0], armed=False)
    assert [m.time_usec for m in got] == [4000 * i for i in range(50)]
    assert _wait(lambda: sim.stats().lockstep_steps == 50)
    # no more answers: simulated time stands still, the pending sensor message is only re-sent
    time.sleep(0.7)
    st = sim.stats()
    assert st.lockstep_steps == 50 and sim.truth.time_s == pytest.approx(0.2)
    assert ap.recv("HIL_SENSOR").time_usec == 200_000


def test_stale_actuator_message_does_not_advance(make_sim):
    sim, ap = make_sim()
    ap.heartbeat()
    ap.fly(3, [0, 0, 0, 0], armed=False)
    ap.recv("HIL_SENSOR")  # t = 12 ms pending
    ap.actuators(4000, [0, 0, 0, 0], armed=False)  # answer to an older sample
    time.sleep(0.2)
    assert sim.stats().lockstep_steps == 3
    ap.actuators(12000, [0, 0, 0, 0], armed=False)
    assert _wait(lambda: sim.stats().lockstep_steps == 4)


def test_unarmed_commands_leave_motors_off(make_sim):
    sim, ap = make_sim(initial_state=HOVER_AT_10M)
    ap.heartbeat()
    ap.fly(50, [0.8] * 4, armed=False)
    assert _wait(lambda: sim.stats().lockstep_steps == 50)
    assert np.all(sim.truth.thrusts_N == 0.0)
    assert sim.truth.state[8] < -1.5  # 0.2 s of free fall


def test_unarmed_heartbeat_zeroes_the_motors(make_sim, vehicle):
    sim, ap = make_sim(initial_state=HOVER_AT_10M, lockstep=False)
    ap.heartbeat(armed=True)
    cmd = command_from_thrust(vehicle, vehicle.hover_thrust_N)
    ap.actuators(0, [cmd] * 4)
    assert _wait(lambda: sim.truth.thrusts_N.min() > 0.9 * vehicle.hover_thrust_N)
    assert sim.stats().armed
    ap.heartbeat(armed=False)
    assert _wait(lambda: sim.truth.thrusts_N.max() < 0.05 * vehicle.hover_thrust_N)
    assert not sim.stats().armed


def test_armed_hover_command_holds_altitude(make_sim, vehicle):
    sim, ap = make_sim(initial_state=HOVER_AT_10M, initial_thrusts_N=[vehicle.hover_thrust_N] * 4)
    ap.heartbeat(armed=True)
    cmd = command_from_thrust(vehicle, vehicle.hover_thrust_N)
    ap.fly(500, [cmd] * 4)  # 2 s
    assert _wait(lambda: sim.stats().lockstep_steps == 500)
    # controls travel as float32: hover to ~1e-7 relative thrust
    np.testing.assert_allclose(sim.truth.state, HOVER_AT_10M, atol=1e-4)
    np.testing.assert_allclose(sim.truth.thrusts_N, vehicle.hover_thrust_N, rtol=1e-6)
    assert sim.stats().armed and sim.stats().peer_lockstep


def test_actuator_channels_follow_motor_outputs(make_sim, vehicle):
    sim, ap = make_sim(initial_state=HOVER_AT_10M, motor_lag=False)
    ap.heartbeat(armed=True)
    ap.fly(2, [0.1, 0.2, 0.3, 0.4])
    assert _wait(lambda: sim.stats().lockstep_steps == 2)
    expected = [vehicle.max_thrust_N * [0.1, 0.2, 0.3, 0.4][m.output] ** 2 for m in vehicle.motors]
    np.testing.assert_allclose(sim.truth.thrusts_N, expected, rtol=1e-6)


def test_set_message_interval_starts_ground_truth_matching_plant(make_sim, vehicle):
    s0 = np.array([3.0, -2.0, 15.0, 0.2, -0.1, 0.7, 1.0, 0.5, -0.3, 0.3, -0.2, 0.4])
    sim, ap = make_sim(initial_state=s0, alpha=AlphaSpec("random"), seed=3)
    ap.heartbeat(armed=True)
    ap.fly(5, [0.5, 0.6, 0.5, 0.6])
    ap.conn.mav.command_long_send(7, SIM_COMPONENT_ID, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  115, 20_000, 0, 0, 0, 0, 0)
    states = []
    while len(states) < 3:  # keep the lockstep loop turning while waiting
        m = ap.recv(["HIL_SENSOR", "COMMAND_ACK", "HIL_STATE_QUATERNION"])
        if m.get_type() == "COMMAND_ACK":
            assert (m.command, m.result) == (511, mavlink2.MAV_RESULT_ACCEPTED)
        elif m.get_type() == "HIL_STATE_QUATERNION":
            states.append(m)
        else:
            ap.actuators(m.time_usec, [0.5, 0.6, 0.5, 0.6])
    assert np.diff([m.time_usec for m in states]).tolist() == [20_000, 20_000]
    for m in states:
        truth = sim.truth_at(m.time_usec * 1e-6)
        assert truth.time_s == pytest.approx(m.time_usec * 1e-6)
        euler = frames.euler_from_quat(m.attitude_quaternion)
        pos = frames.FLIP * PX4_SITL_ORIGIN.to_local(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)  # NWU -> NED
        got = frames.state_from_ned(pos, euler, np.array([m.vx, m.vy, m.vz]) / 100.0,
                                    [m.rollspeed, m.pitchspeed, m.yawspeed])
        np.testing.assert_allclose(got[3:6], truth.state[3:6], atol=1e-6)
        np.testing.assert_allclose(got[9:12], truth.state[9:12], atol=1e-6)
        np.testing.assert_allclose(got[0:3], truth.state[0:3], atol=0.02)  # degE7 ~ 1 cm, mm
        np.testing.assert_allclose(got[6:9], truth.state[6:9], atol=0.006)  # cm/s


def test_unknown_stream_request_is_denied(make_sim):
    sim, ap = make_sim(lockstep=False)
    ap.heartbeat()
    ap.conn.mav.command_long_send(7, SIM_COMPONENT_ID, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  33, 100_000, 0, 0, 0, 0, 0)
    ack = ap.recv("COMMAND_ACK")
    assert (ack.command, ack.result) == (511, mavlink2.MAV_RESULT_DENIED)


def test_garbage_datagrams_are_counted_and_do_not_stop_the_loop(make_sim):
    sim, ap = make_sim()
    ap.heartbeat()
    ap.fly(10, [0, 0, 0, 0], armed=False)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = ap.conn.mav.heartbeat_encode(6, 12, 0, 0, 0).pack(ap.conn.mav)
    rng = np.random.default_rng(0)
    bad = [b"", b"\xfd", b"\xfe\x09garbage", rng.bytes(300), good[:-3], good[:-1] + bytes([good[-1] ^ 1])]
    for d in bad:
        ap.conn.port.sendto(d, sim.address)  # from the peer's own address
        raw.sendto(d, sim.address)  # and from a stranger
    raw.close()
    ap.fly(10, [0, 0, 0, 0], armed=False)
    assert _wait(lambda: sim.stats().lockstep_steps == 20)
    assert sim.stats().malformed >= 2 * len(bad)


def test_stranger_cannot_take_over_and_peer_timeout_stops_stream(make_sim):
    sim, ap = make_sim(lockstep=False, heartbeat_timeout_s=0.5)
    ap.heartbeat()
    ap.recv("HIL_SENSOR")
    peer = sim.stats().peer
    other = mavutil.mavlink_connection(f"udpout:{sim.address[0]}:{sim.address[1]}", source_system=9)
    other.mav.heartbeat_send(6, 8, 0, 0, 0)
    assert _wait(lambda: sim.stats().foreign >= 1)
    assert sim.stats().peer == peer
    assert _wait(lambda: sim.stats().peer is None, timeout=2.0)
    n = sim.stats().sensor_sent
    time.sleep(0.2)
    assert sim.stats().sensor_sent == n  # stream stopped
    other.mav.heartbeat_send(6, 8, 0, 0, 0)  # a new session may start now
    assert other.recv_match(type="HIL_SENSOR", blocking=True, timeout=2.0).get_srcSystem() == 9
    other.close()


def test_truth_log_covers_the_flight(make_sim):
    sim, ap = make_sim(initial_state=HOVER_AT_10M)
    ap.heartbeat()
    ap.fly(25, [0, 0, 0, 0], armed=False)
    assert _wait(lambda: sim.stats().lockstep_steps == 25)
    tl = sim.truth_log()
    np.testing.assert_allclose(tl.time_s, 0.004 * np.arange(26), atol=1e-12)
    assert tl.state.shape == (26, 12) and tl.thrusts_N.shape == (26, 4)
    assert np.all(np.diff(tl.state[:, 2]) < 0)  # falling


def test_truth_history_is_bounded(make_sim):
    sim, ap = make_sim(history_s=0.02)
    ap.heartbeat()
    ap.fly(25, [0, 0, 0, 0], armed=False)
    assert _wait(lambda: sim.stats().lockstep_steps == 25)
    tl = sim.truth_log()
    assert len(tl.time_s) == 6 and tl.time_s[-1] == pytest.approx(0.1)
    assert sim.truth_at(0.092).time_s == pytest.approx(0.092)


# --- the profiles' delays and ground through the wire (sim/profile.py), by the simulator's clock -------
@pytest.mark.parametrize("profile, periods", [
    (IDEAL, 0), (dataclasses.replace(IDEAL, actuation_delay_periods=3), 3), (REALISTIC, 2),  # the vehicle's [timing]
])
def test_a_command_first_acts_the_configured_periods_after_the_state_it_answers(make_sim, vehicle, profile, periods):
    sim, ap = make_sim(profile=profile, initial_state=HOVER_AT_10M, initial_thrusts_N=[vehicle.hover_thrust_N] * 4)
    assert sim.actuation_delay_periods == periods
    ap.heartbeat(armed=True)
    hover = command_from_thrust(vehicle, [vehicle.hover_thrust_N] * 4)
    k = 20
    got = ap.fly(k, hover) + ap.fly(10, [0, 0, 0, 0])  # the answer to the sensors of step k cuts the motors
    assert got[k].time_usec == 4000 * k
    assert _wait(lambda: sim.stats().lockstep_steps == k + 10)
    log = sim.truth_log()
    cut = log.time_s[np.argmax(log.thrusts_N.sum(axis=1) < 4 * vehicle.hover_thrust_N - 1e-9)]
    assert cut == pytest.approx(0.004 * (k + periods + 1))  # acting from step k + periods on


def test_a_disarming_heartbeat_stops_the_motors_at_once_whatever_is_queued(make_sim, vehicle):
    sim, ap = make_sim(profile=dataclasses.replace(IDEAL, actuation_delay_periods=5))
    ap.heartbeat(armed=True)
    ap.fly(3, [0.9] * 4)  # three full-throttle commands queued, none acting yet
    assert _wait(lambda: sim.stats().lockstep_steps == 3)
    ap.heartbeat(armed=False)
    ap.fly(10, [0.9] * 4, armed=False)
    assert _wait(lambda: sim.stats().lockstep_steps == 13)
    assert np.all(sim.truth_log().thrusts_N == 0.0) and not sim.stats().armed


def test_gps_describes_the_state_of_its_delay_ago_stamped_at_send_time(make_sim, vehicle):
    moving = HOVER_AT_10M.copy()
    moving[6] = 3.0  # north at 3 m/s: 0.6 m in 200 ms
    sim, ap = make_sim(profile=dataclasses.replace(IDEAL, gps_delay_s=0.2), initial_state=moving,
                       initial_thrusts_N=[vehicle.hover_thrust_N] * 4)
    assert sim.gps_delay_periods == 50
    ap.heartbeat(armed=True)
    hover = command_from_thrust(vehicle, [vehicle.hover_thrust_N] * 4)
    fixes, pending = [], None
    while len(fixes) < 8:
        m = ap.recv(["HIL_SENSOR", "HIL_GPS"])
        if m.get_type() == "HIL_GPS":
            pending = m
            continue
        if pending is not None:  # stamped with the time of the sensors sent right after it: its send time
            assert pending.time_usec == m.time_usec
            fixes.append(pending)
            pending = None
        ap.actuators(m.time_usec, hover)
    for g in fixes[3:]:  # from 0.3 s on, past the first 200 ms
        t = g.time_usec * 1e-6
        pos = PX4_SITL_ORIGIN.to_local(g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3)
        np.testing.assert_allclose(pos, sim.truth_at(t - 0.2).state[0:3], atol=0.02)
        assert sim.truth_at(t).state[0] - pos[0] == pytest.approx(0.2 * sim.truth_at(t).state[6], abs=0.03)
        assert g.vn == round(100 * sim.truth_at(t - 0.2).state[6])


def test_realistic_starts_on_the_ground_disarmed_and_feels_its_drop(make_sim, vehicle):
    g = vehicle.gravity_m_s2
    sim, ap = make_sim(profile=REALISTIC, seed=1)
    t0 = sim.truth
    assert t0.landed and t0.state[2] == 0.0 and np.all(t0.thrusts_N == 0) and not sim.stats().armed
    ap.heartbeat()
    rest = ap.fly(250, [0, 0, 0, 0], armed=False)
    assert np.abs(sim.truth.state[0:3]).max() < 0.01 and not sim.stats().armed
    # FRD specific force at rest: -g on z (the ground's reaction, up), give or take the IMU's biases
    np.testing.assert_allclose([rest[-1].xacc, rest[-1].yacc, rest[-1].zacc], [0, 0, -g], atol=0.3)

    sim, ap = make_sim(profile=REALISTIC, seed=1, initial_state=[0, 0, 0.3] + [0] * 9)
    ap.heartbeat()
    drop = np.array([m.zacc for m in ap.fly(250, [0, 0, 0, 0], armed=False)])
    assert np.abs(drop[:50]).max() < 0.5  # falling: near-zero specific force
    assert drop.min() < -3 * g and abs(drop[-1] + g) < 0.3  # the stop shows, then rest
