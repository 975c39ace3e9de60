"""The parameter protocol over real loopback UDP: pymavlink ground stations (mavutil connections and
raw sockets) against GcsFace with the real Commander judging the sets. The full PARAM_REQUEST_LIST
download, reads by name and index, a set broadcast to the other ground stations, refusals answered at
once (PARAM_ERROR, the current value, STATUSTEXT), and the parameter file written by accepted sets."""
from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import Commander, CommanderInputs
from rossgc_mav.flight.land_detector import LandDetection
from rossgc_mav.gcs.face import GcsFace
from rossgc_mav.gcs.param_file import attach
from rossgc_mav.gcs.param_table import vehicle_table
from rossgc_mav.gcs.telemetry import Telemetry

INT32_NAMES = {"NAV_DLL_ACT", "COM_DL_LOSS_T", "COM_OBL_RC_ACT", "GF_ACTION", "MAV_SYS_ID", "MAV_COMP_ID",
               "MAV_TYPE", "SYS_AUTOSTART", "SYS_AUTOCONFIG", "SYS_HITL", "CBRK_SUPPLY_CHK", "COM_ARM_WO_GPS",
               "BAT1_N_CELLS", "COM_LOW_BAT_ACT", "NAV_RCL_ACT"}


def _int(wire: float) -> int:
    return struct.unpack("<i", struct.pack("<f", wire))[0]


class Vehicle:
    """The face and the commander, stepped by :meth:`pump` (poll, commander, answer), as the service does."""

    def __init__(self, targets, params=None):
        self.face = GcsFace(targets=targets, params=params)
        self.commander = Commander(None if params is None else params.commander_config())
        self.t = 0.0
        self.verdicts = []

    def pump(self, seconds=0.2):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            cmds = self.face.poll()
            out = self.commander.update(self.t, CommanderInputs(np.zeros(12), True, True, cmds,
                                                                landing=LandDetection.on_ground(self.t)))
            self.face.answer(out.verdicts)
            self.verdicts += out.verdicts
            self.t += 0.01
            time.sleep(0.005)

    def heartbeat(self):
        self.face.publish(Telemetry(time_s=self.t, state=np.zeros(12), armed=False, mode="HOLD",
                                    landed_state="ON_GROUND", estimator_healthy=True, certificate_ok=True,
                                    home_m=np.zeros(3)))


class Station:
    """A ground station on its own UDP port: pymavlink encoder and parser."""

    def __init__(self, system_id=255):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = self.sock.getsockname()
        self.mav = mav.MAVLink(None, srcSystem=system_id, srcComponent=190)
        self.parser = mav.MAVLink(None)
        self.to = None

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.to)

    def set(self, name: str, wire_value: float, kind=mav.MAV_PARAM_TYPE_REAL32):
        self.send(self.mav.param_set_encode(1, 1, name.encode(), wire_value, kind))

    def drain(self) -> list:
        out = []
        self.sock.settimeout(0.01)
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                return out
            out += self.parser.parse_buffer(data) or []

    def close(self):
        self.sock.close()


@pytest.fixture
def two_stations():
    a, b = Station(255), Station(254)
    v = Vehicle([a.addr, b.addr])
    a.to = b.to = v.face.address
    yield v, a, b
    v.face.close()
    a.close()
    b.close()


def test_mavutil_downloads_the_whole_table_with_consistent_indices_and_int32_types():
    port = _free_port()
    v = Vehicle([("127.0.0.1", port)])
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    try:
        v.heartbeat()  # mavutil's udpin answers whoever it heard
        assert gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        gcs.param_fetch_all()
        got, end = [], time.monotonic() + 10
        while time.monotonic() < end and len({m.param_index for m in got}) < len(vehicle_table()):
            v.pump(0.02)
            while (m := gcs.recv_match(type="PARAM_VALUE", blocking=False)) is not None:
                got.append(m)
    finally:
        gcs.close()
        v.face.close()
    n = len(got)
    assert n == len(vehicle_table()) >= 40
    assert {m.param_count for m in got} == {n}
    assert sorted(m.param_index for m in got) == list(range(n))  # each index 0..n-1 once
    by_name = {m.param_id: m for m in got}
    assert len(by_name) == n and set(gcs.params) == set(by_name)  # mavutil's own table too
    ints = {name for name, m in by_name.items() if m.param_type == mav.MAV_PARAM_TYPE_INT32}
    assert INT32_NAMES <= ints and "RTL_RETURN_ALT" not in ints
    assert all(m.param_type in (mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32) for m in got)
    # INT32 values bytewise (PX4), REAL32 as floats
    assert {k: _int(by_name[k].param_value) for k in ("MAV_SYS_ID", "SYS_AUTOSTART", "CBRK_SUPPLY_CHK",
                                                       "NAV_DLL_ACT", "BAT1_N_CELLS")} == \
        {"MAV_SYS_ID": 1, "SYS_AUTOSTART": 4001, "CBRK_SUPPLY_CHK": 894281, "NAV_DLL_ACT": 2, "BAT1_N_CELLS": 4}
    assert by_name["RTL_RETURN_ALT"].param_value == 1.0 and by_name["MIS_TAKEOFF_ALT"].param_value == 2.5


def test_reads_by_name_and_index_and_an_unknown_name_gets_param_error(two_stations):
    v, a, _ = two_stations
    table = vehicle_table()
    a.send(a.mav.param_request_read_encode(1, 1, b"RTL_DESCEND_ALT", -1))
    a.send(a.mav.param_request_read_encode(1, 1, b"", table.index("MAV_SYS_ID")))
    a.send(a.mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    v.pump()
    msgs = a.drain()
    values = {m.param_id: m for m in msgs if m.get_type() == "PARAM_VALUE"}
    assert values["RTL_DESCEND_ALT"].param_value == 30.0
    assert values["RTL_DESCEND_ALT"].param_index == table.index("RTL_DESCEND_ALT")
    assert _int(values["MAV_SYS_ID"].param_value) == 1
    errors = [m for m in msgs if m.get_type() == "PARAM_ERROR"]
    assert [(e.param_id, e.error, e.target_system) for e in errors] == \
        [("NO_SUCH_PARAM", mav.MAV_PARAM_ERROR_DOES_NOT_EXIST, 255)]


def test_an_accepted_set_is_broadcast_to_every_ground_station(two_stations):
    v, a, b = two_stations
    c = Station(253)  # not a target: a peer because it asked for something before
    c.to = v.face.address
    try:
        c.send(c.mav.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1))
        v.pump()
        assert [m.param_value for m in c.drain() if m.get_type() == "PARAM_VALUE"] == [2.5]
        a.set("MIS_TAKEOFF_ALT", 4.0)
        v.pump()
        for station in (a, b, c):  # b and c never asked
            echoed = [m for m in station.drain() if m.get_type() == "PARAM_VALUE"]
            assert [(m.param_id, m.param_value) for m in echoed] == [("MIS_TAKEOFF_ALT", 4.0)]
        assert v.commander.config.takeoff_alt_m == 4.0
    finally:
        c.close()


def test_an_out_of_range_set_is_answered_at_once_with_error_old_value_and_reason(two_stations):
    v, a, b = two_stations
    t0 = time.monotonic()
    a.set("RTL_RETURN_ALT", 500.0)
    v.pump(0.1)
    msgs = a.drain()
    assert time.monotonic() - t0 < 1.0  # no client timeout (MAVSDK's is 3 s)
    kinds = [m.get_type() for m in msgs if m.get_type() in ("PARAM_ERROR", "PARAM_VALUE")]
    assert kinds == ["PARAM_ERROR", "PARAM_VALUE"]  # the error first: MAVSDK would re-send on the old value
    err = next(m for m in msgs if m.get_type() == "PARAM_ERROR")
    assert (err.param_id, err.error) == ("RTL_RETURN_ALT", mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
    assert next(m for m in msgs if m.get_type() == "PARAM_VALUE").param_value == 1.0  # the old value
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert "RTL_RETURN_ALT = 500 outside [0, 150]" in texts
    assert not [m for m in b.drain() if m.get_type() == "PARAM_VALUE"]  # nothing changed: nothing to broadcast
    assert v.commander.config.rtl_return_alt_m == 1.0 and not v.verdicts[-1].accepted


def test_a_read_only_int32_set_sent_bytewise_is_refused_with_its_reason(two_stations):
    v, a, _ = two_stations
    a.set("NAV_DLL_ACT", struct.unpack("<f", struct.pack("<i", 3))[0], mav.MAV_PARAM_TYPE_INT32)
    v.pump(0.1)
    msgs = a.drain()
    err = next(m for m in msgs if m.get_type() == "PARAM_ERROR")
    assert (err.param_id, err.error) == ("NAV_DLL_ACT", mav.MAV_PARAM_ERROR_READ_ONLY)
    value = next(m for m in msgs if m.get_type() == "PARAM_VALUE")
    assert value.param_type == mav.MAV_PARAM_TYPE_INT32 and _int(value.param_value) == 2
    assert "NAV_DLL_ACT read-only: set by --gcs-loss-action" in \
        [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert v.face.counters["refused:param read-only"] == 1 and not v.verdicts  # the commander never saw it


def test_a_type_mismatch_and_an_unknown_name_are_refused(two_stations):
    v, a, _ = two_stations
    a.set("RTL_RETURN_ALT", struct.unpack("<f", struct.pack("<i", 5))[0], mav.MAV_PARAM_TYPE_INT32)
    a.set("NO_SUCH_PARAM", 1.0)
    v.pump(0.1)
    msgs = a.drain()
    errors = [(m.param_id, m.error) for m in msgs if m.get_type() == "PARAM_ERROR"]
    assert errors == [("RTL_RETURN_ALT", 7), ("NO_SUCH_PARAM", mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)]  # 7: TYPE_MISMATCH
    assert [m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"] == [1.0]
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    assert "RTL_RETURN_ALT is REAL32: param_type 6 refused" in texts and "unknown parameter NO_SUCH_PARAM" in texts
    assert v.commander.config.rtl_return_alt_m == 1.0


def test_accepted_sets_are_saved_and_served_after_a_restart(tmp_path):
    path = tmp_path / "vehicle.params"
    a = Station()
    table = vehicle_table()
    attach(path, table)
    v = Vehicle([a.addr], table)
    a.to = v.face.address
    try:
        a.set("RTL_RETURN_ALT", 7.5)
        a.set("MPC_LAND_SPEED", 9.0)  # refused: not saved
        v.pump()
        assert "1\t1\tRTL_RETURN_ALT\t7.5\t9" in path.read_text().splitlines()
        assert "MPC_LAND_SPEED" not in path.read_text()
    finally:
        v.face.close()
    restarted = vehicle_table()
    attach(path, restarted)
    v2 = Vehicle([a.addr], restarted)
    a.to = v2.face.address
    try:
        a.drain()
        a.send(a.mav.param_request_read_encode(1, 1, b"RTL_RETURN_ALT", -1))
        v2.pump()
        assert [m.param_value for m in a.drain() if m.get_type() == "PARAM_VALUE"] == [7.5]
        assert v2.commander.config.rtl_return_alt_m == 7.5
    finally:
        v2.face.close()
        a.close()


def test_a_set_that_cannot_be_saved_stays_accepted_and_is_announced(tmp_path):
    folder = tmp_path / "state"
    folder.mkdir()
    a = Station()
    table = vehicle_table()
    attach(folder / "p.params", table)
    folder.rmdir()
    v = Vehicle([a.addr], table)
    a.to = v.face.address
    try:
        a.set("RTL_RETURN_ALT", 3.0)
        v.pump()
        msgs = a.drain()
        assert [m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"] == [3.0]
        assert any(m.text.startswith("RTL_RETURN_ALT set, not saved") for m in msgs if m.get_type() == "STATUSTEXT")
        assert v.face.counters["param_save_failed"] == 1 and v.commander.config.rtl_return_alt_m == 3.0
    finally:
        v.face.close()
        a.close()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
