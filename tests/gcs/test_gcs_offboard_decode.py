"""The offboard setpoint boundary (rossgc_mav/gcs/commands.py): SET_POSITION_TARGET_LOCAL_NED and
_GLOBAL_INT, packed and parsed by pymavlink as on the wire, decoded into the commander's paper-frame
Setpoint; every frame, the type_masks PX4 accepts, the sign conventions (NED -> NWU, FRD -> FLU,
yaw and yaw rate negated), what is refused and why. The frames the commander resolves ("offset",
"body") are checked through Setpoint.in_world on a vehicle state, the commander's own conversion."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from rossgc_mav.flight.commander import Setpoint
from rossgc_mav.gcs.commands import setpoint_from_global_int, setpoint_from_local_ned

NAN = math.nan
# type_masks (bit set = ignored): MAVSDK 4.1's, measured by sniffing its offboard setters
POS_YAW = 0b1001_1111_1000  # set_position_ned: x y z, yaw
VEL_YAW = 0b1001_1100_0111  # set_velocity_ned: vx vy vz, yaw
VEL_YAWRATE = 0b0101_1100_0111  # set_velocity_body (in BODY_NED): vx vy vz, yaw rate
POS_VEL_YAW = 0b1001_1100_0000  # set_position_velocity_ned
POS_VEL_ACC_YAW = 0b1000_0000_0000  # set_position_velocity_acceleration_ned
ACC_ONLY = 0b1100_0011_1111  # set_acceleration_ned
NOTHING = 0b1101_1111_1111  # everything ignored but the yaw
YAW_BITS = 0b1100_0000_0000  # neither yaw nor yaw rate


def _wire(msg):
    """The message as a receiver sees it: packed, then parsed (float32 fields)."""
    enc = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    return mav.MAVLink(None).parse_buffer(msg.pack(enc))[0]


def local(frame, mask, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), yaw=0.0, yaw_rate=0.0):
    return _wire(mav.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *pos, *vel, *acc,
                                                                   yaw, yaw_rate))


def global_int(frame, mask, lat_deg, lon_deg, alt, vel=(0.0, 0.0, 0.0), yaw=0.0, yaw_rate=0.0):
    return _wire(mav.MAVLink_set_position_target_global_int_message(
        0, 1, 1, frame, mask, round(lat_deg * 1e7), round(lon_deg * 1e7), alt, *vel, 0.0, 0.0, 0.0, yaw, yaw_rate))


def decoded(msg) -> Setpoint:
    d = setpoint_from_local_ned(msg)
    assert d.setpoint is not None, (d.why, d.text)
    assert d.why == ""
    return d.setpoint


def refusal(d) -> str:
    assert d.setpoint is None and d.text.startswith("setpoint refused: "), d
    return d.why


def state(x=0.0, y=0.0, z=0.0, psi=0.0):
    s = np.zeros(12)
    s[[0, 1, 2, 5]] = x, y, z, psi
    return s


def assert_same(a, b):
    """Equal with NaN == NaN (Setpoint tuples)."""
    np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float))


# --- LOCAL_NED ---------------------------------------------------------------------------------------
def test_local_ned_position_and_yaw_become_nwu():
    sp = decoded(local(mav.MAV_FRAME_LOCAL_NED, POS_YAW, pos=(1.0, 2.0, -3.0), yaw=0.5))
    assert sp == Setpoint((1.0, -2.0, 3.0), -0.5)  # NED (1, 2, -3) = 1 m north, 2 m east, 3 m up
    assert sp.vel_m_s is None and sp.yaw_rate_rad_s is None and (sp.pos_frame, sp.vel_frame) == ("world", "world")


def test_local_ned_velocity_north_east_down_becomes_north_west_up():
    sp = decoded(local(mav.MAV_FRAME_LOCAL_NED, VEL_YAW, vel=(1.0, 2.0, -0.5), yaw=-0.25))
    assert_same(sp.pos_m, [NAN] * 3)
    assert sp.vel_m_s == (1.0, -2.0, 0.5) and sp.yaw_rad == 0.25 and sp.yaw_rate_rad_s is None
    assert sp.problem() == ""


def test_local_ned_position_and_velocity_are_both_given():
    sp = decoded(local(mav.MAV_FRAME_LOCAL_NED, POS_VEL_YAW, pos=(4.0, -1.0, -2.0), vel=(0.5, 0.25, 0.0), yaw=1.0))
    assert sp.pos_m == (4.0, 1.0, 2.0) and sp.vel_m_s == (0.5, -0.25, -0.0) and sp.yaw_rad == -1.0


def test_yaw_rate_changes_sign_and_yaw_and_rate_may_come_together():
    sp = decoded(local(mav.MAV_FRAME_LOCAL_NED, VEL_YAWRATE, vel=(1.0, 0.0, 0.0), yaw_rate=0.5))
    assert sp.yaw_rate_rad_s == -0.5 and sp.yaw_rad is None  # NED clockwise (to the east) = NWU negative
    both = decoded(local(mav.MAV_FRAME_LOCAL_NED, 0b0001_1111_1000, pos=(0, 0, -2.0), yaw=0.5, yaw_rate=0.25))
    assert (both.yaw_rad, both.yaw_rate_rad_s) == (-0.5, -0.25)
    neither = decoded(local(mav.MAV_FRAME_LOCAL_NED, 0b1101_1111_1000 | YAW_BITS, pos=(0, 0, -2.0)))
    assert (neither.yaw_rad, neither.yaw_rate_rad_s) == (None, None)


def test_per_axis_mix_position_z_and_horizontal_velocity():
    """Altitude held on a position while flying a horizontal velocity (x, y positions and vz ignored)."""
    mask = 0b1001_1110_0011  # ignore x, y, vz, accelerations, yaw rate
    sp = decoded(local(mav.MAV_FRAME_LOCAL_NED, mask, pos=(9.0, 9.0, -2.5), vel=(1.0, -1.0, 9.0)))
    assert_same(sp.pos_m, [NAN, NAN, 2.5])
    assert_same(sp.vel_m_s, [1.0, 1.0, NAN])
    assert sp.problem() == ""


def test_accelerations_are_ignored_beside_a_position_and_refused_alone():
    d = setpoint_from_local_ned(local(mav.MAV_FRAME_LOCAL_NED, POS_VEL_ACC_YAW, pos=(1.0, 0, -2.0),
                                      vel=(0.5, 0, 0), acc=(1.0, 1.0, 1.0)))
    assert d.setpoint.pos_m == (1.0, -0.0, 2.0) and d.setpoint.vel_m_s == (0.5, -0.0, -0.0)
    assert d.why == "acceleration" and "ignored" in d.text
    assert refusal(setpoint_from_local_ned(local(mav.MAV_FRAME_LOCAL_NED, ACC_ONLY, acc=(1, 2, 3)))) \
        == "acceleration only"
    force = POS_VEL_ACC_YAW | mav.POSITION_TARGET_TYPEMASK_FORCE_SET
    assert refusal(setpoint_from_local_ned(local(mav.MAV_FRAME_LOCAL_NED, force, acc=(1, 2, 3)))) == "force"
    # the force bit with the accelerations ignored is a plain setpoint (PX4 accepts it)
    assert decoded(local(mav.MAV_FRAME_LOCAL_NED, POS_YAW | mav.POSITION_TARGET_TYPEMASK_FORCE_SET,
                         pos=(1.0, 0, -2.0))).pos_m == (1.0, -0.0, 2.0)


@pytest.mark.parametrize("mask, why", [
    (NOTHING, "no position or velocity"),  # a yaw alone (PX4: "SET_POSITION_TARGET_LOCAL_NED invalid")
    (0b1001_1111_1100, "axis not given"),  # z: neither position nor velocity
    (0b1001_1101_1011, "axis not given"),  # x position ignored, vx ignored (vy given)
])
def test_every_axis_needs_a_position_or_a_velocity(mask, why):
    assert refusal(setpoint_from_local_ned(local(mav.MAV_FRAME_LOCAL_NED, mask, pos=(1, 2, -3), vel=(1, 1, 1)))) \
        == why


@pytest.mark.parametrize("kw", [dict(pos=(NAN, 0.0, -2.0)), dict(pos=(1e5 + 10.0, 0.0, -2.0)),
                                dict(pos=(0.0, 0.0, -math.inf)), dict(mask=VEL_YAW, vel=(NAN, 0.0, 0.0)),
                                dict(mask=VEL_YAW, vel=(1e30, 0.0, 0.0)), dict(yaw=NAN),
                                dict(mask=VEL_YAWRATE, yaw_rate=math.radians(250.0)),
                                dict(mask=VEL_YAWRATE, yaw_rate=NAN)])
def test_out_of_range_values_where_given_are_refused(kw):
    kw.setdefault("mask", POS_YAW)
    assert refusal(setpoint_from_local_ned(local(mav.MAV_FRAME_LOCAL_NED, kw.pop("mask"), **kw))) == "out of range"


def test_nan_in_an_ignored_field_is_no_problem():
    sp = decoded(local(mav.MAV_FRAME_LOCAL_NED, VEL_YAW, pos=(NAN, NAN, NAN), vel=(1.0, 0, 0), acc=(NAN,) * 3,
                       yaw=0.0, yaw_rate=NAN))
    assert sp.vel_m_s == (1.0, -0.0, -0.0)


@pytest.mark.parametrize("frame", [mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_LOCAL_ENU, mav.MAV_FRAME_LOCAL_FRD,
                                   mav.MAV_FRAME_MISSION])
def test_other_frames_are_refused_by_name(frame):
    d = setpoint_from_local_ned(local(frame, POS_YAW, pos=(1, 2, -3)))
    assert refusal(d) == f"frame {frame}" and mav.enums["MAV_FRAME"][frame].name in d.text


# --- offsets and body frames: decoded, then resolved as the commander does (Setpoint.in_world) --------
def test_local_offset_ned_position_is_relative_to_the_vehicle_in_ned_axes():
    sp = decoded(local(mav.MAV_FRAME_LOCAL_OFFSET_NED, POS_YAW, pos=(1.0, 2.0, -0.5), yaw=0.5))
    assert (sp.pos_m, sp.pos_frame, sp.vel_frame) == ((1.0, -2.0, 0.5), "offset", "world")
    w = sp.in_world(state(10.0, 20.0, 3.0, psi=1.0))  # the heading does not matter: NED axes
    np.testing.assert_allclose(w.pos_m, [11.0, 18.0, 3.5])
    assert w.yaw_rad == -0.5  # the yaw stays absolute


def test_local_offset_ned_velocity_is_world_ned():
    sp = decoded(local(mav.MAV_FRAME_LOCAL_OFFSET_NED, VEL_YAW, vel=(0.0, 1.0, 0.0)))
    np.testing.assert_allclose(sp.in_world(state(psi=1.0)).vel_m_s, [0.0, -1.0, 0.0], atol=1e-12)  # east


@pytest.mark.parametrize("psi_deg", [0.0, 90.0, -30.0])
def test_body_ned_velocity_is_in_heading_axes_forward_right_down(psi_deg):
    psi = math.radians(psi_deg)  # paper yaw (NWU): 90 deg = facing west
    sp = decoded(local(mav.MAV_FRAME_BODY_NED, VEL_YAWRATE, vel=(1.0, 0.5, -0.25), yaw_rate=0.125))
    assert (sp.vel_m_s, sp.vel_frame, sp.pos_frame) == ((1.0, -0.5, 0.25), "body", "world")
    v = np.array(sp.in_world(state(psi=psi)).vel_m_s)
    forward, left = np.array([math.cos(psi), math.sin(psi), 0.0]), np.array([-math.sin(psi), math.cos(psi), 0.0])
    np.testing.assert_allclose(v, 1.0 * forward - 0.5 * left + [0, 0, 0.25], atol=1e-12)  # 0.5 right, up 0.25
    assert sp.yaw_rate_rad_s == -0.125


def test_body_ned_position_is_local_ned_as_mavlink_defines_it():
    sp = decoded(local(mav.MAV_FRAME_BODY_NED, POS_YAW, pos=(3.0, 4.0, -2.0)))
    assert (sp.pos_m, sp.pos_frame) == ((3.0, -4.0, 2.0), "world")
    np.testing.assert_allclose(sp.in_world(state(1.0, 1.0, 1.0, psi=2.0)).pos_m, [3.0, -4.0, 2.0])


@pytest.mark.parametrize("frame", [mav.MAV_FRAME_BODY_FRD, mav.MAV_FRAME_BODY_OFFSET_NED])
def test_body_frd_position_is_an_offset_forward_right_down(frame):
    sp = decoded(local(frame, POS_YAW, pos=(2.0, 1.0, -1.0)))  # 2 m ahead, 1 m right, 1 m up
    assert (sp.pos_m, sp.pos_frame, sp.vel_m_s) == ((2.0, -1.0, 1.0), "body", None)
    w = sp.in_world(state(5.0, 5.0, 2.0, psi=math.pi / 2))  # facing west: ahead = +y, right = +x (north)
    np.testing.assert_allclose(w.pos_m, [6.0, 7.0, 3.0], atol=1e-12)


@pytest.mark.parametrize("frame", [mav.MAV_FRAME_BODY_FRD, mav.MAV_FRAME_BODY_OFFSET_NED])
def test_body_frd_velocity_turns_with_the_heading(frame):
    sp = decoded(local(frame, VEL_YAWRATE, vel=(1.0, 0.0, 0.0), yaw_rate=-0.25))
    assert sp.vel_frame == "body" and sp.yaw_rate_rad_s == 0.25  # NED counter-clockwise = NWU positive
    np.testing.assert_allclose(sp.in_world(state(psi=math.pi)).vel_m_s, [-1.0, 0.0, 0.0], atol=1e-12)  # south


def test_body_vectors_carry_no_nan_into_the_commanders_rotation():
    # vy ignored beside vx: 0 (PX4's BODY_NED rule), so the rotation keeps the forward speed
    sp = decoded(local(mav.MAV_FRAME_BODY_NED, 0b0101_1101_0111, vel=(1.0, 7.0, 0.5)))
    assert sp.vel_m_s == (1.0, 0.0, -0.5)
    np.testing.assert_allclose(sp.in_world(state(psi=0.3)).vel_m_s, [math.cos(0.3), math.sin(0.3), -0.5])
    # only vz in a body frame: world (the heading makes no difference), x and y on their positions
    up = decoded(local(mav.MAV_FRAME_BODY_NED, 0b0101_1101_1100, pos=(1.0, 2.0, 0.0), vel=(0, 0, -1.0)))
    assert up.vel_frame == "world" and up.problem() == "" and up.in_world(state(psi=1.0)).problem() == ""
    assert_same(up.vel_m_s, [NAN, NAN, 1.0])
    # a body offset of z only: "offset" (the heading makes no difference), x and y on body velocities
    z_only = decoded(local(mav.MAV_FRAME_BODY_FRD, 0b0101_1100_0011, pos=(0, 0, -1.0), vel=(1.0, 0.0, 0.25)))
    assert (z_only.pos_frame, z_only.vel_frame) == ("offset", "body")
    w = z_only.in_world(state(0.0, 0.0, 2.0, psi=0.5))
    assert w.problem() == "" and w.pos_m[2] == 3.0
    np.testing.assert_allclose(w.vel_m_s, [math.cos(0.5), math.sin(0.5), -0.25])
    # a horizontal body offset with z on its velocity: z offset 0, the velocity wins
    fwd = decoded(local(mav.MAV_FRAME_BODY_FRD, 0b0101_1101_1100, pos=(2.0, 0, 0), vel=(0, 0, -0.5)))
    assert fwd.pos_m == (2.0, -0.0, 0.0) and fwd.in_world(state(psi=0.5)).problem() == ""


def test_a_body_velocity_without_vz_is_refused():
    """The commander rotates the whole body vector: a NaN vz would make the horizontal one NaN too."""
    mask = 0b0101_1110_0011  # x, y ignored; z position; vx, vy body
    assert refusal(setpoint_from_local_ned(local(mav.MAV_FRAME_BODY_NED, mask, pos=(0, 0, -2.0), vel=(1, 0, 0)))) \
        == "body velocity without vz"


# --- GLOBAL_INT ----------------------------------------------------------------------------------------
O = PX4_SITL_ORIGIN


def _north_of_origin(m):
    return O.lat_deg + math.degrees(m / 6371008.8)


def test_global_int_relative_altitude_is_above_home():
    home = np.array([0.0, 0.0, 1.5])
    d = setpoint_from_global_int(global_int(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_YAW, _north_of_origin(5.0),
                                            O.lon_deg, 2.0, yaw=math.radians(90.0)), O, home)
    sp = d.setpoint
    np.testing.assert_allclose(sp.pos_m, [5.0, 0.0, 3.5], atol=0.02)  # lat/lon in 1e-7 deg: ~1 cm
    assert (sp.pos_frame, sp.vel_frame, sp.vel_m_s) == ("world", "world", None)
    assert sp.yaw_rad == pytest.approx(-math.pi / 2)  # facing east


def test_global_int_amsl_altitude_and_east_is_minus_y():
    east_deg = O.lon_deg + math.degrees(10.0 / (6371008.8 * math.cos(math.radians(O.lat_deg))))
    for frame in (mav.MAV_FRAME_GLOBAL_INT, mav.MAV_FRAME_GLOBAL):
        sp = setpoint_from_global_int(global_int(frame, POS_YAW, O.lat_deg, east_deg, O.alt_m + 4.0), O, None).setpoint
        np.testing.assert_allclose(sp.pos_m, [0.0, -10.0, 4.0], atol=0.02)


def test_global_int_velocity_only_is_ned():
    sp = setpoint_from_global_int(global_int(mav.MAV_FRAME_GLOBAL_INT, VEL_YAWRATE, 0.0, 0.0, 0.0,
                                             vel=(0.0, 1.0, 0.5), yaw_rate=0.3), O, None).setpoint
    assert_same(sp.pos_m, [NAN] * 3)
    assert sp.vel_m_s == (0.0, -1.0, -0.5) and sp.yaw_rate_rad_s == pytest.approx(-0.3)


@pytest.mark.parametrize("frame, mask, lat, alt, home, why", [
    (mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, POS_YAW, 47.4, 2.0, None, "terrain altitude"),
    (mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, POS_YAW, 47.4, 2.0, None, "terrain altitude"),
    (mav.MAV_FRAME_LOCAL_NED, POS_YAW, 47.4, 2.0, None, f"frame {mav.MAV_FRAME_LOCAL_NED}"),
    (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_YAW, 47.4, 2.0, None, "no home"),
    (mav.MAV_FRAME_GLOBAL_INT, POS_YAW, 95.0, 500.0, None, "out of range"),
    (mav.MAV_FRAME_GLOBAL_INT, POS_YAW, 48.4, 500.0, None, "out of range"),  # 111 km north: beyond 1e5 m
    (mav.MAV_FRAME_GLOBAL_INT, POS_YAW, 47.4, NAN, None, "out of range"),
    (mav.MAV_FRAME_GLOBAL_INT, 0b1001_1111_1001, 47.4, 500.0, None, "lat/lon pair"),  # lat ignored, lon given
])
def test_global_int_refusals(frame, mask, lat, alt, home, why):
    assert refusal(setpoint_from_global_int(global_int(frame, mask, lat, O.lon_deg, alt), O, home)) == why
