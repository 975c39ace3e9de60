"""``rossgc serve``: the flight-control service against a simulator speaking the PX4 simulator
protocol (the autopilot side; the simulator binds the port).

    rossgc serve --sim udpout:127.0.0.1:14560 --vehicle vehicles/iris.toml \\
        --certificate certificates/iris.json --policy policies/iris.npz --log runs/x.mcap \\
        [--source sensors|state] [--setpoint x,y,z,yaw | --trajectory table6 [--trajectory-altitude M]]
        [--duration S]

The ground-station face (MAVLink to 127.0.0.1:14550 and :14540, as PX4 SITL) is on unless
``--no-gcs``: without a reference the vehicle waits for ground stations; with --setpoint /
--trajectory it flies that as a flight from the ground (rossgc_mav/flight/scripted.py: arm once the
estimate has converged, take off, the reference), which a ground station's HOLD, LAND, RTL, mode
change, goto or disarm takes over. ``--in-air`` takes over a vehicle already flying (armed at once,
no face). ``--battery-mah N`` sizes the face's simulated pack (BAT1_CAPACITY; rossgc_mav/gcs/battery.py):
with COM_LOW_BAT_ACT set, a small one tries the battery failsafe in a short flight.

``--sim ardupilot-json:HOST:PORT`` flies an ArduPilot JSON physics backend instead
(rossgc_mav/links/ardupilot.py), with ``--source state``: the backend sends no sensor stream the
INS needs. The vehicle defaults to the one the certificate names. Every socket binds loopback
unless ``--sim-bind`` / ``--gcs-bind`` name another local address (a simulator or ground
station elsewhere needs one).

Refuses to start (exit 2, one line naming the file and the problem) when the vehicle,
certificate or policy file is invalid, the certificate was made for another vehicle file or
nominal gain, it says ``verified: false``, or the policy's Lipschitz bound exceeds the
certificate's L (or the policy names another certificate); likewise for ``--source sensors``
with an ArduPilot JSON backend and for a non-loopback peer without a bind address. Without
--policy it flies PD only. Exit status: 0 after a flight (to --duration or --wall-timeout, or
stopped by Ctrl-C / SIGTERM between two steps: the simulator is disarmed and the log closed); 1
when no sensor data came, the simulator could not be reached, fell silent or closed the link; 2
when it refused to start.
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import ipaddress
import math
import signal
import socket
import sys
import threading
from pathlib import Path

from rossgc_mav.core import geomag
from rossgc_mav.core import paths
from rossgc_mav.flight import reference as refmod
from rossgc_mav.artifacts.certificate import Certificate
from rossgc_mav.artifacts.flight_setup import StartupError, default_vehicle, load_setup
from rossgc_mav.flight.estimation.estimators import ESTIMATORS
from rossgc_mav.flight.failsafe.policy import GCS_LOSS_ACTIONS, FailsafeConfig
from rossgc_mav.core.geodetic import GeoOrigin
from rossgc_mav.links.polling import default_spin_s
from rossgc_mav.links.px4 import STATE_ALT_MODES
from rossgc_mav.gcs.battery import BatteryParams
from rossgc_mav.gcs.param_file import ParamFileError, attach
from rossgc_mav.gcs.param_table import vehicle_table
from rossgc_mav.gcs.signing import SigningConfig, SigningError, load_key

__all__ = ["add_arguments", "build_reference", "run"]

EXIT_REFUSED = 2
EXIT_NO_FLIGHT = 1  # no sensor data came, or the simulator fell silent
DEFAULT_CERTIFICATE = paths.CERTIFICATES / "iris.json"
DEFAULT_POLICY = paths.POLICIES / "iris.npz"
SENSOR_PERIOD_S = 1.0 / 250.0  # lookahead of trajectory targets: one PX4-simulator sensor period
LOOPBACK = "127.0.0.1"


def build_reference(setpoint: str | None, trajectory: str | None, certificate: Certificate | None,
                    governor_fraction: float | None, speed_m_s: float = 1.0,
                    trajectory_altitude_m: float = 0.0) -> refmod.PathReference:
    """--setpoint "x,y,z,yaw" (m, m, m, rad; paper frame) or --trajectory NAME (one of
    reference.PATHS, flown trajectory_altitude_m [m] up); with a governor fraction (and a
    certificate) the move is governed on V <= fraction * c."""
    gov = None
    if governor_fraction is not None:
        if certificate is None:
            raise StartupError("--governor needs a certificate (it keeps V <= fraction * c)")
        if not 0 < governor_fraction <= 1:
            raise StartupError(f"--governor must lie in (0, 1], found {governor_fraction}")
        gov = refmod.Governor(certificate.P, certificate.level, governor_fraction)
    if trajectory is not None:
        if trajectory not in refmod.PATHS:
            raise StartupError(f"--trajectory must be one of {', '.join(refmod.PATHS)}, found {trajectory!r}")
        if not math.isfinite(trajectory_altitude_m):
            raise StartupError(f"--trajectory-altitude must be a number of metres, found {trajectory_altitude_m}")
        kind, target, yaw = trajectory, (0.0, 0.0, 0.0), 0.0
    else:
        if trajectory_altitude_m != 0.0:
            raise StartupError("--trajectory-altitude moves a --trajectory; a --setpoint carries its own height")
        x, y, z, yaw = _parse_setpoint(setpoint or "0,0,0,0")
        kind, target = "setpoint" if gov is None else "line", (x, y, z)  # governed: a line from the first estimate
    spec = refmod.ReferenceSpec(target_m=target, yaw_rad=yaw, speed_m_s=speed_m_s, lookahead_s=SENSOR_PERIOD_S,
                                altitude_m=trajectory_altitude_m, governor=gov)
    return refmod.make_reference(kind, spec)


def _parse_targets(text: str) -> tuple[tuple[str, int], ...]:
    out = []
    for item in text.split(","):
        host, _, port = item.strip().rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise StartupError(f"--gcs-targets: expected host:port[,host:port], found {item!r}")
        out.append((host, int(port)))
    return tuple(out)


def _gps_delay_ms(text: str) -> float:
    """--gps-delay-ms: a delay in [0, 1000) ms (to the estimators a fix over a second old is stale)."""
    ms = float(text)
    if not 0.0 <= ms < 1000.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1000) ms, found {text}")
    return ms


def _battery_mah(text: str) -> float:
    """--battery-mah: a capacity in [1, 100000] mAh (BAT1_CAPACITY's range here)."""
    mah = float(text)
    if not 1.0 <= mah <= 100000.0:
        raise argparse.ArgumentTypeError(f"must be in [1, 100000] mAh, found {text}")
    return mah


def _parse_setpoint(text: str) -> tuple[float, float, float, float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 4 or not all(map(math.isfinite, vals)):
        raise StartupError(f"--setpoint must be x,y,z,yaw (4 finite numbers: m, m, m, rad), found {text!r}")
    return vals[0], vals[1], vals[2], vals[3]


def _source(source: str | None, json_backend: bool) -> str:
    """The estimator source: --source, else "sensors"; an ArduPilot JSON backend needs "state" (it
    sends no HIL_GPS / HIL_SENSOR-style stream: the INS would never become healthy)."""
    if not json_backend:
        return source or "sensors"
    if source == "sensors":
        raise StartupError("--source sensors cannot fly --sim ardupilot-json: the JSON backend sends no GPS, "
                           "magnetometer or barometer for the INS; use --source state (the default there)")
    return "state"


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


def _bind_address(peers: list[str], bind: str | None, option: str) -> str:
    """The local address a socket that sends to ``peers`` (hosts) binds: ``bind`` (the value of
    ``option``) if given, else loopback, refused for a peer elsewhere (it would not be reached)."""
    far = [h for h in peers if not _is_loopback(h)]
    if bind is None and far:
        raise StartupError(f"{far[0]} is not a loopback address: give {option} with a local address of this "
                           "machine (e.g. 0.0.0.0: every interface) to reach it")
    return LOOPBACK if bind is None else bind


def _sim_bind(sim: str, json_backend: tuple[str, int] | None, bind: str | None) -> str:
    """--sim-bind for the simulator link: it applies to ardupilot-json: and udpout: links."""
    scheme, _, rest = sim.partition(":")
    if json_backend is None and scheme != "udpout":
        if bind is not None:
            raise StartupError(f"--sim-bind applies to udpout: and ardupilot-json: links ({scheme}: binds the "
                               "address it names, or connects as a client)")
        return LOOPBACK
    return _bind_address([json_backend[0] if json_backend else rest.rpartition(":")[0]], bind, "--sim-bind")


def _declination(args, source: str, home: GeoOrigin | None):
    """(declination [rad] or None, on_home hook or None) for the INS filter: --mag-declination-deg,
    else the World Magnetic Model at --home, else at the first fix (the filter waits for it)."""
    if args.mag_declination_deg is not None:
        return math.radians(args.mag_declination_deg), None
    if source != "sensors":
        return 0.0, None
    if home is not None:
        try:
            d = geomag.declination_rad(home)
        except ValueError as e:
            raise StartupError(f"magnetic declination at --home: {e}") from None
        print(f"rossgc serve: magnetic declination {math.degrees(d):+.2f} deg ({geomag.MODEL} at --home)")
        return d, None

    def on_home(h: GeoOrigin, estimator, announce) -> None:
        try:
            d, how = geomag.declination_rad(h), geomag.MODEL
        except ValueError as e:
            d, how = 0.0, f"{e}; 0 used, give --mag-declination-deg"
        text = f"mag declination {math.degrees(d):+.2f} deg ({how}) at {h.lat_deg:.5f},{h.lon_deg:.5f}"
        estimator.set_mag_declination(d)
        print(f"rossgc serve: {text}", flush=True)
        announce(text[:50], 6)

    return None, on_home


def _parse_home(text: str | None) -> GeoOrigin | None:
    if text is None:
        return None
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise StartupError(f"--home must be lat,lon,alt (deg, deg, m AMSL), found {text!r}") from None
    return GeoOrigin(lat, lon, alt)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sim", default="udpout:127.0.0.1:14560",
                   help="simulator link, pymavlink form (default udpout:127.0.0.1:14560; tcp:127.0.0.1:4560), "
                        "or ardupilot-json:HOST:PORT for an ArduPilot JSON physics backend (implies --source state)")
    p.add_argument("--sim-bind", default=None, metavar="ADDR",
                   help="local address the udpout: / ardupilot-json: socket binds (default 127.0.0.1; a simulator "
                        "on another machine needs one, e.g. 0.0.0.0)")
    p.add_argument("--vehicle", default=None,
                   help="vehicle TOML (default: the one the certificate names, else vehicles/iris.toml)")
    p.add_argument("--certificate", default=None,
                   help=f"certificate JSON (default {DEFAULT_CERTIFICATE} when it exists; 'none': PD only, "
                        "no monitor)")
    p.add_argument("--policy", default=None, help="policy .npz; without it the service flies PD only")
    p.add_argument("--log", default=None, help="write the flight log (MCAP) here")
    p.add_argument("--log-raw", action="store_true", help="also log every received MAVLink message")
    p.add_argument("--source", choices=tuple(ESTIMATORS), default=None,
                   help="estimate from HIL_SENSOR+HIL_GPS (INS EKF; the default) or from HIL_STATE_QUATERNION (KF; "
                        "the default and only choice with --sim ardupilot-json)")
    p.add_argument("--state-alt", choices=STATE_ALT_MODES, default="auto",
                   help="what HIL_STATE_QUATERNION.alt holds: amsl (MAVLink's definition), ned-z-mm (jMAVSim: its "
                        "local NED z in mm) or auto (default): decided once, the reading that puts a state "
                        "message within 10 m of the latest HIL_GPS altitude (else the home's) when the other does "
                        "not; state messages wait until then")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--setpoint", default=None, help="x,y,z,yaw [m, m, m, rad], paper frame (NWU); default 0,0,0,0")
    g.add_argument("--trajectory", choices=refmod.PATHS, default=None,
                   help="'table6': the paper's min-snap S-trajectory")
    p.add_argument("--trajectory-altitude", type=float, default=0.0, metavar="M",
                   help="fly --trajectory this many metres up (paper z, default 0: the waypoints' own height; "
                        "from the ground, e.g. 2: it climbs first)")
    p.add_argument("--in-air", action="store_true",
                   help="take over a vehicle already flying (a simulator started in the air, as the paper's runs): "
                        "armed from the start, the reference flown at once. Default: a flight from the ground - "
                        "motors off until the estimate has converged, then arm, take off to the reference's "
                        "start height (when it is 0.5 m up or more), hover 1 s and fly the reference")
    face = p.add_mutually_exclusive_group()
    face.add_argument("--gcs", action="store_true",
                      help="the ground-station face (the default, as PX4 SITL: MAVLink to 127.0.0.1:14550 and "
                           ":14540): ground stations / APIs see the vehicle and command it - arm, takeoff, land, "
                           "setpoints, missions; with --setpoint / --trajectory they still get telemetry and their "
                           "HOLD, LAND, RTL, mode change, goto or disarm take over from the scripted flight")
    face.add_argument("--no-gcs", action="store_true",
                      help="no ground-station face: only the scripted flight (--setpoint / --trajectory, default "
                           "the origin) flies")
    p.add_argument("--gcs-targets", default="127.0.0.1:14550,127.0.0.1:14540",
                   help="the face's: where telemetry goes (default %(default)s)")
    p.add_argument("--gcs-bind", default=None, metavar="ADDR",
                   help="the face's local address of its socket (default 127.0.0.1; targets on another machine "
                        "need one, e.g. 0.0.0.0)")
    p.add_argument("--signing-key", default=None,
                   help="the face's MAVLink 2 signing key file (64 hex digits or base64); commands, setpoints "
                        "and missions must then be signed")
    p.add_argument("--params", default=None, metavar="FILE",
                   help="the face's parameter file (QGroundControl's format), read at start and written after "
                        "every accepted PARAM_SET (created then if missing); a bad file is refused")
    p.add_argument("--battery-mah", type=_battery_mah, default=None, metavar="MAH",
                   help="the face's simulated pack capacity, 1-100000 mAh (BAT1_CAPACITY, read-only; default "
                        "5000): a small one runs out in a short flight, to try COM_LOW_BAT_ACT")
    p.add_argument("--no-failsafe", action="store_true",
                   help="no failsafe (stale data > 0.1 s: PD hold; > 0.5 s or diverged: hover 5 s then land)")
    p.add_argument("--gcs-loss-action", choices=GCS_LOSS_ACTIONS, default="rtl",
                   help="with --gcs: what a 5 s ground-station link loss in the air does (PX4 NAV_DLL_ACT)")
    p.add_argument("--governor", type=float, default=None, metavar="FRACTION",
                   help="reference governor: move the setpoint only as fast as keeps V <= FRACTION * c")
    p.add_argument("--duration", type=float, default=None, help="seconds of sensor time to fly (default: forever)")
    p.add_argument("--wall-timeout", type=float, default=None, help="stop after this many wall-clock seconds")
    p.add_argument("--home", default=None, help="geodetic origin lat,lon,alt (default: the first fix)")
    p.add_argument("--mag-declination-deg", type=float, default=None,
                   help="magnetic declination [deg], east positive (default: the World Magnetic Model at --home, "
                        "else at the first GPS fix; jMAVSim's fixed field: about 2.7)")
    p.add_argument("--gps-delay-ms", type=_gps_delay_ms, default=0.0, metavar="MS",
                   help="how long before its time stamp a GPS fix was measured, 0-999 ms (PX4's EKF2_GPS_DELAY; "
                        "jMAVSim stamps its 200 ms old fixes when it sends them: 200)")
    p.add_argument("--no-lockstep", "--realtime", dest="no_lockstep", action="store_true",
                   help="do not set the lockstep flag: for a simulator running in real time "
                        "(--realtime: the name rossgc sitl uses)")
    p.add_argument("--spin-us", type=float, default=None, metavar="US",
                   help="busy-poll the simulator link this long before sleeping (default: 2000 in lockstep on a "
                        "machine with 2+ CPUs, else 0): saves the CPU wake-up on every hand-off; the simulator "
                        "must be another process")


def run(args: argparse.Namespace) -> int:
    from rossgc_mav.flight.log.flightlog import FlightLog
    from rossgc_mav.flight.stack import build_stack
    from rossgc_mav.links.px4 import Px4Link

    cert_path = args.certificate
    if cert_path is None and DEFAULT_CERTIFICATE.exists():
        cert_path = str(DEFAULT_CERTIFICATE)
    elif cert_path == "none":
        cert_path = None
    from rossgc_mav.links.ardupilot import ArduPilotJsonLink, parse_sim

    vehicle_path = args.vehicle or (default_vehicle(cert_path) if cert_path else str(paths.DEFAULT_VEHICLE))
    try:
        setup = load_setup(vehicle_path, cert_path, args.policy)
        reference = build_reference(args.setpoint, args.trajectory, setup.certificate, args.governor,
                                    trajectory_altitude_m=args.trajectory_altitude)
        home = _parse_home(args.home)
        try:
            json_backend = parse_sim(args.sim)
        except ValueError as e:
            raise StartupError(f"--sim {e}") from None
        source = _source(args.source, json_backend is not None)
        sim_bind = _sim_bind(args.sim, json_backend, args.sim_bind)
        declination, on_home = _declination(args, source, home)
        if args.in_air and args.gcs:
            raise StartupError("--in-air takes over a flying vehicle without the commander: it runs no ground-station "
                               "face (drop --gcs)")
        args.gcs = not (args.no_gcs or args.in_air)  # the face is on by default, as in PX4 SITL
        gcs_targets = _parse_targets(args.gcs_targets) if args.gcs else None
        gcs_bind = _bind_address([h for h, _ in gcs_targets], args.gcs_bind, "--gcs-bind") if args.gcs else None
        signing = None
        if args.signing_key:
            if not args.gcs:
                raise StartupError("--signing-key needs the ground-station face (it signs that link; not with --no-gcs / --in-air)")
            try:
                signing = SigningConfig(load_key(args.signing_key))
            except SigningError as e:
                raise StartupError(str(e)) from None
        failsafe = None if args.no_failsafe else FailsafeConfig(gcs_loss_action=args.gcs_loss_action)
        if args.battery_mah is not None and not args.gcs:
            raise StartupError("--battery-mah sizes the ground-station face's pack (not with --no-gcs / --in-air)")
        battery = BatteryParams() if args.battery_mah is None else BatteryParams(capacity_mah=args.battery_mah)
        params = vehicle_table(failsafe=failsafe, battery=battery, gps_delay_ms=args.gps_delay_ms) if args.gcs \
            else None
        if args.params:
            if not args.gcs:
                raise StartupError("--params needs the ground-station face (not with --no-gcs / --in-air)")
            try:
                loaded = attach(args.params, params)
            except ParamFileError as e:
                raise StartupError(f"--params {e}") from None
            print(f"rossgc serve: parameters {args.params}: " + (", ".join(f"{k}={v:g}" for k, v in loaded.items())
                                                                 or "none set (written at the first PARAM_SET)"))
    except StartupError as e:
        print(f"rossgc serve: refusing to start: {e}", file=sys.stderr)
        return EXIT_REFUSED
    if setup.certificate is None:
        print("rossgc serve: no certificate: PD only, V not monitored", file=sys.stderr)
    try:
        if json_backend is not None:  # ArduPilot's JSON SITL backend speaks no MAVLink (links/ardupilot.py)
            link = ArduPilotJsonLink(json_backend, bind=sim_bind)
        else:
            link = Px4Link(args.sim, lockstep=not args.no_lockstep, home=home, state_alt=args.state_alt,
                           bind=sim_bind, spin_s=default_spin_s(not args.no_lockstep, args.spin_us))
    except OSError as e:  # a TCP simulator not listening, a bind address not of this machine
        print(f"rossgc serve: cannot open the simulator link {args.sim}: {e.strerror or e}", file=sys.stderr)
        return EXIT_NO_FLIGHT
    log = None
    if args.log:
        Path(args.log).parent.mkdir(parents=True, exist_ok=True)
        log = FlightLog(args.log)
    announce, gcs = link.send_statustext, None
    scripted = args.setpoint is not None or args.trajectory is not None
    if not args.gcs and not args.in_air:
        gcs = _scripted_flight(reference, setup)
    if args.gcs:
        from rossgc_mav.flight.scripted import FlightScript
        from rossgc_mav.gcs.face import GcsFace
        from rossgc_mav.gcs.reference import CommandedReference

        face = GcsFace(bind=gcs_bind, targets=gcs_targets, signing=signing, params=params, battery=battery)
        announce = face.announce
        gcs = functools.partial(CommandedReference, face, certificate_ok=setup.certificate is not None,
                                config=params.commander_config(),
                                script=FlightScript(reference, _flight_plan(reference)) if scripted else None)
    stack = build_stack(setup, link, None if gcs else reference, gcs=gcs, source=source,
                        mag_declination_rad=declination, gps_delay_s=args.gps_delay_ms * 1e-3,
                        failsafe=failsafe,
                        log=log, log_raw=args.log_raw, announce=announce,
                        on_home=on_home and (lambda h, estimator: on_home(h, estimator, announce)))
    print(f"rossgc serve: {args.sim}, {'real time' if args.no_lockstep else 'lockstep'}: waiting for the "
          "simulator's sensor data (rossgc sitl, jMAVSim, Gazebo ...); Ctrl-C stops and disarms", flush=True)
    stop = threading.Event()
    try:
        with _stop_on_signals(stop):
            summary = stack.service.run(args.duration, wall_timeout_s=args.wall_timeout, stop=stop)
    finally:
        if log is not None:
            log.close()
        link.close()
    stopped_by = "signal" if summary.stopped_by == "stop" else summary.stopped_by
    print(f"rossgc serve: {summary.steps} steps, {summary.sim_time_s:.2f} s sensor time in "
          f"{summary.wall_time_s:.2f} s; mode {summary.final_mode}; fallbacks {summary.fallbacks}; "
          f"V<=c {'-' if math.isnan(summary.certified_fraction) else f'{100 * summary.certified_fraction:.1f}'} "
          f"% of steps; drops {summary.link_drops or 0}; dropped samples answered {summary.answered_drops}; "
          f"GPS resets {summary.gps_resets} ({summary.gps_rejected} fixes rejected); stopped by {stopped_by}")
    if summary.steps == 0:
        print(f"rossgc serve: no sensor data from the simulator at {args.sim} in {summary.wall_time_s:.1f} s",
              file=sys.stderr)
        return EXIT_NO_FLIGHT
    return EXIT_NO_FLIGHT if summary.stopped_by in ("link silent", "link closed") else 0


TAKEOFF_MIN_M = 0.5  # a reference starting lower than this is flown without a takeoff [m]


def _flight_plan(reference: refmod.PathReference):
    """A flight from the ground for ``reference`` (rossgc_mav/flight/scripted.py): a takeoff to the
    reference's start height when it is TAKEOFF_MIN_M up or more, 1 s of hover, then the reference."""
    from rossgc_mav.flight.scripted import FlightPlan

    start_z = float(reference.state_at(0.0)[2])
    return FlightPlan(start_z if start_z >= TAKEOFF_MIN_M else None, hover_s=1.0)


def _scripted_flight(reference: refmod.PathReference, setup):
    """The factory of that flight with no ground-station face (--no-gcs): arming once the estimate has
    converged (PD alone needs no certificate)."""
    from rossgc_mav.flight.scripted import ScriptedFlight

    may_arm = setup.certificate is not None or setup.policy is None
    return lambda arming: ScriptedFlight(arming, reference, _flight_plan(reference), certificate_ok=may_arm)


@contextlib.contextmanager
def _stop_on_signals(stop: threading.Event):
    """SIGINT (Ctrl-C) and SIGTERM end the run between two steps (the service disarms the
    simulator and closes the log) instead of interrupting a step; the old handlers come back after."""
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield
        return
    # an ignored SIGINT stays ignored (a background job of a shell), as Python itself does
    signals = [sig for sig in (signal.SIGINT, signal.SIGTERM) if signal.getsignal(sig) is not signal.SIG_IGN]
    old = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in signals}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
