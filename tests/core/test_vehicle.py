import pytest

from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import Vehicle, VehicleError, parse_vehicle

RAW = DEFAULT_VEHICLE.read_text()


def test_table_values(vehicle):
    assert vehicle.mass_kg == 1.5 and vehicle.inertia_kg_m2 == (2.9125e-2, 2.9125e-2, 5.5225e-2)
    assert vehicle.pd_gains.Kz == 0.1 and vehicle.alpha_upper == (0.05,) * 4
    assert len(vehicle.sha256) == 64


@pytest.mark.parametrize("old,new,field", [
    ("mass_kg = 1.5", "mass_kg = -1.5", "mass_properties.mass_kg"),
    ("mass_kg = 1.5", "", "missing field mass_properties.mass_kg"),
    ("lower = [-0.05, -0.05, -0.05, -0.05]", "lower = [0.1, -0.05, -0.05, -0.05]", "alpha.lower[0]"),
    ("drag_N_s_m = [0.25, 0.25, 0.25]", "drag_N_s_m = [0.25, 0.25]", "geometry.drag_N_s_m"),
    ('spin = "ccw"\noutput = 1', 'spin = "up"\noutput = 1', "motors[1].spin"),
    ("max_thrust_N = 7.0", "max_thrust_N = 2.0", "hover thrust"),
    ('model = "thrust_deviation"', 'model = "sometimes"', "alpha.model"),
])
def test_bad_field_is_named(old, new, field):
    assert old in RAW
    with pytest.raises(VehicleError, match=field.replace("[", r"\[").replace("]", r"\]")):
        parse_vehicle(RAW.replace(old, new, 1).encode(), "bad.toml")


def test_not_toml():
    with pytest.raises(VehicleError, match="bad.toml: not valid TOML"):
        parse_vehicle(b"mass = [", "bad.toml")


def test_timing_defaults_when_the_table_is_absent(vehicle):
    assert "[timing]" not in RAW
    assert vehicle.control_period_s == 0.004 and vehicle.actuation_delay_periods == 2


def test_timing_table_is_read():
    v = parse_vehicle((RAW + "\n[timing]\ncontrol_period_s = 0.008\nactuation_delay_periods = 0\n").encode())
    assert v.control_period_s == 0.008 and v.actuation_delay_periods == 0
    v = parse_vehicle((RAW + "\n[timing]\nactuation_delay_periods = 3\n").encode())
    assert v.control_period_s == 0.004 and v.actuation_delay_periods == 3


@pytest.mark.parametrize("table, field", [
    ("control_period_s = 0", "timing.control_period_s"),
    ('control_period_s = "fast"', "timing.control_period_s"),
    ("actuation_delay_periods = -1", "timing.actuation_delay_periods"),
    ("actuation_delay_periods = 1.5", "timing.actuation_delay_periods"),
    ("actuation_delay_periods = true", "timing.actuation_delay_periods"),
])
def test_bad_timing_field_is_named(table, field):
    with pytest.raises(VehicleError, match=f"bad.toml: {field}"):
        parse_vehicle((RAW + f"\n[timing]\n{table}\n").encode(), "bad.toml")


def test_certificate_vehicles_without_timing_still_load(vehicle):
    d = vehicle.to_dict()
    del d["control_period_s"], d["actuation_delay_periods"]
    assert Vehicle.from_dict(d) == vehicle
