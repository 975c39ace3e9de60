"""MAVProxy 1.8.75 (real, headless) loads missions from a QGC WPL 110 file (``wp load``) into GcsFace +
Commander + the closed-loop model and downloads them back (``wp list``); a mission with an item not
flown here is refused with MISSION_ACK UNSUPPORTED and the reason; and a whole session as a PX4 user
drives it: parameters, mission, arm, NAV_TAKEOFF, MISSION_START, flown to its last item."""
from __future__ import annotations

import numpy as np

from rossgc_mav.core.geodetic import PX4_SITL_ORIGIN
from rossgc_mav.flight import commander as cmd

from gcs_harness import Harness, free_udp_port
from test_gcs_mavproxy import MavProxy

LAT, LON = PX4_SITL_ORIGIN.lat_deg, PX4_SITL_ORIGIN.lon_deg
# seq current frame command p1 p2 p3 p4 x y z autocontinue (frame 3: global, relative altitude; 2: mission)
MISSION = [(0, 1, 3, 16, 0, 1, 0, "nan", LAT, LON, 3, 1),
           (1, 0, 2, 178, 1, 2, -1, 0, 0, 0, "nan", 1),
           (2, 0, 3, 16, 0, 1, 0, "nan", LAT + 9e-5, LON, 3, 1),  # 10 m north
           (3, 0, 2, 20, 0, 0, 0, 0, 0, 0, 0, 1)]


def _wpl(path, rows):
    path.write_text("QGC WPL 110\n" + "".join("\t".join(str(v) for v in r) + "\n" for r in rows))
    return path


def test_mavproxy_wp_load_and_list_a_mission_and_a_refused_one(vehicle, tmp_path):
    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)]) as h:
        mp = MavProxy(port, tmp_path)
        try:
            mp.wait_output("Detected vehicle 1:1", 20)
            h.wait_for(lambda t, s, o: h.face.gcs_heartbeats, 10, "MAVProxy heartbeat")
            mp.send(f"wp load {_wpl(tmp_path / 'mission.txt', MISSION)}")
            mp.wait_output("Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 20)
            h.wait_for(lambda t, s, o: o.mission_count == 4, 10, "the mission at the commander")
            got = [c for c in h.commands if isinstance(c, cmd.MissionUploaded)][-1]
            assert [type(it).__name__ for it in got.items] == ["MissionWaypoint", "MissionSpeed", "MissionWaypoint",
                                                              "MissionReturn"]
            assert got.items[1].speed_m_s == 2.0 and abs(got.items[2].pos_m[0] - 10.0) < 0.1
            mp.send("wp list")
            mp.wait_output("Saved 4 waypoints", 20)
            listed = [line.split()[0] for line in mp.lines if line.strip().split(" ")[0] in ("16", "178", "20")]
            assert listed[-4:] == ["16", "178", "16", "20"]
            # a camera trigger: refused, the reason shown, the mission above stays
            bad = MISSION[:2] + [(2, 0, 2, 2000, 0, 0, 1, 0, 0, 0, "nan", 1)] + [(3,) + MISSION[3][1:]]
            mp.send(f"wp load {_wpl(tmp_path / 'camera.txt', bad)}")
            mp.wait_output("Got MISSION_ACK: TYPE_MISSION: UNSUPPORTED", 20)
            mp.wait_output("mission item 2: command 2000 not supported", 10)
            assert len([c for c in h.commands if isinstance(c, cmd.MissionUploaded)]) == 1
            assert h.snapshot()[2].mission_count == 4
        finally:
            mp.close()


# a mission flown after a takeoff: above home, 2 m/s, 6 m north, then 6 m east (the last item)
FLOWN = [(0, 1, 3, 16, 0, 1, 0, "nan", LAT, LON, 3, 1),
         (1, 0, 2, 178, 1, 2, -1, 0, 0, 0, "nan", 1),
         (2, 0, 3, 16, 0, 1, 0, "nan", LAT + 5.4e-5, LON, 3, 1),
         (3, 0, 3, 16, 0, 1, 0, "nan", LAT + 5.4e-5, LON + 8e-5, 3, 1)]


def test_mavproxy_params_mission_arm_takeoff_amsl_and_mission_start_fly_to_the_last_item(vehicle, tmp_path):
    """As a PX4 user drives MAVProxy: NAV_TAKEOFF's param7 is AMSL (home 488 m + 3 m), and the mission is
    started with MISSION_START (MAVProxy's ``mode AUTO`` fails on PX4-type vehicles)."""
    port = free_udp_port()
    with Harness(vehicle, targets=[("127.0.0.1", port)], time_scale=2.0) as h:
        mp = MavProxy(port, tmp_path)
        try:
            mp.wait_output("Detected vehicle 1:1", 20)
            h.wait_for(lambda t, s, o: h.face.gcs_heartbeats, 10, "MAVProxy heartbeat")
            mp.wait_output("parameters", 20)  # "Received N parameters"
            mp.send("param show RTL_RETURN_ALT")
            mp.wait_output("RTL_RETURN_ALT   1.0", 10)
            mp.send(f"wp load {_wpl(tmp_path / 'flown.txt', FLOWN)}")
            mp.wait_output("Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 20)
            mp.send("wp list")
            mp.wait_output("Saved 4 waypoints", 20)
            h.wait_for(lambda t, s, o: o.mission_count == 4, 10, "the mission at the commander")
            mp.send("arm throttle")
            h.wait_for(lambda t, s, o: o.armed, 10, "armed by MAVProxy")
            mp.send(f"long NAV_TAKEOFF 0 0 0 0 0 0 {PX4_SITL_ORIGIN.alt_m + 3.0}")
            mp.wait_output("NAV_TAKEOFF: ACCEPTED", 10)
            h.wait_for(lambda t, s, o: o.mode == "HOLD" and abs(s[2] - 3.0) < 0.2, 20, "3 m above home")
            mp.send("long MISSION_START 0 0")
            mp.wait_output("MISSION_START: ACCEPTED", 10)
            h.wait_for(lambda t, s, o: o.mode == "MISSION", 5, "MISSION")
            t_end, s, out = h.wait_for(lambda t, s, o: o.mission_state == "COMPLETE", 30, "the mission flown")
            assert out.mission_reached == 3 and out.armed and out.mode == "HOLD"
            last = PX4_SITL_ORIGIN.to_local(FLOWN[3][8], FLOWN[3][9], PX4_SITL_ORIGIN.alt_m + 3.0)  # NWU
            np.testing.assert_allclose(out.reference[0:3], last, atol=1e-6)  # 6 m north, 6 m east, 3 m up
            # the harness's plant (nominal gain, no feed-forward) swings up to ~1 m in z after a 2 m/s leg
            assert np.linalg.norm(s[0:3] - last) < 1.5, s[0:3]
            mp.wait_output("waypoint 3", 10)  # MAVProxy's MISSION_CURRENT announcement
            print(f"\nmission complete at t = {t_end:.1f} s (simulated)")
        finally:
            mp.close()
