"""``rossgc serve --gcs --params FILE`` as a user runs it (in this process, against the built-in SITL in
lockstep): the file is loaded at start (served and flown by the commander), every accepted PARAM_SET
rewrites it, the read-only failsafe and battery parameters report the command line; a bad file or --params
without --gcs is refused at start (exit 2) naming the file and the line."""
from __future__ import annotations

import socket
import struct
import threading
import time

from pymavlink.dialects.v20 import common as mav

from rossgc_mav.apps import cli
from rossgc_mav.core import paths
from rossgc_mav.core.vehicle import load_vehicle
from sim.px4_sim import Px4Sim


def _int(wire: float) -> int:
    return struct.unpack("<i", struct.pack("<f", wire))[0]


class Station(threading.Thread):
    """A ground station on a target port: once the service's HEARTBEAT comes, reads three parameters,
    sets one, and records every PARAM_VALUE it gets."""

    def __init__(self):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.mav, self.parser = mav.MAVLink(None, 255, 190), mav.MAVLink(None)
        self.values: list = []
        self.done = threading.Event()

    def _recv(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            for m in self.parser.parse_buffer(data) or []:
                yield m, addr

    def run(self):
        vehicle = next(addr for m, addr in self._recv(60) if m.get_type() == "HEARTBEAT")
        for name in (b"RTL_RETURN_ALT", b"NAV_DLL_ACT", b"BAT1_CAPACITY"):
            self.sock.sendto(self.mav.param_request_read_encode(1, 1, name, -1).pack(self.mav), vehicle)
        self.sock.sendto(self.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 3.0, mav.MAV_PARAM_TYPE_REAL32)
                         .pack(self.mav), vehicle)
        for m, _ in self._recv(20):
            if m.get_type() == "PARAM_VALUE":
                self.values.append(m)
            if any(v.param_id == "MIS_TAKEOFF_ALT" for v in self.values) and len(self.values) >= 4:
                break
        self.done.set()


def test_serve_loads_the_params_file_serves_it_and_saves_accepted_sets(tmp_path, capsys):
    path = tmp_path / "vehicle.params"
    path.write_text("# my vehicle\nRTL_RETURN_ALT 9\n")
    vehicle = load_vehicle(paths.DEFAULT_VEHICLE)
    sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), lockstep=True, seed=0)
    sim.start_thread()
    gcs = Station()
    gcs.start()
    try:
        rc = cli.main(["serve", "--sim", f"udpout:127.0.0.1:{sim.address[1]}", "--vehicle", vehicle.source,
                       "--certificate", "none", "--gcs", "--gcs-targets", f"127.0.0.1:{gcs.port}",
                       "--gcs-loss-action", "land", "--params", str(path), "--battery-mah", "250", "--duration", "600",
                       "--wall-timeout", "8", "--spin-us", "0"])
    finally:
        sim.stop()
        sim.close()
    out = capsys.readouterr().out
    assert rc == 0 and f"parameters {path}: RTL_RETURN_ALT=9" in out
    assert gcs.done.is_set()
    got = {m.param_id: m for m in gcs.values}
    assert got["RTL_RETURN_ALT"].param_value == 9.0  # loaded at start
    assert _int(got["NAV_DLL_ACT"].param_value) == 3  # --gcs-loss-action land, PX4's Land mode
    assert got["BAT1_CAPACITY"].param_value == 250.0  # --battery-mah
    assert got["MIS_TAKEOFF_ALT"].param_value == 3.0  # accepted by the commander, echoed
    lines = path.read_text().splitlines()
    assert "1\t1\tRTL_RETURN_ALT\t9.0\t9" in lines and "1\t1\tMIS_TAKEOFF_ALT\t3.0\t9" in lines


def test_serve_refuses_a_bad_params_file_naming_file_and_line(tmp_path, capsys):
    bad = tmp_path / "bad.params"
    bad.write_text("RTL_RETURN_ALT 9\nMPC_XY_CRUISE fast\n")
    assert cli.main(["serve", "--gcs", "--certificate", "none", "--params", str(bad), "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert f"refusing to start: --params {bad}:2: MPC_XY_CRUISE: Value 'fast' is not a number" in err
    assert cli.main(["serve", "--no-gcs", "--certificate", "none", "--params", str(bad), "--duration", "1"]) == 2
    assert "--params needs the ground-station face" in capsys.readouterr().err
    assert cli.main(["serve", "--no-gcs", "--certificate", "none", "--battery-mah", "100", "--duration", "1"]) == 2
    assert "--battery-mah sizes the ground-station face's pack" in capsys.readouterr().err
    assert cli.main(["serve", "--gcs", "--certificate", "none", "--params", str(tmp_path / "no" / "x.params"),
                     "--duration", "1"]) == 2
    assert "does not exist" in capsys.readouterr().err
