"""The parameter file of ``rossgc serve --params`` (rossgc_mav/gcs/param_file.py): a round trip in
QGroundControl's format, MAVProxy's two-field lines, and each malformed file refused naming the file,
the line and the field."""
from __future__ import annotations

import pytest

from rossgc_mav.gcs.param_file import ParamFileError, attach, read, write
from rossgc_mav.gcs.param_table import vehicle_table


def test_round_trip_keeps_the_changed_acting_parameters(tmp_path):
    path = tmp_path / "vehicle.params"
    t = vehicle_table()
    loaded = attach(path, t)  # no file yet: nothing loaded, written at the first set
    assert loaded == {} and not path.exists()
    t.set("RTL_RETURN_ALT", 12.5)
    t.set("MPC_LAND_SPEED", 0.3)
    text = path.read_text()
    assert "1\t1\tRTL_RETURN_ALT\t12.5\t9" in text.splitlines()
    assert "1\t1\tMPC_LAND_SPEED\t0.3\t9" in text.splitlines()  # float32's shortest text, not 0.30000001192
    assert "MIS_TAKEOFF_ALT" not in text  # still the default
    fresh = vehicle_table()
    assert attach(path, fresh) == {"MPC_LAND_SPEED": pytest.approx(0.3), "RTL_RETURN_ALT": 12.5}
    assert fresh.values() == t.values()
    assert fresh.commander_config().rtl_return_alt_m == 12.5
    fresh.set("RTL_RETURN_ALT", 1.0)  # back to the default: it leaves the file
    assert "RTL_RETURN_ALT" not in path.read_text() and "MPC_LAND_SPEED" in path.read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["vehicle.params"]  # no temporary file left


def test_mavproxy_lines_comments_and_a_full_qgc_export_with_read_only_values_load(tmp_path):
    path = tmp_path / "p.params"
    path.write_text("# saved by MAVProxy\nRTL_DESCEND_ALT 12\n\n"
                    "1\t1\tMAV_SYS_ID\t1\t6   # read-only, same value: accepted\n"
                    "1 1 NAV_DLL_ACT 2 6\n1\t1\tBAT_LOW_THR\t0.15\t9\nCOM_DISARM_LAND,5\n")
    assert read(path, vehicle_table()) == {"RTL_DESCEND_ALT": 12.0, "COM_DISARM_LAND": 5.0}


@pytest.mark.parametrize("line,message", [
    ("NO_SUCH 1", r":2: unknown parameter 'NO_SUCH'"),
    ("RTL_RETURN_ALT ten", r":2: RTL_RETURN_ALT: Value 'ten' is not a number"),
    ("RTL_RETURN_ALT 500", r":2: RTL_RETURN_ALT = 500 outside \[0, 150\]"),
    ("RTL_RETURN_ALT nan", r":2: RTL_RETURN_ALT = nan is not a number"),
    ("RTL_RETURN_ALT", r":2: expected 'SYS COMP NAME VALUE TYPE' \(QGroundControl\) or 'NAME VALUE', found 1"),
    ("1\t1\tRTL_RETURN_ALT\t5", r":2: expected .* found 4 fields"),
    ("1\t1\tRTL_RETURN_ALT\t5\t6", r":2: RTL_RETURN_ALT is REAL32 \(Type 9\), found Type '6'"),
    ("2\t1\tRTL_RETURN_ALT\t5\t9", r":2: Vehicle-Id '2' is not this vehicle's MAV_SYS_ID 1"),
    ("1\t100\tRTL_RETURN_ALT\t5\t9", r":2: Component-Id '100' is not this vehicle's MAV_COMP_ID 1"),
    ("NAV_DLL_ACT 3", r":2: NAV_DLL_ACT is read-only \(set by --gcs-loss-action\): it is 2 here, "
                      r"the file says 3"),
    ("MIS_TAKEOFF_ALT 3", r":2: MIS_TAKEOFF_ALT given twice \(first at line 1\)"),
])
def test_a_malformed_file_is_refused_naming_file_line_and_field(tmp_path, line, message):
    path = tmp_path / "bad.params"
    path.write_text(f"MIS_TAKEOFF_ALT 4\n{line}\n")
    t = vehicle_table()
    with pytest.raises(ParamFileError, match=str(path).replace(".", r"\.") + message):
        attach(path, t)
    assert t.value("MIS_TAKEOFF_ALT") == 2.5 and t.on_set is None  # nothing applied


def test_a_file_in_a_missing_folder_or_unreadable_is_refused(tmp_path):
    with pytest.raises(ParamFileError, match="does not exist"):
        read(tmp_path / "no" / "such.params", vehicle_table())
    binary = tmp_path / "binary.params"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ParamFileError, match="cannot be read"):
        read(binary, vehicle_table())


def test_a_failed_write_raises_and_the_set_stands(tmp_path):
    folder = tmp_path / "state"
    folder.mkdir()
    path = folder / "p.params"
    t = vehicle_table()
    attach(path, t)
    t.set("RTL_RETURN_ALT", 5.0)
    path.unlink()
    folder.rmdir()  # the folder went away: the next write fails for real
    with pytest.raises(OSError):
        t.set("RTL_RETURN_ALT", 6.0)
    assert t.value("RTL_RETURN_ALT") == 6.0  # the set stands (the service announces that it was not saved)


def test_write_without_changes_writes_only_the_header(tmp_path):
    path = tmp_path / "p.params"
    write(path, vehicle_table())
    assert all(line.startswith("#") for line in path.read_text().splitlines())
