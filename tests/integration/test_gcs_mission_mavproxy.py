"""MAVProxy 1.8.75 (real, headless) loads missions from a QGC WPL 110 file (``wp load``) into GcsFace +
Commander + the closed-loop model and downloads them back (``wp list``); a mission with an item not
flown here is refused with MISSION_ACK UNSUPPORTED and the reason."""
from __future__ import annotations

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
