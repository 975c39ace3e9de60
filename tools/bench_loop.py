"""Benchmark of the flight-control loop (issue 4 §8). Prints one table; no assertions.

    python tools/bench_loop.py [--quick] [--realtime-s 60] [--certificate C --policy P]
                               [--spin-us US] [--realtime-spin-us US]

1. compute   per control step: estimator (IMU propagation + GPS/baro/mag updates as they come) +
             reference + monitor + controller (with the NN), no sockets, on a recorded SITL
             sensor stream: p50 / p99 [us] of wall time and of this thread's CPU time, five passes,
             and p50 / p99 of each step's least CPU time over the passes (identical work: the
             machine's stalls removed). Target p99 < 200 us. The 10 Hz GPS fix lands on 4 % of the
             steps, so p99 is a GPS step.
   floor     the same control step on the same input repeated: the spread of identical work, i.e.
             what this machine adds to any p99 (on a VM, preemption shows up in thread CPU time too).
2. latency   UDP loopback, a peer process sends HIL_SENSOR, the service answers
             HIL_ACTUATOR_CONTROLS: send -> receive p50 / p99 [us], ping-pong (both sides busy-poll
             as in lockstep, rossgc_mav/polling.py).
3. lockstep  built-in SITL (its own process) + service, lockstep, both busy-polling: simulated / wall
             time while stepping (target >= 50x), and end to end with the start-up.
   breakdown a second, instrumented lockstep run (10 s): where one cycle's wall time goes, stage by
             stage on both sides (mean us per cycle; service_wait = the SITL's turn, sitl_wait = the
             service's turn, each with both hops).
   floor     the same two-process HIL_SENSOR <-> HIL_ACTUATOR_CONTROLS exchange through pymavlink with
             no physics, sensors, estimator or control: the most any Python pair of this protocol
             reaches here (as a lockstep speed at 250 Hz).
4. realtime  SITL in real-time mode at 500 Hz sensor rate: overruns (HIL_SENSOR samples that
             arrived while an earlier one was unanswered), late steps (the service's own step longer
             than the period), the simulator's late periods (it fell behind the wall clock), step p50 /
             p99 / max.
   timer     the platform's floor for 4.: a bare Python loop waking every 2 ms (select, as the SITL
             does) for the same time: wake-ups later than one period. Nothing of the project runs.
   spin      the same for a loop that never sleeps: gaps in which the process was not run at all
             (longer than 2 ms: a period missed by any code, however fast).

Without the shipped certificate/policy it builds stand-ins (``rossgc_mav.artifacts.standins``,
:func:`standin_policy`; the tests use them too): P of the linearised PD loop, a small random
ReLU net of l2 gain 0.3. The timings depend on the machine and its load: report the machine.
"""
from __future__ import annotations

import argparse
import gc
import math
import multiprocessing as mp
import os
import select
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rossgc_mav.core import paths
from rossgc_mav.flight import reference as refmod
from rossgc_mav.artifacts.certificate import load_certificate
from rossgc_mav.artifacts.flight_setup import FlightSetup, StartupError, default_vehicle, load_setup
from rossgc_mav.artifacts.standins import standin_certificate, standin_policy
from rossgc_mav.core.model import QuadModel, nominal_gain
from rossgc_mav.artifacts.policy import load_policy
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.links.polling import default_spin_s, wait_readable
from rossgc_mav.core.vehicle import load_vehicle


def _hover_stack(vehicle, cert, policy, link=None):
    """The benchmarked stack: INS EKF told the built-in SITL's magnetic declination (its default
    earth field), hover setpoint at the origin, the NN under the monitor; without a link, the loop alone."""
    from sim.sensors import SensorModel

    n, e, _ = SensorModel(vehicle.gravity_m_s2).earth_field_ned
    setup = FlightSetup(vehicle, QuadModel.from_vehicle(vehicle), nominal_gain(vehicle), cert, policy)
    return build_stack(setup, link, refmod.setpoint([0, 0, 0]), mag_declination_rad=math.atan2(e, n))


# --- 1. compute ----------------------------------------------------------------------------------
def _recorded_stream(vehicle, seconds: float):
    """[(kind, measurement)] of a hovering SITL, decoded by the link's decoder."""
    from pymavlink.dialects.v20 import common as mavlink2

    from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
    from rossgc_mav.links.px4 import Decoder
    from sim.plant import Plant
    from sim.sensors import SensorModel

    model = QuadModel.from_vehicle(vehicle)
    plant = Plant(vehicle, rate_hz=500.0, ground_z_m=None, initial_thrusts_N=model.hover_thrust,
                  rng=np.random.default_rng(0))
    plant.set_thrust_targets(model.hover_thrust)
    sens = SensorModel(vehicle.gravity_m_s2, rng=np.random.default_rng(1))
    mav, dec = mavlink2.MAVLink(None), Decoder(PX4_SITL_ORIGIN)
    out = []
    for k in range(round(seconds * 250)):
        tr = plant.truth()
        t_us = round(tr.time_s * 1e6)
        if k % 25 == 0:
            g = sens.gps(tr)
            out.append(dec.decode(mav.hil_gps_encode(t_us, g.fix_type, g.lat_degE7, g.lon_degE7, g.alt_mm, g.eph_cm,
                                                     g.epv_cm, g.vel_cm_s, *g.vel_ned_cm_s, g.cog_cdeg,
                                                     g.satellites_visible, 0, 0)))
        s = sens.imu(tr)
        out.append(dec.decode(mav.hil_sensor_encode(
            t_us, *map(float, s.accel_frd_m_s2), *map(float, s.gyro_frd_rad_s), *map(float, s.mag_frd_gauss),
            float(s.abs_pressure_hPa), 0.0, float(s.pressure_alt_m), float(s.temperature_degC), s.fields_updated, 0)))
        plant.advance(2)
    return out


def _compute_pass(vehicle, cert, policy, stream) -> tuple[np.ndarray, np.ndarray, str]:
    """(wall [us], thread CPU [us] per control step after the first second, final mode) of one
    fresh ControlLoop over the recorded stream."""
    loop = _hover_stack(vehicle, cert, policy).loop
    wall, cpu = _StepTimer(time.perf_counter_ns), _StepTimer(time.thread_time_ns)
    gc.freeze()  # as FlightService.run does
    for r in stream:
        wall.start()
        cpu.start()
        loop.measure(r)
        if r.kind == "imu":
            loop.step(r.data.t_s)
        # a GPS update is charged to the next control step
        wall.stop(close=r.kind == "imu")
        cpu.stop(close=r.kind == "imu")
    return wall.us()[250:], cpu.us()[250:], loop.monitor.mode  # after the first second (initialisation)


def bench_compute(vehicle, cert, policy, seconds: float, passes: int = 3) -> list[tuple[str, dict]]:
    """One row per pass over the same recorded stream, and a row of each step's least CPU time
    over the passes: the passes do identical work step by step (the loop is deterministic), so
    the minimum strips the machine's stalls and leaves what the code costs."""
    stream = _recorded_stream(vehicle, seconds)
    rows, cpus = [], []
    for k in range(passes):
        w, c, mode = _compute_pass(vehicle, cert, policy, stream)
        cpus.append(c)
        rows.append((f"compute (estimator+reference+monitor+controller) pass {k + 1}",
                     {"p50_us": float(np.percentile(w, 50)), "p99_us": float(np.percentile(w, 99)),
                      "cpu_p50_us": float(np.percentile(c, 50)), "cpu_p99_us": float(np.percentile(c, 99)),
                      "steps": len(w), "mode": mode}))
    least = np.min(cpus, axis=0)
    rows.append((f"compute, each step's least CPU over {passes} passes",
                 {"cpu_p50_us": float(np.percentile(least, 50)), "cpu_p99_us": float(np.percentile(least, 99)),
                  "cpu_max_us": float(least.max()), "steps": len(least)}))
    return rows


def bench_compute_repeat(vehicle, cert, policy, n: int = 2750) -> dict:
    """The machine's noise floor for bench_compute: one and the same control step (no measurement
    update) n times; its p99 / p50 spread is the machine's, not the code's."""
    stream = _recorded_stream(vehicle, 2.0)
    loop = _hover_stack(vehicle, cert, policy).loop
    for r in stream:
        loop.measure(r)
    t = stream[-1].data.t_s
    cpu = []
    gc.freeze()
    for _ in range(n):
        c0 = time.thread_time_ns()
        loop.step(t)
        cpu.append(time.thread_time_ns() - c0)
    c = np.array(cpu) / 1e3
    return {"cpu_p50_us": float(np.percentile(c, 50)), "cpu_p99_us": float(np.percentile(c, 99)),
            "cpu_max_us": float(c.max()), "steps": n}


class _StepTimer:
    """Sums the time between start/stop pairs until a stop closes the step."""

    def __init__(self, clock):
        self.clock, self.steps, self._acc, self._t0 = clock, [], 0, 0

    def start(self) -> None:
        self._t0 = self.clock()

    def stop(self, close: bool) -> None:
        self._acc += self.clock() - self._t0
        if close:
            self.steps.append(self._acc)
            self._acc = 0

    def us(self) -> np.ndarray:
        return np.array(self.steps) / 1e3


# --- 2. UDP latency ------------------------------------------------------------------------------
def _latency_peer(port_q, n: int, result_q) -> None:
    """Simulator stand-in: bind, wait for a heartbeat, then n x (send HIL_SENSOR, wait for the answer)."""
    from pymavlink.dialects.v20 import common as mavlink2

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port_q.put(sock.getsockname()[1])
    mav = mavlink2.MAVLink(None)
    spin = default_spin_s(True)

    def recv():
        if not wait_readable([sock], 10.0, spin):
            raise TimeoutError("no answer from the service in 10 s")
        return sock.recvfrom(65536)

    while True:
        data, addr = recv()
        if any(m.get_type() == "HEARTBEAT" for m in mav.parse_buffer(data) or []):
            break
    lat = []
    for k in range(n):
        t_us = 4000 * (k + 1)
        buf = mav.hil_sensor_encode(t_us, 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 955.0, 0.0, 488.0, 15.0,
                                    0x1FFF, 0).pack(mav)
        t0 = time.perf_counter_ns()
        sock.sendto(buf, addr)
        while True:
            data, _ = recv()
            if any(m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_us
                   for m in mav.parse_buffer(data) or []):
                break
        lat.append(time.perf_counter_ns() - t0)
    result_q.put(lat)
    sock.close()


def bench_latency(vehicle, cert, policy, n: int) -> dict:
    from rossgc_mav.links.px4 import Px4Link

    ctx = mp.get_context("fork")
    port_q, result_q = ctx.Queue(), ctx.Queue()
    peer = ctx.Process(target=_latency_peer, args=(port_q, n, result_q), daemon=True)
    peer.start()
    port = port_q.get(timeout=30)
    link = Px4Link(f"udpout:127.0.0.1:{port}", spin_s=default_spin_s(True))
    _hover_stack(vehicle, cert, policy, link).service.run(n * 0.004 - 1e-6, wall_timeout_s=120)
    lat = np.array(result_q.get(timeout=30)[50:]) / 1e3
    peer.join(5)
    link.close()
    return {"p50_us": float(np.percentile(lat, 50)), "p99_us": float(np.percentile(lat, 99)), "samples": len(lat)}


# --- 3./4. against the built-in SITL ----------------------------------------------------------------
def _sim_process(vehicle_path: str, port_q, lockstep: bool, sensor_rate_hz: float, seconds: float, stats_q,
                 spin_s: float, breakdown: bool = False) -> None:
    import sim.px4_sim as px4_sim

    v = load_vehicle(vehicle_path)
    clock = _StageClock()
    if breakdown:
        _time_sitl_stages(clock, px4_sim)
    sim = px4_sim.Px4Sim.for_vehicle(v, ("127.0.0.1", 0), lockstep=lockstep, seed=0, ground_z_m=None,
                                     initial_thrusts_N=QuadModel.from_vehicle(v).hover_thrust,
                                     sensor_rate_hz=sensor_rate_hz, physics_rate_hz=max(1000.0, 2 * sensor_rate_hz),
                                     spin_s=spin_s)
    port_q.put(sim.address[1])
    # lockstep: one period past the service's last answer; real time: a little longer than the service
    stats = sim.run(seconds + (1.5 / sensor_rate_hz if lockstep else 0.5), wall_timeout_s=seconds * 3 + 60)
    clock.restore()
    stats_q.put((stats.lockstep_steps, stats.late_periods, clock.ns))
    sim.close()


class _StageClock:
    """Wall time summed per stage, by wrapping functions and methods in place (instrumentation of
    the lockstep breakdown; the wrapped code itself is unchanged). Stages may nest."""

    def __init__(self):
        self.ns: dict[str, int] = {}
        self._undo = []

    def wrap(self, owner, attr: str, stage: str) -> None:
        f = getattr(owner, attr)
        self.ns[stage] = 0

        def timed(*a, **k):
            t0 = time.perf_counter_ns()
            try:
                return f(*a, **k)
            finally:
                self.ns[stage] += time.perf_counter_ns() - t0

        setattr(owner, attr, timed)
        self._undo.append((owner, attr, f))

    def reset(self) -> None:
        self.ns = dict.fromkeys(self.ns, 0)

    def reset_on_first(self, owner, attr: str) -> None:
        """Zero the sums when owner.attr is first called (the start-up is not a cycle)."""
        f = getattr(owner, attr)

        def first(*a, **k):
            setattr(owner, attr, f)
            self.reset()
            return f(*a, **k)

        setattr(owner, attr, first)
        self._undo.append((owner, attr, f))

    def restore(self) -> None:
        for owner, attr, f in reversed(self._undo):
            setattr(owner, attr, f)
        self._undo.clear()


def _time_sitl_stages(clock: _StageClock, px4_sim) -> None:
    clock.wrap(px4_sim.Px4Sim, "_lockstep_step", "period")
    clock.wrap(px4_sim, "wait_readable", "wait")  # for the service's answer
    clock.wrap(px4_sim._UdpLink, "read", "receive+parse")
    clock.wrap(px4_sim.Px4Sim, "_on_input", "actuator handling")
    clock.wrap(px4_sim.Px4Sim, "_advance", "physics")
    clock.wrap(px4_sim.Px4Sim, "_send_outputs", "sensors+encode+send")
    clock.reset_on_first(px4_sim.Px4Sim, "_advance")  # the first answer has come


def _time_service_stages(clock: _StageClock) -> None:
    from rossgc_mav.links import px4 as px4_link
    from rossgc_mav.flight.loop import ControlLoop

    clock.wrap(px4_link, "wait_readable", "wait")  # for the SITL's next sample
    clock.wrap(px4_link.Px4Link, "poll", "poll")
    clock.wrap(px4_link.Decoder, "decode", "decode to paper frame")
    clock.wrap(ControlLoop, "measure", "estimator (IMU sample)")
    clock.wrap(ControlLoop, "decide", "control step")
    clock.wrap(px4_link.Px4Link, "send_actuators", "encode+send")
    clock.reset_on_first(ControlLoop, "decide")  # the first sample has come


def bench_lockstep_breakdown(vehicle_path: str, cert, policy, seconds: float, spin_s: float) -> dict:
    """Mean wall time per lockstep cycle [us] of each stage on both sides, from an instrumented
    run (each wrapped call adds well under a microsecond). service_* stages are exclusive:
    receive+parse = poll - wait - decode; loop_rest = what the service's run loop adds.
    sitl_wait is the SITL waiting for the answer (the service's turn and both hops)."""
    rate_hz = 250.0
    clock = _StageClock()
    _time_service_stages(clock)
    try:
        r = bench_sitl(vehicle_path, cert, policy, lockstep=True, sensor_rate_hz=rate_hz, seconds=seconds,
                       sim_spin_s=spin_s, service_spin_s=spin_s, clock=clock)
    finally:
        clock.restore()
    n, svc, sitl = r["steps"] - 1, clock.ns, r["sitl_stages_ns"]
    us = {k: v / n / 1e3 for k, v in svc.items()}
    cycle = 1e6 / rate_hz / r["speed_x"]  # wall us per sensor period
    out = {"cycle_us": cycle, "service_wait_us": us["wait"],
           "service_receive_parse_us": us["poll"] - us["wait"] - us["decode to paper frame"],
           "service_decode_us": us["decode to paper frame"], "service_estimator_imu_us": us["estimator (IMU sample)"],
           "service_control_step_us": us["control step"], "service_encode_send_us": us["encode+send"]}
    out["service_loop_rest_us"] = cycle - sum(v for k, v in out.items() if k.startswith("service_"))
    s = {k: v / n / 1e3 for k, v in sitl.items()}
    out.update(sitl_wait_us=s["wait"], sitl_receive_parse_us=s["receive+parse"],
               sitl_actuator_handling_us=s["actuator handling"], sitl_physics_us=s["physics"],
               sitl_sensors_encode_send_us=s["sensors+encode+send"])
    out["sitl_rest_us"] = s["period"] - sum(v for k, v in out.items() if k.startswith("sitl_"))
    out["speed_x"] = r["speed_x"]
    return out


def bench_sitl(vehicle_path: str, cert, policy, *, lockstep: bool, sensor_rate_hz: float, seconds: float,
               sim_spin_s: float, service_spin_s: float, clock: _StageClock | None = None) -> dict:
    """The service (this process) against the built-in SITL (a forked process). With ``clock`` (the
    service's stages being timed) the SITL times its own stages too (returned as sitl_stages_ns)."""
    from rossgc_mav.links.px4 import Px4Link

    vehicle = load_vehicle(vehicle_path)
    ctx = mp.get_context("fork")
    port_q, stats_q = ctx.Queue(), ctx.Queue()
    proc = ctx.Process(target=_sim_process, daemon=True,
                       args=(vehicle_path, port_q, lockstep, sensor_rate_hz, seconds, stats_q, sim_spin_s,
                             clock is not None))
    proc.start()
    port = port_q.get(timeout=30)
    link = Px4Link(f"udpout:127.0.0.1:{port}", lockstep=lockstep, spin_s=service_spin_s)
    service = _hover_stack(vehicle, cert, policy, link).service
    t0 = time.monotonic()
    summary = service.run(seconds, wall_timeout_s=seconds * 3 + 60)
    wall = time.monotonic() - t0
    link.close()
    _, sim_late, sitl_ns = stats_q.get(timeout=seconds + 60)
    proc.join(30)
    out = {"sim_s": summary.sim_time_s, "wall_s": wall, "steps": summary.steps,
           "expected_steps": round(seconds * sensor_rate_hz) + 1}
    if lockstep:
        out.update(speed_x=summary.sim_time_s / summary.stepping_wall_s, speed_with_startup_x=summary.sim_time_s / wall)
    else:
        out.update(overruns=summary.overruns, late_steps=summary.late_steps, sim_late_periods=sim_late)
    out.update(step_p50_us=summary.step_p50_us, step_p99_us=summary.step_p99_us, step_max_us=summary.step_max_us,
               stopped_by=summary.stopped_by)
    if clock is not None:
        out["sitl_stages_ns"] = sitl_ns
    return out


def _floor_peer(port_q, n: int) -> None:
    """Simulator side of bench_protocol_floor: answer each HIL_ACTUATOR_CONTROLS with a HIL_SENSOR."""
    from pymavlink.dialects.v20 import common as mavlink2

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    port_q.put(sock.getsockname()[1])
    mav, spin = mavlink2.MAVLink(None), default_spin_s(True)
    for k in range(n):
        if not wait_readable([sock], 10.0, spin):
            return
        data, addr = sock.recvfrom(65536)
        parser = mavlink2.MAVLink(None)  # fresh per datagram, as sim/px4_sim.py
        parser.robust_parsing = True
        parser.parse_buffer(data)
        sock.sendto(mav.hil_sensor_encode(4000 * (k + 1), 0.0, 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 955.0, 0.0,
                                          488.0, 15.0, 0x1FFF, 0).pack(mav), addr)


def bench_protocol_floor(n: int) -> dict:
    """Two processes exchanging HIL_ACTUATOR_CONTROLS / HIL_SENSOR through pymavlink, no other work."""
    from pymavlink.dialects.v20 import common as mavlink2

    ctx = mp.get_context("fork")
    port_q = ctx.Queue()
    peer = ctx.Process(target=_floor_peer, args=(port_q, n), daemon=True)
    peer.start()
    addr = ("127.0.0.1", port_q.get(timeout=30))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    mav, spin = mavlink2.MAVLink(None), default_spin_s(True)
    stamps = []
    for k in range(n):
        stamps.append(time.perf_counter())
        sock.sendto(mav.hil_actuator_controls_encode(4000 * k, [0.5] * 16, 129, 1).pack(mav), addr)
        if not wait_readable([sock], 10.0, spin):
            break
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        parser.parse_buffer(sock.recvfrom(65536)[0])
    peer.join(10)
    sock.close()
    cycle = np.diff(stamps[n // 10:])
    return {"cycle_p50_us": float(np.median(cycle) * 1e6), "cycle_mean_us": float(cycle.mean() * 1e6),
            "max_lockstep_speed_x": float(0.004 / cycle.mean())}


def bench_timer_floor(seconds: float, period_s: float = 0.002) -> dict:
    """A bare loop waking every period_s with select (as the real-time SITL waits): lateness."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    late = []
    due = time.monotonic() + period_s
    for _ in range(round(seconds / period_s)):
        while (now := time.monotonic()) < due:
            select.select([sock], [], [], due - now)
        late.append(now - due)
        due += period_s
    sock.close()
    late_us = np.array(late) * 1e6
    return {"wakeups": len(late), "late_over_period": int((late_us > period_s * 1e6).sum()),
            "late_p50_us": float(np.median(late_us)), "late_p99_us": float(np.percentile(late_us, 99)),
            "late_max_us": float(late_us.max())}


def bench_spin_floor(seconds: float, period_s: float = 0.002) -> dict:
    """A bare loop that never sleeps, reading the clock: the gaps in which this process did not run
    at all (the VM or the kernel ran something else). A gap longer than period_s is a missed
    period for any code, however fast."""
    gaps = []
    prev = time.perf_counter()
    end = prev + seconds
    while prev < end:
        now = time.perf_counter()
        if now - prev > 1e-4:
            gaps.append(now - prev)
        prev = now
    g = np.array(gaps + [0.0]) * 1e6
    return {"seconds": seconds, "gaps_over_period": int((g > period_s * 1e6).sum()),
            "gaps_over_half_period": int((g > period_s * 0.5e6).sum()), "gap_max_us": float(g.max())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicle", default=None, help="default: the vehicle the certificate names")
    p.add_argument("--certificate", default=str(paths.CERTIFICATES / "iris.json"))
    p.add_argument("--policy", default=str(paths.POLICIES / "iris.npz"))
    p.add_argument("--realtime-s", type=float, default=60.0, help="length of the real-time run [s]")
    p.add_argument("--lockstep-s", type=float, default=60.0, help="simulated seconds of the lockstep run")
    p.add_argument("--quick", action="store_true", help="short runs (5 s lockstep, 5 s real time)")
    p.add_argument("--spin-us", type=float, default=None,
                   help="lockstep run: busy-poll window of both processes (default: rossgc's, 2000 on 2+ CPUs)")
    p.add_argument("--realtime-spin-us", type=float, default=0.0,
                   help="real-time run: the service's busy-poll window (default 0, as rossgc serve --no-lockstep)")
    args = p.parse_args(argv)
    if args.quick:
        args.realtime_s = min(args.realtime_s, 5.0)
        args.lockstep_s = min(args.lockstep_s, 5.0)
    args.vehicle = args.vehicle or default_vehicle(args.certificate)
    vehicle = load_vehicle(args.vehicle)
    tmp = Path(tempfile.mkdtemp(prefix="bench_loop_"))
    cert_path, pol_path = Path(args.certificate), Path(args.policy)
    try:
        load_setup(args.vehicle, cert_path, pol_path)  # the shipped pair, if it exists and fits the vehicle
        standin = False
    except StartupError as e:
        print(f"not using {cert_path} / {pol_path}: {e}")
        standin = True
    if standin:
        cert_path = standin_certificate(vehicle, tmp / "cert.json")
        pol_path = standin_policy(tmp / "policy.npz", cert_path)
    cert, policy = load_certificate(cert_path), load_policy(pol_path)
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; vehicle {args.vehicle}; "
          f"{'stand-in' if standin else 'shipped'} certificate and policy {policy.layer_sizes}")
    # five passes: the machine's own stalls land in a pass's tail; each pass is printed, then the least
    rows = bench_compute(vehicle, cert, policy, 12.0, passes=5)
    rows += [("compute noise floor: one identical step repeated", bench_compute_repeat(vehicle, cert, policy)),
             ("UDP loopback sensor->actuator", bench_latency(vehicle, cert, policy, 2000)),
             ("lockstep vs built-in SITL", bench_sitl(args.vehicle, cert, policy, lockstep=True, sensor_rate_hz=250.0,
                                                      seconds=args.lockstep_s, sim_spin_s=default_spin_s(True, args.spin_us),
                                                      service_spin_s=default_spin_s(True, args.spin_us))),
             ("lockstep cycle breakdown, us per cycle", bench_lockstep_breakdown(
                 args.vehicle, cert, policy, min(args.lockstep_s, 10.0), default_spin_s(True, args.spin_us))),
             ("lockstep floor: pymavlink ping-pong, no work", bench_protocol_floor(5000)),
             ("real time 500 Hz", bench_sitl(args.vehicle, cert, policy, lockstep=False, sensor_rate_hz=500.0,
                                             seconds=args.realtime_s, sim_spin_s=0.0,
                                             service_spin_s=args.realtime_spin_us * 1e-6)),
             ("timer floor: bare 2 ms select loop", bench_timer_floor(args.realtime_s)),
             ("spin floor: bare busy loop, never sleeping", bench_spin_floor(args.realtime_s))]
    for name, r in rows:
        print(f"{name:<50} " + ", ".join(f"{k}={v:.1f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
