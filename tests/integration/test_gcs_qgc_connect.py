"""What QGroundControl asks on connect, answered in full by the GCS face over real loopback UDP
(pymavlink as the ground station, a fake clock): PROTOCOL_VERSION, AUTOPILOT_VERSION, the whole
parameter list, MISSION_REQUEST_LIST for the mission, the geofence and the rally points, HOME_POSITION
(by REQUEST_MESSAGE and by the older GET_HOME_POSITION), and a COMMAND_ACK for a message it does not
have (COMPONENT_INFORMATION) instead of silence. QGroundControl itself does not run here (no display);
the sequence is the one its Vehicle/InitialConnectStateMachine sends."""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mav

import test_gcs_telemetry_link as link_tests
from test_gcs_telemetry_link import answered, kind, telemetry

two_peers = link_tests.two_peers  # the face and two pymavlink ground stations on loopback (a pytest fixture)

COMPONENT_INFORMATION_ID = 395  # not in pymavlink 2.4.50's common dialect
MISSION_TYPES = (mav.MAV_MISSION_TYPE_MISSION, mav.MAV_MISSION_TYPE_FENCE, mav.MAV_MISSION_TYPE_RALLY)


def _acks(frames, command):
    return [m.result for m in frames if kind(m) == "COMMAND_ACK" and m.command == command]


def test_the_qgroundcontrol_connect_sequence_is_answered_in_full(two_peers):
    face, qgc, _, clock = two_peers
    face.publish(telemetry(t=1.0, home=(1.0, -2.0, 0.0)))  # the home QGroundControl will ask for
    qgc.read()
    qgc.send(qgc.mav.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    qgc.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    qgc.command(mav.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)
    got = answered(face, qgc, 2)
    av = [m for m in got if kind(m) == "AUTOPILOT_VERSION"]
    assert len(av) == 1 and av[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    assert av[0].capabilities & mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
    assert [m["version"] for m in got if kind(m) == "PROTOCOL_VERSION"] == [200]
    assert _acks(got, mav.MAV_CMD_REQUEST_MESSAGE) == [mav.MAV_RESULT_ACCEPTED]
    assert _acks(got, mav.MAV_CMD_REQUEST_PROTOCOL_VERSION) == [mav.MAV_RESULT_ACCEPTED]

    # the whole parameter list, every index once, each with the same count
    qgc.send(qgc.mav.param_request_list_encode(1, 1))
    params: dict[int, str] = {}
    counts = set()
    for _ in range(40):
        for m in answered(face, qgc, 5):
            if kind(m) == "PARAM_VALUE":
                params[m.param_index] = m.param_id
                counts.add(m.param_count)
        clock.t += 0.1
        if counts and len(params) == max(counts):
            break
    assert len(counts) == 1 and len(params) == counts.pop() >= 40
    assert sorted(params) == list(range(len(params)))
    names = set(params.values())
    assert {"RTL_RETURN_ALT", "NAV_DLL_ACT", "GF_ACTION", "MAV_SYS_ID", "SYS_AUTOSTART", "BAT1_N_CELLS"} <= names

    # the mission, the geofence and the rally points: one MISSION_COUNT each, of its type
    for t in MISSION_TYPES:
        qgc.send(qgc.mav.mission_request_list_encode(1, 1, t))
    got = answered(face, qgc, 3)
    counts_by_type = {m.mission_type: m.count for m in got if kind(m) == "MISSION_COUNT"}
    assert counts_by_type == {t: 0 for t in MISSION_TYPES}

    # home, asked both ways QGroundControl versions ask
    qgc.command(mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
    qgc.command(mav.MAV_CMD_GET_HOME_POSITION)
    qgc.command(mav.MAV_CMD_REQUEST_MESSAGE, COMPONENT_INFORMATION_ID)
    got = answered(face, qgc, 3)
    homes = [m for m in got if kind(m) == "HOME_POSITION"]
    assert len(homes) == 2
    for h in homes:  # NED [m]: 1 m north, 2 m east (NWU y = -2)
        assert abs(h.x - 1.0) < 1e-6 and abs(h.y - 2.0) < 1e-6 and abs(h.z) < 1e-6
    assert _acks(got, mav.MAV_CMD_REQUEST_MESSAGE)[0] == mav.MAV_RESULT_ACCEPTED
    assert _acks(got, mav.MAV_CMD_GET_HOME_POSITION) == [mav.MAV_RESULT_ACCEPTED]
    assert len(_acks(got, mav.MAV_CMD_REQUEST_MESSAGE)) == 2  # COMPONENT_INFORMATION: answered, not silent
    assert _acks(got, mav.MAV_CMD_REQUEST_MESSAGE)[1] != mav.MAV_RESULT_ACCEPTED
