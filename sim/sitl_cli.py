"""``rossgc sitl``: run the built-in SITL plant as a PX4-protocol simulator (UDP, or TCP listen), or as
an ArduPilot JSON physics backend (``--ardupilot-json 127.0.0.1:9002``, for ``arducopter --model JSON``)."""
from __future__ import annotations

import argparse
import dataclasses
import logging
import time

from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.links.polling import default_spin_s
from rossgc_mav.core.vehicle import VehicleError, load_vehicle

from .ardupilot_json import ArduPilotJsonSim
from .plant import AlphaSpec
from .profile import PROFILES, SimProfile
from .px4_sim import Px4Sim
from .wind import WindSpec


def _addr(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    try:
        if not sep or not host:
            raise ValueError
        return host, int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, found {text!r}") from None


def _alpha(text: str) -> AlphaSpec:
    try:
        return AlphaSpec.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default=str(DEFAULT_VEHICLE), help="vehicle TOML file (default: %(default)s)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--udp", type=_addr, default=("127.0.0.1", 14560), metavar="HOST:PORT",
                       help="UDP address the simulator binds; the autopilot sends to it (default 127.0.0.1:14560)")
    where.add_argument("--tcp", type=_addr, default=None, metavar="HOST:PORT",
                       help="listen on TCP instead (PX4's layout: 127.0.0.1:4560); the autopilot connects")
    where.add_argument("--ardupilot-json", type=_addr, default=None, metavar="HOST:PORT",
                       help="be an ArduPilot JSON physics backend on this UDP address (ArduPilot: 127.0.0.1:9002; "
                            "always lockstep, --physics-rate is the minimum, a multiple of the frame rate)")
    p.add_argument("--realtime", "--no-lockstep", dest="realtime", action="store_true",
                   help="free-running at wall-clock pace instead of lockstep with the autopilot "
                        "(--no-lockstep: the name rossgc serve uses)")
    p.add_argument("--alpha", type=_alpha, default=AlphaSpec("random"), metavar="random|fixed:a,b,c,d|off",
                   help="thrust/torque variation: uniform in the vehicle's box per physics step (default), "
                        "fixed, or off")
    p.add_argument("--alpha-model", choices=("thrust_deviation", "total"), default=None,
                   help="override the vehicle file's alpha model")
    p.add_argument("--seed", type=int, default=None, help="seed for alpha and sensor noise")
    p.add_argument("--physics-rate", type=float, default=1000.0, metavar="HZ", help="physics rate, >= 500 Hz")
    p.add_argument("--spin-us", type=float, default=None, metavar="US",
                   help="lockstep: busy-poll for the autopilot's answer this long before sleeping; real time: poll "
                        "through the last US of each period (default: 2000 in lockstep on 2+ CPUs, else 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds to run (default: until Ctrl-C)")
    unkind = p.add_argument_group("imperfections (sim/profile.py; each override applies to either profile)")
    unkind.add_argument("--profile", choices=sorted(PROFILES), default="realistic",
                        help="realistic (default): actuation delay, late GPS, wind, magnetic offset, sensor "
                             "biases, compliant ground; ideal: none of them")
    unkind.add_argument("--actuation-delay", type=int, default=None, metavar="N",
                        help="control periods before a command acts (realistic: the vehicle's [timing], default 2)")
    unkind.add_argument("--gps-delay-ms", type=float, default=None, metavar="MS",
                        help="age of the state a GPS fix describes, 0-1000 (realistic: 200)")
    unkind.add_argument("--gps-first-fix-s", type=float, default=None, metavar="S",
                        help="simulated time of the first GPS fix, no HIL_GPS before it, 0-600 "
                             "(realistic: 2; jMAVSim: about 9.5)")
    unkind.add_argument("--wind", type=float, default=None, metavar="M_S",
                        help="mean wind speed [m/s] from a seeded direction, gusts as the profile's "
                             "(realistic: 2 m/s, gusts 0.5 m/s; 0: still air)")
    unkind.add_argument("--mag-offset-deg", type=float, default=None, metavar="DEG",
                        help="declination of the simulated field minus the World Magnetic Model's "
                             "(realistic: 1-2 deg, seeded)")


def profile_from_args(args: argparse.Namespace) -> SimProfile:
    """The --profile preset with the overrides given (ValueError for a bad value)."""
    pr = PROFILES[args.profile]
    changes = {}
    if args.actuation_delay is not None:
        changes["actuation_delay_periods"] = args.actuation_delay
    if args.gps_delay_ms is not None:
        changes["gps_delay_s"] = args.gps_delay_ms / 1000.0
    if args.gps_first_fix_s is not None:
        changes["gps_first_fix_s"] = args.gps_first_fix_s
    if args.wind is not None:
        changes["wind"] = dataclasses.replace(pr.wind or WindSpec(), mean_m_s=args.wind) if args.wind else None
    if args.mag_offset_deg is not None:
        changes["mag_offset_deg"] = args.mag_offset_deg
    return dataclasses.replace(pr, **changes) if changes else pr


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if args.ardupilot_json is not None:
        return _run_ardupilot_json(args)
    transport, addr = ("tcp", args.tcp) if args.tcp else ("udp", args.udp)
    vehicle, sim = _open(args.vehicle, f"{transport.upper()} {addr[0]}:{addr[1]}", lambda v: Px4Sim.for_vehicle(
        v, addr, transport=transport, lockstep=not args.realtime, seed=args.seed, alpha=args.alpha,
        alpha_model=args.alpha_model, physics_rate_hz=args.physics_rate, profile=profile_from_args(args),
        spin_s=default_spin_s(not args.realtime, args.spin_us)))
    if sim is None:
        return 2
    mode = "realtime" if args.realtime else "lockstep"
    print(f"rossgc sitl: {vehicle.name} on {transport} {sim.address[0]}:{sim.address[1]}, {mode}, "
          f"physics {1.0 / sim.plant.dt_s:.0f} Hz, sensors {1.0 / sim.sensor_period_s:.0f} Hz, alpha {args.alpha.mode}, "
          f"profile {args.profile}: {_describe(sim)}")
    return _run_with_status(sim, args.duration, _status_line, "simulator")


def _describe(sim: Px4Sim) -> str:
    """The imperfections in force, as measured on the built simulator."""
    wind = sim.plant.wind
    return (f"actuation delay {sim.actuation_delay_periods} periods, GPS delay "
            f"{sim.gps_delay_periods * sim.sensor_period_s * 1e3:.0f} ms, first fix at {sim.gps_first_fix_s:g} s, "
            f"wind "
            f"{'none' if wind is None else f'{wind.spec.mean_m_s:g} m/s gusts {wind.spec.gust_m_s:g} m/s'}, "
            f"sensor drift {'on' if sim.sensors.drift else 'off'}, "
            f"ground {'compliant' if sim.plant.contact else 'rigid'}")


def _open(vehicle_path: str, where: str, make):
    """(vehicle, make(vehicle)), or (None, None) after printing why (bad vehicle or settings, or
    the address cannot be bound)."""
    try:
        vehicle = load_vehicle(vehicle_path)
        return vehicle, make(vehicle)
    except (VehicleError, ValueError) as e:
        print(f"rossgc sitl: {e}")
    except OSError as e:
        print(f"rossgc sitl: cannot bind {where}: {e.strerror}")
    return None, None


def _run_with_status(sim, duration_s: float | None, status_line, what: str) -> int:
    """Run sim in its thread, print status_line(sim, speed_x) every second until it ends or
    Ctrl-C; 1 if the thread died (its error printed), else 0."""
    thread = sim.start_thread(duration_s)
    last = (time.monotonic(), sim.truth.time_s)
    try:
        while thread.is_alive():
            thread.join(1.0)
            now = (time.monotonic(), sim.truth.time_s)
            print(status_line(sim, (now[1] - last[1]) / max(now[0] - last[0], 1e-9)), flush=True)
            last = now
    except KeyboardInterrupt:
        pass
    finally:
        sim.close()
    if sim.error is not None:
        print(f"rossgc sitl: {what} stopped: {sim.error!r}")
        return 1
    return 0


def _status_line(sim: Px4Sim, speed_x: float) -> str:
    """One line of state; speed_x = simulated / wall seconds since the last line."""
    st = sim.stats()
    peer = f"{st.peer[0]}:{st.peer[1]} sys {st.peer_sysid}" if st.peer else "waiting for heartbeat"
    return _line(sim, st.time_s, speed_x, f"{peer}  {'ARMED' if st.armed else 'disarmed'}",
                 f"sensor={st.sensor_sent} act={st.actuator_received} bad={st.malformed}")


def _line(sim, time_s: float, speed_x: float, who: str, counters: str) -> str:
    s = sim.truth.state
    return (f"t={time_s:8.2f}s ({speed_x:5.1f}x)  {who}  pos NWU=({s[0]:+.2f},{s[1]:+.2f},{s[2]:+.2f}) m  "
            f"thrust={sim.truth.thrusts_N.sum():5.2f} N  {counters}  [{time.strftime('%H:%M:%S')}]")


def _run_ardupilot_json(args: argparse.Namespace) -> int:
    addr = args.ardupilot_json
    if args.realtime:
        print("rossgc sitl: --realtime does not apply to --ardupilot-json (ArduPilot's JSON SITL is lockstep)")
        return 2
    def make(v):
        pr = profile_from_args(args)  # ArduPilot simulates its own sensors, delays and field: the plant's part only
        return ArduPilotJsonSim(v, addr, seed=args.seed, alpha=args.alpha, alpha_model=args.alpha_model,
                                min_physics_rate_hz=args.physics_rate, contact=pr.ground_contact, wind=pr.wind)

    vehicle, sim = _open(args.vehicle, f"UDP {addr[0]}:{addr[1]}", make)
    if sim is None:
        return 2
    print(f"rossgc sitl: {vehicle.name} as ArduPilot JSON backend on udp {sim.address[0]}:{sim.address[1]}, "
          f"lockstep, physics >= {args.physics_rate:.0f} Hz, alpha {args.alpha.mode}, profile {args.profile} "
          f"(ground and wind only)", flush=True)
    return _run_with_status(sim, args.duration, _json_status_line, "backend")


def _json_status_line(sim: ArduPilotJsonSim, speed_x: float) -> str:
    st = sim.stats()
    peer = f"{st.peer[0]}:{st.peer[1]} at {st.frame_rate_hz} Hz" if st.peer else "waiting for servo packets"
    return _line(sim, st.time_s, speed_x, peer, f"frames={st.frames} resends={st.resends} resets={st.resets} bad={st.malformed}")
