"""The battery failsafe inside GcsFace over a real loopback UDP socket (pymavlink peer, fake clock):
COM_LOW_BAT_ACT from the parameter table, the STATUSTEXT at once, the order with the next poll (first,
answered by the commander's verdict; a refused RTL followed by LAND), an Arm among other commands
denied by the face on a critical pack with the reason, and SYS_STATUS's prearm bit."""
from __future__ import annotations

import dataclasses
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from rossgc_mav.flight.commander import Arm, Land, ReturnToLaunch, Takeoff, Verdict
from rossgc_mav.gcs.battery import BatteryState
from rossgc_mav.gcs.face import GcsFace
from test_gcs_face import Clock, Peer, acks, command_long, telemetry


def _with_pack(tel, level, soc=0.5):
    return dataclasses.replace(tel, battery=BatteryState(tel.time_s, 15.0, 11.0, soc, 0.0, 0.0, level))


def _flying(t=1.0, mode="MISSION"):
    return dataclasses.replace(telemetry(t=t, armed=True, mode=mode), landed_state="IN_AIR")


@pytest.fixture
def link():
    peer, clock = Peer(), Clock()
    face = GcsFace(targets=[peer.addr], clock=clock, params={"COM_LOW_BAT_ACT": 3})
    peer.face_addr = face.address
    yield face, peer, clock
    face.close()
    peer.close()


def _texts(msgs):
    return [(m.text, m.severity) for m in msgs if m.get_type() == "STATUSTEXT"]


def test_levels_are_said_at_once_and_ordered_with_the_next_poll(link):
    face, peer, clock = link
    for level in ("OK", "LOW", "LOW"):
        face.publish(_with_pack(_flying(), level))
        assert face.poll() == ()
    assert _texts(peer.drain(0.2)) == [("Low battery level! Return advised", mav.MAV_SEVERITY_WARNING)]
    clock.t += 0.004
    face.publish(_with_pack(_flying(2.0), "CRITICAL"))
    assert _texts(peer.drain(0.2)) == [("Critical battery level! Returning", mav.MAV_SEVERITY_CRITICAL)]
    assert face.poll() == (ReturnToLaunch(),)
    face.answer([Verdict(False, "RTL denied: test")])  # refused: the reason said, a LAND follows
    assert face.poll() == (Land(),)
    face.answer([Verdict(True)])
    assert face.poll() == ()
    texts = [t for t, _ in _texts(peer.drain(0.2))]
    assert texts == ["RTL denied: test", "Battery failsafe: RTL refused, landing"]
    face.publish(_with_pack(_flying(3.0, "LAND"), "EMERGENCY"))
    assert face.poll() == ()  # landing already
    assert [(d.level, d.time_s) for d in face.battery_decisions] == [("LOW", 1.0), ("CRITICAL", 2.0),
                                                                    ("CRITICAL", 2.0), ("EMERGENCY", 3.0)]


def test_on_a_critical_pack_an_arm_is_denied_by_the_face_and_the_others_reach_the_commander(link):
    face, peer, clock = link
    face.publish(_with_pack(telemetry(), "CRITICAL"))  # disarmed: a warning, no order
    command_long(peer, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    command_long(peer, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan"))
    time.sleep(0.1)
    got = face.poll()
    assert got == (Takeoff(None),)
    face.answer([Verdict(True)])
    msgs = peer.drain(0.2)
    assert acks(msgs, mav.MAV_CMD_COMPONENT_ARM_DISARM) == [mav.MAV_RESULT_DENIED]
    assert acks(msgs, mav.MAV_CMD_NAV_TAKEOFF) == [mav.MAV_RESULT_ACCEPTED]
    assert ("arming denied: battery critical", mav.MAV_SEVERITY_WARNING) in _texts(msgs)
    assert ("Critical battery level! Landing advised", mav.MAV_SEVERITY_CRITICAL) in _texts(msgs)


@pytest.mark.parametrize("level,armable", [("OK", True), ("LOW", True), ("CRITICAL", False), ("EMERGENCY", False)])
def test_sys_status_prearm_check_fails_on_a_critical_pack(link, level, armable):
    face, peer, clock = link
    clock.t += 5.0
    face.publish(_with_pack(telemetry(), level))
    st = next(m for m in peer.drain(0.2) if m.get_type() == "SYS_STATUS")
    assert bool(st.onboard_control_sensors_health & mav.MAV_SYS_STATUS_PREARM_CHECK) == armable


def test_an_arm_on_a_good_pack_reaches_the_commander(link):
    face, peer, _ = link
    face.publish(_with_pack(telemetry(), "LOW"))
    command_long(peer, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    time.sleep(0.1)
    assert face.poll() == (Arm(False),)
