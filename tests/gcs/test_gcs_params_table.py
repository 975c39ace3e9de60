"""The PX4 parameter table (rossgc_mav/gcs/param_table.py) and its wire encoding (parameters.py):
PX4's names and types, acting parameters tied to the commander's config and ranges, read-only ones
reporting what the service runs with, and INT32 values surviving pymavlink's float field bytewise."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import CommanderConfig
from rossgc_mav.flight.failsafe.policy import GCS_LOSS_ACTIONS, FailsafeConfig
from rossgc_mav.gcs.battery import BatteryParams
from rossgc_mav.gcs.param_table import INT32, INT32_EXACT, REAL32, ParamDef, ParamTable, vehicle_table
from rossgc_mav.gcs.parameters import decode_value, encode_value

# what PX4 declares int32 (or enum / bitmask / boolean: int32 on the wire)
PX4_INT32 = {"NAV_DLL_ACT", "NAV_RCL_ACT", "COM_DL_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "GF_ACTION",
             "RTL_TYPE", "RTL_CONE_ANG", "MAV_SYS_ID", "MAV_COMP_ID", "MAV_TYPE", "SYS_AUTOSTART", "SYS_AUTOCONFIG",
             "SYS_HITL", "SYS_HAS_MAG", "SYS_HAS_BARO", "CBRK_SUPPLY_CHK", "COM_ARM_WO_GPS", "CAL_ACC0_ID",
             "CAL_GYRO0_ID", "CAL_MAG0_ID", "SENS_BOARD_ROT", "BAT1_N_CELLS", "COM_LOW_BAT_ACT"}
# what a ground station or MAVSDK reads (the issue's list, PX4's current BAT1_ names for the pack)
WANTED = {"RTL_RETURN_ALT", "RTL_DESCEND_ALT", "RTL_LAND_DELAY", "NAV_DLL_ACT", "NAV_RCL_ACT", "COM_OF_LOSS_T",
          "COM_OBL_RC_ACT", "COM_DISARM_LAND", "COM_DISARM_PRFLT", "MPC_XY_VEL_MAX", "MPC_XY_CRUISE",
          "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_ACC_HOR", "MPC_TILTMAX_AIR", "MPC_LAND_SPEED",
          "MIS_TAKEOFF_ALT", "GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "MAV_SYS_ID", "MAV_COMP_ID",
          "MAV_TYPE", "SYS_AUTOSTART", "SYS_AUTOCONFIG", "BAT1_N_CELLS", "BAT1_CAPACITY", "BAT1_V_CHARGED",
          "BAT1_V_EMPTY", "BAT_LOW_THR", "BAT_CRIT_THR", "BAT_EMERGEN_THR", "COM_LOW_BAT_ACT", "EKF2_GPS_DELAY",
          "LNDMC_TRIG_TIME", "LNDMC_Z_VEL_MAX", "COM_ARM_WO_GPS", "CBRK_SUPPLY_CHK", "SYS_HITL"}
# where the flown default is not PX4's (each explained in the table's description)
NOT_PX4_DEFAULT = {"MPC_XY_CRUISE", "MPC_LAND_SPEED", "RTL_RETURN_ALT", "GF_MAX_HOR_DIST"}


@pytest.fixture(scope="module")
def table():
    return vehicle_table()


def test_at_least_40_px4_parameters_with_px4_types(table):
    assert len(table) >= 40 and WANTED <= set(table.names)
    assert table.names == tuple(sorted(table.names))  # index order: by name, 0..n-1
    assert [table.index(n) for n in table.names] == list(range(len(table)))
    assert {n for n in table.names if table.definition(n).type == INT32} == PX4_INT32
    assert all(table.definition(n).type == REAL32 for n in set(table.names) - PX4_INT32)


def test_acting_parameters_are_the_commanders_with_its_ranges_and_values(table):
    cfg = CommanderConfig()
    acting = {n for n in table.names if table.definition(n).acting}
    assert acting == set(CommanderConfig.PARAMS)
    for name, (field, lo, hi) in CommanderConfig.PARAMS.items():
        d = table.definition(name)
        assert (d.field, d.min, d.max, d.read_only) == (field, lo, hi, "")
        assert table.value(name) == pytest.approx(getattr(cfg, field), rel=1e-7)
        # the range's ends as the wire carries them (float32) are accepted, by the table and the commander
        for end in (lo, hi):
            wire = float(np.float32(end))
            assert table.refusal(name, wire) == "" and cfg.with_param(name, wire)
    deviating = {n for n in acting if table.definition(n).default != table.definition(n).px4_default}
    assert deviating == NOT_PX4_DEFAULT
    assert all("not PX4's" in table.definition(n).description for n in deviating)


def test_read_only_parameters_say_why_and_are_refused(table):
    for name in table.names:
        d = table.definition(name)
        if not d.acting:
            assert d.read_only and f"{name} read-only: {d.read_only}" == table.refusal(name, d.default)
            assert len(table.refusal(name, d.default)) <= 50  # one STATUSTEXT, no chunks
    assert "read-only" in table.refusal("NAV_DLL_ACT", 3) and "--gcs-loss-action" in table.refusal("NAV_DLL_ACT", 3)
    with pytest.raises(ValueError, match="read-only"):
        table.set("MAV_SYS_ID", 2)
    assert table.refusal("NO_SUCH", 1.0) == "unknown parameter NO_SUCH"


def test_refusals_name_the_range_and_nothing_changes():
    t = vehicle_table()
    assert t.refusal("RTL_RETURN_ALT", 151.0) == "RTL_RETURN_ALT = 151 outside [0, 150]"
    assert all(len(t.refusal(n, 1e6)) <= 50 for n in CommanderConfig.PARAMS)  # one STATUSTEXT
    assert "not a number" in t.refusal("RTL_RETURN_ALT", math.nan)
    with pytest.raises(ValueError, match="outside"):
        t.set("MPC_LAND_SPEED", 9.0)
    assert t.value("MPC_LAND_SPEED") == 0.5
    with pytest.raises(ValueError, match="MIS_TAKEOFF_ALT"):
        t.load({"RTL_RETURN_ALT": 10.0, "MIS_TAKEOFF_ALT": 500.0})
    assert t.value("RTL_RETURN_ALT") == 1.0  # all or nothing


def test_set_rounds_to_float32_calls_on_set_and_feeds_the_commander_config():
    calls = []
    t = vehicle_table(on_set=lambda tab: calls.append(tab.values()["RTL_RETURN_ALT"]))
    assert t.set("RTL_RETURN_ALT", 12.3) == float(np.float32(12.3)) and calls == [float(np.float32(12.3))]
    t.set("MPC_XY_CRUISE", 2.0)
    assert t.changed() == {"RTL_RETURN_ALT": float(np.float32(12.3)), "MPC_XY_CRUISE": 2.0}
    cfg = t.commander_config()
    assert cfg.rtl_return_alt_m == pytest.approx(12.3) and cfg.cruise_speed_m_s == 2.0
    assert cfg.land_speed_m_s == CommanderConfig().land_speed_m_s
    t.set("MPC_XY_CRUISE", 1.0)  # back to the default: no longer "changed"
    assert set(t.changed()) == {"RTL_RETURN_ALT"}


def test_a_table_built_from_a_commander_config_reports_its_values():
    t = vehicle_table(CommanderConfig(takeoff_alt_m=4.0, rtl_return_alt_m=20.0))
    assert t.value("MIS_TAKEOFF_ALT") == 4.0 and t.value("RTL_RETURN_ALT") == 20.0


@pytest.mark.parametrize("action", GCS_LOSS_ACTIONS)
def test_failsafe_parameters_report_the_configured_action(action):
    t = vehicle_table(failsafe=FailsafeConfig(gcs_loss_action=action, gcs_timeout_s=7.0, hold_s=4.0))
    assert t.value("NAV_DLL_ACT") == {"none": 0, "hold": 1, "rtl": 2, "land": 3, "hold_then_land": 3}[action]
    assert t.value("COM_FAIL_ACT_T") == (4.0 if action == "hold_then_land" else 0.0)
    assert t.value("COM_DL_LOSS_T") == 7


def test_no_failsafe_disables_the_link_loss_action():
    assert vehicle_table(failsafe=None).value("NAV_DLL_ACT") == 0
    assert vehicle_table().value("NAV_DLL_ACT") == 2  # rossgc serve's default --gcs-loss-action rtl


def test_battery_land_detector_and_gps_delay_are_the_services():
    b = BatteryParams(n_cells=6, capacity_mah=8000.0, low_thr=0.2)
    t = vehicle_table(battery=b, gps_delay_ms=200.0)
    assert (t.value("BAT1_N_CELLS"), t.value("BAT1_CAPACITY")) == (6, 8000.0)
    assert t.value("BAT_LOW_THR") == pytest.approx(0.2) and t.value("BAT1_V_EMPTY") == pytest.approx(b.v_empty_v)
    assert t.value("EKF2_GPS_DELAY") == 200.0
    assert t.value("LNDMC_TRIG_TIME") == 1.0 and t.value("LNDMC_Z_VEL_MAX") == 0.25
    assert t.value("LNDMC_ROT_MAX") == pytest.approx(20.0)


def test_int32_values_survive_the_float_field_bytewise_through_pymavlink(table):
    """PX4's encoding: the int32's bytes are the float's. Every INT32 value and range end goes through a
    packed and parsed PARAM_VALUE unchanged (a signalling-NaN bit pattern would not: the range excludes them)."""
    enc = mav.MAVLink(None, 1, 1)
    for name in sorted(PX4_INT32):
        d = table.definition(name)
        for v in {table.value(name), d.min, d.max, -1.0}:
            msg = enc.param_value_encode(name.encode(), encode_value(INT32, v), mav.MAV_PARAM_TYPE_INT32, 1, 0)
            got = mav.MAVLink(None).parse_buffer(msg.pack(enc))[0]
            assert struct.unpack("<i", struct.pack("<f", got.param_value))[0] == v
            assert decode_value(INT32, got.param_value) == v
    assert encode_value(INT32, 1) == pytest.approx(1.4e-45, rel=0.01)  # not 1.0: bytewise, not a cast
    assert encode_value(REAL32, 2.5) == 2.5 and decode_value(REAL32, 2.5) == 2.5


def test_a_definition_is_checked():
    ok = dict(name="X_Y", type=REAL32, default=1.0, min=0.0, max=2.0, unit="m", description="", px4_default=1.0)
    ParamDef(**ok, field="takeoff_alt_m")
    for bad, match in ((dict(name="x"), "upper-case"), (dict(name="A" * 17), "1-16"), (dict(type="FLOAT"), "type"),
                       (dict(default=3.0), "outside"), (dict(min=3.0), "min <= max")):
        with pytest.raises(ValueError, match=match):
            ParamDef(**{**ok, **bad}, field="takeoff_alt_m")
    with pytest.raises(ValueError, match="exactly one"):
        ParamDef(**ok)
    with pytest.raises(ValueError, match="INT32"):
        ParamDef(**{**ok, "type": INT32, "default": 1.5}, read_only="x")
    with pytest.raises(ValueError, match="INT32"):  # a signalling NaN's bit pattern
        ParamDef(**{**ok, "type": INT32, "max": INT32_EXACT[1] + 1.0}, read_only="x")
    with pytest.raises(ValueError, match="unique"):
        ParamTable([ParamDef(**ok, field="a"), ParamDef(**ok, field="b")])
