"""``rossgc sitl`` as a process, flown by a pymavlink lockstep peer."""
import re
import socket
import subprocess
import sys
import time

import pytest

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sitl(*args):
    return subprocess.Popen([sys.executable, "-m", "rossgc_mav.apps.cli", "sitl", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _tcp_connect(port: int, proc):
    while proc.poll() is None:  # until the simulator listens
        try:
            return mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=1, source_component=1)
        except OSError:
            time.sleep(0.1)
    raise AssertionError(proc.communicate()[0])


@pytest.mark.parametrize("transport", ["udp", "tcp"])
def test_lockstep_run_for_a_duration_with_status_lines(transport):
    port = _free_port()
    proc = _sitl(f"--{transport}", f"127.0.0.1:{port}", "--duration", "1.0", "--seed", "1",
                 "--alpha", "fixed:0,0,0,0")
    ap = None
    try:
        ap = (mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
              if transport == "udp" else _tcp_connect(port, proc))
        times = []
        while proc.poll() is None:
            ap.mav.heartbeat_send(2, 12, mavlink2.MAV_MODE_FLAG_SAFETY_ARMED, 0, 4)
            try:
                m = ap.recv_match(type="HIL_SENSOR", blocking=True, timeout=0.2)
            except ConnectionResetError:  # the simulator reached its duration and closed the connection
                break
            if m is not None:
                times.append(m.time_usec)
                ap.mav.hil_actuator_controls_send(m.time_usec, [0.7] * 4 + [0.0] * 12, 128, 1)
        out = proc.communicate(timeout=10)[0]
    finally:
        proc.kill()
        if ap is not None:
            ap.close()
    assert proc.returncode == 0, out
    assert times[:3] == [0, 4000, 8000] and max(times) >= 996_000
    status = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert status and "ARMED" in status[-1] and "sys 1" in status[-1]
    assert re.search(r"^t=\s*[\d.]+s \(\s*[\d.]+x\)", status[-1])  # simulated / wall seconds
    assert f"{transport} 127.0.0.1:{port}, lockstep" in out
    assert "profile realistic: actuation delay 2 periods, GPS delay 200 ms" in out  # the default


def test_realtime_without_peer_keeps_time_and_waits():
    proc = _sitl("--udp", f"127.0.0.1:{_free_port()}", "--realtime", "--duration", "1.5")
    out = proc.communicate(timeout=20)[0]
    assert proc.returncode == 0, out
    status = [ln for ln in out.splitlines() if ln.startswith("t=")]
    assert len(status) >= 1 and "waiting for heartbeat" in status[-1]
    assert float(status[-1].split("s")[0][2:]) >= 1.0


def test_bad_arguments_are_named():
    r = subprocess.run([sys.executable, "-m", "rossgc_mav.apps.cli", "sitl", "--alpha", "fixed:1,2"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "alpha" in r.stderr
    r = subprocess.run([sys.executable, "-m", "rossgc_mav.apps.cli", "sitl", "--vehicle", "nope.toml"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "nope.toml" in r.stdout


def test_realtime_flag_has_one_name_on_both_sides():
    """rossgc sitl --realtime and rossgc serve --no-lockstep: each command takes the other's name too."""
    import argparse

    from rossgc_mav.apps import serve
    from sim import sitl_cli

    for module, dest in ((sitl_cli, "realtime"), (serve, "no_lockstep")):
        p = argparse.ArgumentParser()
        module.add_arguments(p)
        assert getattr(p.parse_args([]), dest) is False
        assert all(getattr(p.parse_args([flag]), dest) is True for flag in ("--realtime", "--no-lockstep"))


def test_profile_defaults_to_realistic_and_takes_overrides():
    import argparse

    from sim import sitl_cli
    from sim.profile import IDEAL, REALISTIC

    p = argparse.ArgumentParser()
    sitl_cli.add_arguments(p)
    assert sitl_cli.profile_from_args(p.parse_args([])) is REALISTIC
    assert sitl_cli.profile_from_args(p.parse_args(["--profile", "ideal"])) is IDEAL
    pr = sitl_cli.profile_from_args(p.parse_args(["--actuation-delay", "3", "--gps-delay-ms", "150", "--wind", "4",
                                                  "--mag-offset-deg", "-1.5"]))
    assert (pr.actuation_delay_periods, pr.gps_delay_s, pr.mag_offset_deg) == (3, 0.15, -1.5)
    assert pr.wind.mean_m_s == 4.0 and pr.wind.gust_m_s == REALISTIC.wind.gust_m_s
    assert sitl_cli.profile_from_args(p.parse_args(["--wind", "0"])).wind is None
    ideal_windy = sitl_cli.profile_from_args(p.parse_args(["--profile", "ideal", "--wind", "2"]))
    assert ideal_windy.wind.mean_m_s == 2.0 and ideal_windy.wind.gust_m_s == 0.0 and ideal_windy.gps_delay_s == 0.0


def test_a_bad_override_is_named():
    r = subprocess.run([sys.executable, "-m", "rossgc_mav.apps.cli", "sitl", "--udp", f"127.0.0.1:{_free_port()}",
                        "--gps-delay-ms", "5000", "--duration", "0.1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "gps_delay_s" in r.stdout
