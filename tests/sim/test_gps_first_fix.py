"""The late first GPS fix of the SITL (SimProfile.gps_first_fix_s, ``rossgc sitl --gps-first-fix-s``),
without sockets: the profiles' values, the check of the value, the command-line override. On the
wire: tests/integration/test_lifecycle_sitl.py."""
import argparse
import dataclasses
import math

import pytest

from sim import sitl_cli
from sim.plant import Plant
from sim.profile import IDEAL, REALISTIC, SimProfile
from sim.px4_sim import Px4Sim
from sim.sensors import SensorModel


def test_the_first_fix_is_late_on_the_realistic_profile_only(vehicle):
    assert (IDEAL.gps_first_fix_s, REALISTIC.gps_first_fix_s, SimProfile().gps_first_fix_s) == (0.0, 2.0, 0.0)
    for profile in (IDEAL, REALISTIC):
        sim = Px4Sim.for_vehicle(vehicle, ("127.0.0.1", 0), profile=profile)
        try:
            assert sim.gps_first_fix_s == profile.gps_first_fix_s
        finally:
            sim.close()


@pytest.mark.parametrize("bad", [-1.0, math.inf, math.nan, 601.0])
def test_a_bad_first_fix_time_is_named(vehicle, bad):
    with pytest.raises(ValueError, match="gps_first_fix_s"):
        SimProfile(gps_first_fix_s=bad)
    if not bad > 600.0:  # the simulator itself takes any finite time >= 0; checked before it binds
        with pytest.raises(ValueError, match="gps_first_fix_s"):
            Px4Sim(Plant(vehicle), SensorModel(vehicle.gravity_m_s2), gps_first_fix_s=bad)


def test_the_command_line_overrides_either_profile():
    p = argparse.ArgumentParser()
    sitl_cli.add_arguments(p)
    assert sitl_cli.profile_from_args(p.parse_args([])).gps_first_fix_s == 2.0
    jmavsim = sitl_cli.profile_from_args(p.parse_args(["--gps-first-fix-s", "9.5"]))
    assert jmavsim == dataclasses.replace(REALISTIC, gps_first_fix_s=9.5)
    late_ideal = sitl_cli.profile_from_args(p.parse_args(["--profile", "ideal", "--gps-first-fix-s", "3"]))
    assert late_ideal == dataclasses.replace(IDEAL, gps_first_fix_s=3.0)
