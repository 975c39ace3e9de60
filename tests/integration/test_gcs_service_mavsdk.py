"""The real thing end to end: MAVSDK-Python 4.x on udpin://0.0.0.0:PORT flies the flight service
(INS EKF on HIL_SENSOR/HIL_GPS, the shipped certificate and policy, the monitor, the failsafe as
``rossgc serve`` has it) against the built-in SITL over loopback UDP in lockstep, through the GCS
face and the commander: take off, land, the land detector's disarm after touchdown, arming again,
a return to launch from 10 m away, and a goto that a GPS dropout pauses and the resume finishes
(through the fault proxy).

Waits run on the SITL's clock (its simulated time); the wall clock only guards against a hang."""
from __future__ import annotations

import asyncio
import math
import socket
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from rossgc_mav.core import paths
from rossgc_mav.artifacts.flight_setup import default_vehicle, load_setup
from rossgc_mav.flight.commander import CommanderConfig
from rossgc_mav.flight.failsafe.policy import FailsafeConfig
from rossgc_mav.flight.stack import build_stack
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.reference import CommandedReference
from rossgc_mav.links.px4 import Px4Link
from sim.fault_proxy import FaultProxy
from sim.profile import PROFILES
from sim.px4_sim import Px4Sim
from pymavlink.dialects.v20 import common as mav

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.telemetry import LandedState  # noqa: E402
from test_gcs_mavsdk import _first  # noqa: E402  (one "first matching telemetry item" helper)

HANG_GUARD_S = 120.0  # wall clock
# Touchdown -> disarm: the land detector's LNDMC_TRIG_TIME (1 s) and COM_DISARM_LAND (2 s), after the
# estimate's vertical speed has fallen below the detector's 0.25 m/s. The ideal SITL's ground is
# rigid and its accelerometer never feels the stop, so the INS filter learns it from GPS (measured:
# disarmed 3.46-5.46 s after touchdown, 14 runs); the realistic profile's compliant ground is felt
# at once (measured 3.04-3.05 s, 12 runs).
SETTLE_S = {"ideal": 3.0, "realistic": 0.5}


class _RecordingReference(CommandedReference):
    """The GCS reference, keeping the commander's (time [s], armed, mode, landed state) of every step."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.steps = []

    def sample_for(self, t_s, est):
        ref = super().sample_for(t_s, est)
        self.steps.append((t_s, self.last.armed, self.last.mode, self.last.landed_state))
        return ref


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def flying_service(request):
    """The SITL (``request.param``: a sim.profile name, default ideal; "ideal+proxy": through the
    fault proxy) and the GCS-mode service in a thread; yields what the tests read: sim, ref (the
    recording CommandedReference), loop, port, proxy (or None)."""
    cert = str(paths.CERTIFICATES / "iris.json")
    setup = load_setup(default_vehicle(cert), cert, str(paths.POLICIES / "iris.npz"))
    profile, _, via = getattr(request, "param", "ideal").partition("+")
    api_port = _free_port()
    sim = Px4Sim.for_vehicle(setup.vehicle, ("127.0.0.1", 0), lockstep=True, seed=0, profile=PROFILES[profile])
    proxy = FaultProxy(sim.address).start() if via == "proxy" else None
    sim.start_thread()
    link = Px4Link(f"udpout:127.0.0.1:{(proxy or sim).address[1]}", lockstep=True)
    n, e, _ = sim.sensors.earth_field_ned
    face = GcsFace(targets=(("127.0.0.1", api_port),))
    stack = build_stack(setup, link, gcs=lambda arming: _RecordingReference(face, arming, certificate_ok=True),
                        mag_declination_rad=math.atan2(e, n), announce=face.announce, failsafe=FailsafeConfig(),
                        keep_history=True, truth=lambda: sim.truth.state,
                        gps_delay_s=PROFILES[profile].gps_delay_s)  # told, as rossgc serve --gps-delay-ms
    stop = threading.Event()
    service = threading.Thread(target=lambda: stack.service.run(wall_timeout_s=300, stop=stop), daemon=True)
    service.start()
    yield SimpleNamespace(sim=sim, ref=stack.commanded, loop=stack.loop, port=api_port, profile=profile,
                          proxy=proxy, alive=service.is_alive)
    stop.set()
    service.join(10)
    stack.commanded.close()
    if proxy is not None:
        proxy.close()
    link.close()
    sim.close()


async def _until(svc, pred, sim_s: float, what: str):
    """Wait until ``pred()`` for at most sim_s [s] of the SITL's time (the wall clock only guards a hang)."""
    t_end, wall_end = svc.sim.truth.time_s + sim_s, time.monotonic() + HANG_GUARD_S
    while not pred():
        t = svc.sim.truth.time_s
        if t > t_end or time.monotonic() > wall_end or not svc.alive():
            raise AssertionError(f"{what}: not within {sim_s} s of SITL time (at t = {t:.2f} s, z = "
                                 f"{svc.sim.truth.state[2]:.2f} m, mode {svc.ref.last and svc.ref.last.mode})")
        await asyncio.sleep(0.02)


async def _connected(sdk, svc):
    """MAVSDK's telemetry and action plugins, once the service reports it armable (the estimate
    converged)."""
    await sdk.add_any_connection(f"udpin://0.0.0.0:{svc.port}")
    system = await asyncio.wait_for(sdk.first_autopilot(timeout_s=15), 20)
    tel = TelemetryAsync(system)
    seen = []
    await _first(tel.subscribe_health(), 30, lambda h: seen.append(h) or (len(seen) >= 3 and h.is_armable),
                 "armable health (estimator converged)")
    # the SITL runs faster than the wall clock: keep COM_DISARM_PRFLT from disarming between the
    # client's arm and its takeoff
    await asyncio.wait_for(ParamAsync(system).set_param_float("COM_DISARM_PRFLT", 60.0), 10)
    return tel, ActionAsync(system)


async def _take_off(svc, tel, act, alt_m: float):
    await asyncio.wait_for(act.set_takeoff_altitude(alt_m), 10)
    await asyncio.wait_for(act.arm(), 10)
    await _first(tel.subscribe_armed(), 5, bool, "armed")
    await asyncio.wait_for(act.takeoff(), 10)
    await _until(svc, lambda: svc.sim.truth.state[2] > alt_m - 0.2, 30, f"climb to {alt_m} m")


async def _flying_north(sdk, svc):
    """Connect, take off to 2 m and start a goto 10 m north; MAVSDK's telemetry and action plugins."""
    tel, act = await _connected(sdk, svc)
    await _take_off(svc, tel, act, 2.0)
    here = await _first(tel.subscribe_position(), 5)
    north = here.latitude_deg + math.degrees(10.0 / 6371008.8)
    await asyncio.wait_for(act.goto_location(north, here.longitude_deg, here.absolute_altitude_m, 0.0), 10)
    return tel, act


async def _land_and_disarm(svc, tel, sim_s: float) -> tuple[float, float]:
    """Wait for touchdown and the disarm; their SITL times [s] (touchdown: the first step whose
    truth is on the ground after the vehicle was last above 0.5 m; disarm: the commander's step)."""
    await _until(svc, lambda: not svc.ref.last.armed, sim_s, "disarmed after landing")
    await _first(tel.subscribe_armed(), 10, lambda a: not a, "MAVSDK sees the disarm")
    assert await _first(tel.subscribe_landed_state(), 5, lambda x: x == LandedState.ON_GROUND, "ON_GROUND")
    hist = svc.loop.history
    above = max(i for i, r in enumerate(hist) if r.truth[2] > 0.5)
    touchdown = next(r.t_s for r in hist[above:] if r.truth[2] <= 0.02)
    return touchdown, next(t for t, armed, _, _ in svc.ref.steps if t > touchdown and not armed)


@pytest.mark.parametrize("flying_service", ["ideal", "realistic"], indirect=True)
def test_mavsdk_flies_lands_disarms_after_touchdown_and_arms_again(flying_service):
    svc = flying_service
    cfg = CommanderConfig()
    t_land = t_disarm = 0.0

    async def fly():
        nonlocal t_land, t_disarm
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            tel, act = await _connected(sdk, svc)
            await _take_off(svc, tel, act, 2.0)
            if svc.profile == "ideal":
                for _ in range(5):  # MAVSDK's position against the SITL truth (NED vs paper NWU z up)
                    pv = await _first(tel.subscribe_position_velocity_ned(), 5)
                    s = svc.sim.truth.state
                    assert abs(-pv.position.down_m - s[2]) < 0.3
                    assert abs(pv.position.north_m - s[0]) < 0.3 and abs(pv.position.east_m + s[1]) < 0.3
                    await asyncio.sleep(0.2)
            t_cmd = svc.sim.truth.time_s
            await asyncio.wait_for(act.land(), 10)
            # the lockstep descent can outrun MAVSDK's landed-state stream, so LANDING itself may pass
            # between two of its messages: MAVSDK must see the vehicle leave IN_AIR; the service's own
            # record (below) must hold LANDING
            await _first(tel.subscribe_landed_state(), 10,
                         lambda x: x in (LandedState.LANDING, LandedState.ON_GROUND), "LANDING or ON_GROUND")
            t_land = next(t for t, _, mode, _ in svc.ref.steps if t >= t_cmd and mode == "LAND")
            touchdown, t_disarm = await _land_and_disarm(svc, tel, 20.0)
            after = t_disarm - touchdown
            print(f"{svc.profile}: touchdown at {touchdown:.2f} s, disarmed {after:.2f} s later")
            assert 0.0 < after <= cfg.disarm_land_s + 1.0 + SETTLE_S[svc.profile]
            assert svc.sim.truth.state[2] < 0.05
            # landed and disarmed: arming again is accepted, and so is the disarm on the ground
            await asyncio.wait_for(act.arm(), 10)
            await _first(tel.subscribe_armed(), 5, bool, "armed again")
            await asyncio.wait_for(act.disarm(), 10)
            await _first(tel.subscribe_armed(), 5, lambda a: not a, "disarmed again")

    asyncio.run(asyncio.wait_for(fly(), 240))
    # from LANDING to the disarm, every step landed: a failsafe at touchdown (should GPS fixes be
    # rejected there) may switch the NN off but neither holds nor turns the landed state to IN_AIR
    landing = [(mode, state) for t, _, mode, state in svc.ref.steps if t_land <= t < t_disarm]
    assert {mode for mode, _ in landing} == {"LAND"} and {state for _, state in landing} <= {"LANDING", "ON_GROUND"}, \
        (set(landing), svc.loop.events)
    assert "LANDING" in {state for _, state in landing}, set(landing)


def test_mavsdk_return_to_launch_from_10_m_away_lands_and_disarms(flying_service):
    svc = flying_service

    async def fly():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            tel, act = await _flying_north(sdk, svc)
            await _until(svc, lambda: svc.sim.truth.state[0] > 9.5, 40, "10 m north")
            await asyncio.wait_for(act.return_to_launch(), 10)
            await _until(svc, lambda: svc.ref.last.mode == "LAND", 40, "back above home, landing")
            await _land_and_disarm(svc, tel, 30.0)

    asyncio.run(asyncio.wait_for(fly(), 240))
    s = svc.sim.truth.state
    assert np.hypot(s[0], s[1]) < 0.5 and s[2] < 0.05 and not svc.ref.last.armed


@pytest.mark.parametrize("flying_service", ["ideal+proxy"], indirect=True)
def test_mavsdk_goto_paused_by_a_gps_dropout_resumes_from_where_the_vehicle_is(flying_service):
    svc = flying_service

    async def fly():
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
            await _flying_north(sdk, svc)
            await _until(svc, lambda: svc.sim.truth.state[0] > 3.0, 20, "3 m north")
            t_drop = svc.sim.truth.time_s  # 1.5 s without GPS: unhealthy, PD hold, failsafe hold
            svc.proxy.drop_type("to_client", mav.MAVLINK_MSG_ID_HIL_GPS, 3600.0)
            await _until(svc, lambda: svc.sim.truth.time_s > t_drop + 1.5, 5, "the GPS dropout")
            assert svc.ref.last.mode == "HOLD" and svc.sim.truth.state[0] < 8.0  # paused on the way
            svc.proxy.clear("to_client")
            await _until(svc, lambda: any("resum" in t for _, t, _ in svc.loop.events), 10, "resume")
            await _until(svc, lambda: svc.sim.truth.state[0] > 9.7 and svc.ref.last.mode == "HOLD", 40,
                         "the goto flown to its end")

    asyncio.run(asyncio.wait_for(fly(), 240))
    texts = [t for _, t, _ in svc.loop.events]
    assert any("NN off, holding" in t for t in texts) and not any("landing" in t for t in texts), texts
    np.testing.assert_allclose(svc.ref.last.reference[0], 10.0, atol=0.5)
    assert svc.ref.last.armed and abs(svc.sim.truth.state[2] - 2.0) < 0.5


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
    assert main(["serve", "--signing-key", str(bad), "--duration", "1"]) == 2  # the face is on by default
    assert "fleet.key" in capsys.readouterr().err
    assert main(["serve", "--no-gcs", "--signing-key", str(bad), "--duration", "1"]) == 2
    assert "needs the ground-station face" in capsys.readouterr().err
