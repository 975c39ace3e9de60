"""MAVProxy (real, headless, scripted on stdin) against GcsFace + Commander + the closed-loop
model, connected the way a PX4 SITL user connects a ground station: udpin on the GCS port."""
from __future__ import annotations

import shutil
import signal
import subprocess
import threading
import time

import pytest

from rossgc_mav.gcs.param_table import vehicle_table

from gcs_harness import Harness, free_udp_port


MAVPROXY = shutil.which("mavproxy.py")  # the test extras install it; missing is a failure, not a skip


def test_mavproxy_is_installed():
    assert MAVPROXY is not None, "mavproxy.py not on PATH: pip install -e '.[test]'"


class MavProxy:
    """mavproxy.py in a subprocess; stdin for commands, stdout collected by a thread."""

    def __init__(self, port: int, workdir):
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={workdir}", "--nowait"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=workdir)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line)

    def send(self, command: str):
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def wait_output(self, text: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for line in list(self.lines):
                if text in line:
                    return line
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy did not print {text!r} within {timeout_s} s; output:\n{''.join(self.lines)}")

    def close(self):
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.stdin.close()
                self.proc.wait(5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.send_signal(signal.SIGINT)
                try:
                    self.proc.wait(5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(5)


@pytest.fixture
def mavproxy_and_vehicle(vehicle, tmp_path, request):
    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)], **getattr(request, "param", {})) as h:
        mp = MavProxy(port, tmp_path)
        try:
            yield mp, h
        finally:
            mp.close()


def test_mavproxy_sees_the_vehicle_reads_parameters_arms_and_disarms(mavproxy_and_vehicle):
    mp, h = mavproxy_and_vehicle
    mp.wait_output("Detected vehicle 1:1", 20)
    h.wait_for(lambda t, s, o: h.face.gcs_heartbeats, 10, "MAVProxy heartbeat")
    # PX4 custom mode AUTO.LOITER decoded by MAVProxy's PX4 mode table, params over PARAM_* (FTP is NAKed)
    mp.wait_output("Mode LOITER", 10)
    mp.wait_output(f"Received {len(vehicle_table())} parameters", 20)
    mp.send("arm throttle")
    h.wait_for(lambda t, s, o: o.armed, 10, "armed by MAVProxy")
    mp.wait_output("COMPONENT_ARM_DISARM: ACCEPTED", 10)
    mp.wait_output("ARMED", 10)
    mp.send("disarm")
    h.wait_for(lambda t, s, o: not o.armed, 10, "disarmed by MAVProxy")
    mp.wait_output("DISARMED", 10)
    assert h.face.counters["malformed"] == 0


@pytest.mark.parametrize("mavproxy_and_vehicle", [{"certificate_ok": False}], indirect=True)
def test_mavproxy_arm_denied_without_certificate_shows_reason(mavproxy_and_vehicle):
    mp, h = mavproxy_and_vehicle
    mp.wait_output("Detected vehicle 1:1", 20)
    h.wait_for(lambda t, s, o: h.face.gcs_heartbeats, 10, "MAVProxy heartbeat")
    mp.send("arm throttle")
    mp.wait_output("COMPONENT_ARM_DISARM: DENIED", 10)
    mp.wait_output("arming denied: no valid stability certificate", 10)
    _, _, out = h.snapshot()
    assert not out.armed


def test_mavproxy_takeoff_and_land_by_command(mavproxy_and_vehicle):
    """MAVProxy 1.8.75's ``mode NAME`` crashes on any PX4-type vehicle (it passes pymavlink's px4_map
    tuple as one float: "required argument is not a float"), so modes go by ``long DO_SET_MODE``;
    NAV_TAKEOFF's param7 is AMSL, as on PX4."""
    mp, h = mavproxy_and_vehicle
    mp.wait_output("Detected vehicle 1:1", 20)
    h.wait_for(lambda t, s, o: h.face.gcs_heartbeats, 10, "MAVProxy heartbeat")
    mp.send("arm throttle")
    h.wait_for(lambda t, s, o: o.armed, 10, "armed by MAVProxy")
    mp.send(f"long NAV_TAKEOFF 0 0 0 0 0 0 {h.face.origin.alt_m + 2.5}")
    mp.wait_output("NAV_TAKEOFF: ACCEPTED", 10)
    mp.wait_output("Mode TAKEOFF", 10)
    _, _, out = h.wait_for(lambda t, s, o: s[2] > 0.3, 20, "climbing")
    assert out.mode == "TAKEOFF"
    mp.send("long DO_SET_MODE 1 4 6")  # custom mode enabled, AUTO, LAND
    mp.wait_output("DO_SET_MODE: ACCEPTED", 10)
    mp.wait_output("Mode LAND", 10)
    h.wait_for(lambda t, s, o: o.mode == "LAND", 5, "LAND")
