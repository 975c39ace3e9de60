"""The vehicle's lifecycle on an unkind SITL, real service against the built-in SITL in lockstep:
a late first GPS fix (no flight on the IMU alone, arming once converged), GPS fixes that the IMU
contradicts (rejected, the reset to GPS, the summary), and a hit on the ground (impact + no climb).
Everything waits on the SITL's clock (the service's sensor time: ``run(duration_s / until)``);
the wall clock only guards a hang."""
from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.apps import cli
from rossgc_mav.artifacts.flight_setup import FlightSetup
from rossgc_mav.artifacts.standins import standin_certificate
from rossgc_mav.core.model import nominal_gain
from rossgc_mav.flight import reference as refmod
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.reference import CommandedReference
from rossgc_mav.links.px4 import Px4Link
from sim.profile import IDEAL, REALISTIC
from sim.px4_sim import Px4Sim

WALL_GUARD_S = 60.0


@pytest.fixture
def sitl(vehicle):
    """make(profile, **plant options) -> a started lockstep Px4Sim; all closed at the end."""
    sims = []

    def make(profile, **kw):
        sims.append(Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), lockstep=True, seed=1, profile=profile,
                                       physics_rate_hz=500.0, **kw))
        sims[-1].start_thread()
        return sims[-1]

    yield make
    for s in sims:
        s.close()


def _stack(vehicle, model, sim, reference=None, home=None, **kw):
    """The PD-only service on ``sim`` (home None: the first fix, as rossgc serve)."""
    link = Px4Link(f"udpout:127.0.0.1:{sim.address[1]}", lockstep=True, home=home)
    n, e, _ = sim.sensors.earth_field_ned
    stack = build_stack(FlightSetup(vehicle, model, nominal_gain(vehicle), None, None), link, reference,
                        mag_declination_rad=math.atan2(e, n), gps_delay_s=sim.gps_delay_periods * sim.sensor_period_s,
                        truth=lambda: sim.truth.state, keep_history=True, **kw)
    return link, stack


def _armed_log(link):
    """(log, until): ``until`` for FlightService.run records (time [s], link.armed) after each step
    (a run's end disarms, so the armed state is read while it runs)."""
    log = []

    def until(rec):
        log.append((rec.t_s, link.armed))
        return False

    return log, until


def _truth_before(sim, t_s):
    log = sim.truth_log()
    keep = log.time_s < t_s
    return log.state[keep], log.thrusts_N[keep]


class _Gcs:
    """A ground station on a loopback socket: the face's target; sends COMMAND_LONG, reads ACKs."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.mav, self.parser = mav.MAVLink(None, srcSystem=255, srcComponent=190), mav.MAVLink(None)
        self.face_addr = None

    def arm(self):
        msg = self.mav.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        self.sock.sendto(msg.pack(self.mav), self.face_addr)

    def arm_acks(self) -> list[int]:
        out = []
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                return out
            out += [m.result for m in self.parser.parse_buffer(data) or []
                    if m.get_type() == "COMMAND_ACK" and m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM]

    def close(self):
        self.sock.close()


# --- a late first fix ----------------------------------------------------------------------------------
@pytest.mark.parametrize("first_fix_s", [0.0, 0.55])
def test_no_hil_gps_before_the_first_fix_then_10_hz_from_it(sitl, first_fix_s):
    """A pymavlink autopilot in lockstep: no HIL_GPS before the first fix's simulated time (as jMAVSim
    before its GPS start time), then one every 0.1 s from the first sensor period at or after it
    (0.552 s for 0.55 s), each a 3D fix."""
    from pymavlink import mavutil

    sim = sitl(dataclasses.replace(IDEAL, gps_first_fix_s=first_fix_s))
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{sim.address[1]}", source_system=7, source_component=1)
    fixes, sensors = [], 0
    try:
        ap.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_ACTIVE)
        while sensors < 250:  # 1 s of simulated time
            m = ap.recv_match(type=["HIL_SENSOR", "HIL_GPS"], blocking=True, timeout=2.0)
            assert m is not None, "the simulator went quiet"
            if m.get_type() == "HIL_GPS":
                fixes.append(m)
                continue
            sensors += 1
            if sensors % 100 == 0:
                ap.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 0, mav.MAV_STATE_ACTIVE)
            ap.mav.hil_actuator_controls_send(m.time_usec, [0.0] * 16, 0, 1)
    finally:
        ap.close()
    times = [g.time_usec for g in fixes]
    assert times[0] == int(np.ceil(first_fix_s / 0.004 - 1e-9)) * 4000
    assert set(np.diff(times)) == {100_000} and times[-1] >= 900_000 and all(g.fix_type == 3 for g in fixes)


def test_rossgc_sitl_takes_and_reports_the_first_fix_time():
    import subprocess
    import sys

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sitl = [sys.executable, "-m", "rossgc_mav.apps.cli", "sitl", "--udp", f"127.0.0.1:{port}", "--duration", "0.2"]
    r = subprocess.run([*sitl, "--realtime", "--gps-first-fix-s", "9.5"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "profile realistic: actuation delay 2 periods, GPS delay 200 ms, first fix at 9.5 s, " \
        "wind 2 m/s" in r.stdout, r.stdout
    r = subprocess.run([*sitl, "--gps-first-fix-s", "-1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "gps_first_fix_s" in r.stdout


def test_the_realistic_sitl_gives_its_first_fix_late_and_the_commander_refuses_to_arm_until_then(
        vehicle, model, sitl):
    """GCS mode on the realistic profile (first fix at 2 s): disarmed, motors off, an ARM refused
    before the fix; the estimate converges after it and the same ARM is accepted."""
    sim = sitl(REALISTIC)
    first_fix = REALISTIC.gps_first_fix_s
    assert first_fix == 2.0 and sim.gps_first_fix_s == first_fix
    gcs = _Gcs()
    face = GcsFace(targets=[gcs.sock.getsockname()])
    gcs.face_addr = face.address
    link, stack = _stack(vehicle, model, sim,
                         gcs=lambda arming: CommandedReference(face, arming, certificate_ok=True))
    svc, ref = stack.service, stack.commanded
    try:
        svc.run(wall_timeout_s=WALL_GUARD_S, until=lambda r: r.t_s >= 0.8)
        gcs.arm()
        svc.run(wall_timeout_s=WALL_GUARD_S, until=lambda r: r.t_s >= 1.6)
        early = gcs.arm_acks()
        before = list(stack.loop.history)
        assert sim.stats().gps_sent == 0  # (no HIL_GPS at all before the first fix)
        svc.run(wall_timeout_s=WALL_GUARD_S, until=lambda r: ref.last.estimate_converged or r.t_s >= first_fix + 5)
        converged_at = stack.loop.history[-1].t_s
        gcs.arm()
        # (the run's end disarms: the commander's step that armed, whose ACK is already out, is the last)
        svc.run(wall_timeout_s=WALL_GUARD_S, until=lambda r: ref.armed or r.t_s >= converged_at + 1.0)
        armed_at, armed = stack.loop.history[-1].t_s, ref.armed
        late = gcs.arm_acks()
    finally:
        link.close()
        face.close()
        gcs.close()
    assert early and all(a != mav.MAV_RESULT_ACCEPTED for a in early), early
    assert all(r.estimate.reason == "no GPS fix fused yet" and not r.estimate.healthy for r in before)
    assert all(np.all(r.control.controls == 0) for r in before)
    states, thrusts = _truth_before(sim, first_fix)
    assert np.all(thrusts == 0) and np.abs(states[:, 2]).max() < 0.02  # motors off, on the ground
    assert first_fix < converged_at < first_fix + 3.0
    assert armed and armed_at - converged_at < 0.1 and late == [mav.MAV_RESULT_ACCEPTED]


def test_armed_from_the_start_on_the_ground_it_never_lifts_off_before_the_first_fix(vehicle, model, sitl):
    """The service armed from its start (a scripted reference, no ground station) on the realistic
    ground before the first fix: the loop has no estimate to fly on, so it descends; the vehicle does
    not follow, the land detector finds it on the ground and the motors go off until the fix; after
    it the reference (1 m up) is flown."""
    sim = sitl(REALISTIC)
    link, stack = _stack(vehicle, model, sim, refmod.setpoint([0.0, 0.0, 1.0]))
    try:
        summary = stack.service.run(5.0, wall_timeout_s=WALL_GUARD_S)
    finally:
        link.close()
    first_fix, hist = REALISTIC.gps_first_fix_s, stack.loop.history
    assert summary.stopped_by == "duration" and not hist[0].estimate.healthy
    hover = float(model.hover_thrust.sum())
    before = [r for r in hist if r.t_s < first_fix - 0.01]
    assert all(r.control.thrust_N.sum() < 0.95 * hover for r in before)
    off = next(r.t_s for r in before if np.all(r.control.controls == 0))
    assert off < 0.6  # ground contact after 1/3 s of a descent not followed
    assert all(np.all(r.control.controls == 0) for r in before if r.t_s >= off)
    states, _ = _truth_before(sim, first_fix)
    assert states[:, 2].max() < 0.02  # never lifted off (the compliant ground unloads by a centimetre)
    texts = [t for _, t, _ in stack.loop.events]
    assert "no estimate yet: descending (no GPS fix fused yet)" in texts
    assert "no estimate on the ground: motors off (no GPS fix fused yet)" in texts
    assert not any(t.startswith("crash") for t in texts)
    assert hist[-1].estimate.healthy and sim.truth.state[2] > 0.3  # after the fix: climbing to 1 m


# --- GPS fixes the IMU contradicts: rejected, reset, summarised -------------------------------------------
def _shift_north_at(sim, t_s: float, metres: float) -> threading.Thread:
    """At simulated time t_s, move the plant north by ``metres`` at once (the test's hand: a jump no
    IMU feels, so the GPS fixes after it contradict the INS filter)."""
    def shift():
        end = time.monotonic() + WALL_GUARD_S
        while sim.truth.time_s < t_s and time.monotonic() < end:
            time.sleep(0.001)
        sim.plant._s[0] += metres

    th = threading.Thread(target=shift, daemon=True)
    th.start()
    return th


def test_fixes_the_imu_contradicts_are_rejected_then_reset_and_the_summary_counts_them(vehicle, model, sitl):
    sim = sitl(IDEAL, ground_z_m=None, initial_thrusts_N=model.hover_thrust)
    link, stack = _stack(vehicle, model, sim, refmod.setpoint([0.0, 0.0, 0.0]))
    ekf = stack.estimator
    shifter = _shift_north_at(sim, 1.0, 3.0)
    try:
        summary = stack.service.run(2.5, wall_timeout_s=WALL_GUARD_S)
    finally:
        link.close()
        shifter.join(5)
    assert summary.stopped_by == "duration"
    assert summary.gps_resets == 1 == ekf.counters.gps_resets
    assert summary.gps_rejected == ekf.gps_reset_after  # the fifth in a row resets
    assert summary.estimator_rejections >= summary.gps_rejected
    last = stack.loop.history[-1]
    assert abs(last.estimate.state[0] - last.truth[0]) < 0.2  # the reset put it where GPS says


def test_serve_prints_the_gps_resets_in_its_summary(vehicle, sitl, tmp_path, capsys):
    """rossgc serve in GCS mode (disarmed on the ground: the estimator runs all the same)."""
    sim = sitl(IDEAL)
    cert = standin_certificate(vehicle, tmp_path / "cert.json")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        gcs_port = s.getsockname()[1]
    shifter = _shift_north_at(sim, 1.0, 3.0)
    rc = cli.main(["serve", "--sim", f"udpout:127.0.0.1:{sim.address[1]}", "--vehicle", vehicle.source,
                   "--certificate", str(cert), "--gcs", "--gcs-targets", f"127.0.0.1:{gcs_port}",
                   "--duration", "2.5", "--wall-timeout", str(WALL_GUARD_S), "--spin-us", "0"])
    shifter.join(5)
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "GPS resets 1 (5 fixes rejected); stopped by duration" in out


# --- a hit on the ground: impact + no climb ----------------------------------------------------------------
@pytest.mark.parametrize("profile", [dataclasses.replace(REALISTIC, gps_first_fix_s=0.0), IDEAL],
                         ids=["realistic", "ideal"])
def test_flying_into_the_ground_at_3_m_s_is_an_impact_crash_and_cuts_the_motors(vehicle, model, sitl, profile):
    """A reference 25 m below the ground drives the vehicle, taken over at 4 m, into it at about
    3.3 m/s. The compliant ground (realistic) throws it back up a few centimetres and the INS filter
    follows; the rigid one (ideal) stops it without the accelerometer noticing, and the estimate
    learns of the stop at the reset to GPS about 0.5 s later. Either way: one crash, "impact ...,
    no climb", the motors cut, the vehicle disarmed."""
    sim = sitl(profile, initial_state=[0, 0, 4.0] + [0] * 9, initial_thrusts_N=model.hover_thrust)
    link, stack = _stack(vehicle, model, sim, refmod.setpoint([0.0, 0.0, -25.0]), home=sim.sensors.home)
    armed, until = _armed_log(link)
    try:
        stack.service.run(4.5, wall_timeout_s=WALL_GUARD_S, until=until)
    finally:
        link.close()
    hist = stack.loop.history
    touchdown, speed = _touchdown(hist)
    assert -3.8 < speed < -2.8
    crashes = [(t, text, sev) for t, text, sev in stack.loop.events if text.startswith("crash detected")]
    assert len(crashes) == 1 and crashes[0][2] == 2, stack.loop.events  # once, CRITICAL
    t_crash, text, _ = crashes[0]
    assert text.startswith("crash detected: impact at -3.") and text.endswith("m/s, no climb")
    late = 1.1 if profile.ground_contact else 1.7  # no-climb window, plus the reset on the rigid ground
    assert 1.0 <= t_crash - touchdown.t_s <= late
    assert all(np.all(r.control.controls == 0) for r in hist if r.t_s >= t_crash)
    assert all(a == (t < t_crash) for t, a in armed)  # armed until the cut, not after


@pytest.mark.parametrize("z0, below, speeds", [(1.5, -3.0, (-0.9, -0.5)), (3.0, -6.0, (-1.6, -1.1))],
                         ids=["0.7 m/s", "1.4 m/s"])
def test_touching_down_at_landing_speeds_on_the_realistic_ground_is_no_crash(vehicle, model, sitl, z0, below,
                                                                          speeds):
    """A setpoint below the ground brings the vehicle down at 0.7 or 1.4 m/s: touchdown, the bounce
    of the compliant ground, 3 s sitting there pushed down: the impact check stays quiet."""
    sim = sitl(dataclasses.replace(REALISTIC, gps_first_fix_s=0.0), initial_state=[0, 0, z0] + [0] * 9,
               initial_thrusts_N=model.hover_thrust)
    link, stack = _stack(vehicle, model, sim, refmod.setpoint([0.0, 0.0, below]), home=sim.sensors.home)
    armed, record = _armed_log(link)
    down = []

    def until(rec):  # 3 s of sensor time after the touchdown
        record(rec)
        if rec.truth[2] <= 0.0 and not down:
            down.append(rec.t_s)
        return bool(down) and rec.t_s >= down[0] + 3.0

    try:
        summary = stack.service.run(12.0, wall_timeout_s=WALL_GUARD_S, until=until)
    finally:
        link.close()
    touchdown, speed = _touchdown(stack.loop.history)
    assert summary.stopped_by == "condition" and speeds[0] < speed < speeds[1]
    assert not any(text.startswith("crash") for _, text, _ in stack.loop.events), stack.loop.events
    assert all(a for _, a in armed)


def _touchdown(hist):
    """The first step on the ground, and the true vertical speed just before it [m/s]."""
    k = next(i for i, r in enumerate(hist) if r.truth[2] <= 0.0)
    return hist[k], min(r.truth[8] for r in hist[max(0, k - 25):k + 1])
