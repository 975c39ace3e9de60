"""Run the GCS-test vehicle (tests/integration/gcs_harness.py: GcsFace + Commander + the closed-loop model)
on its own, so that QGroundControl, MAVProxy or MAVSDK can be pointed at it by hand, the way
they are pointed at PX4 SITL:

    python tools/gcs_demo.py --seconds 300
    mavproxy.py --master=udpin:127.0.0.1:14550          # or QGroundControl (listens on 14550)
    MAVSDK: await sdk.add_any_connection("udpin://0.0.0.0:14540")

At the end it prints what the clients sent (GcsFace.counters): commands by MAV_CMD id,
requested messages, message-interval requests, and anything dropped.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "integration"))

from gcs_harness import Harness  # noqa: E402

from rossgc_mav.gcs.face import DEFAULT_TARGETS  # noqa: E402
from rossgc_mav.core.paths import DEFAULT_VEHICLE  # noqa: E402
from rossgc_mav.core.vehicle import load_vehicle  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=120.0, help="how long to run [s]")
    ap.add_argument("--vehicle", default=str(DEFAULT_VEHICLE), help="vehicle TOML file")
    ap.add_argument("--no-certificate", action="store_true", help="pretend the certificate is missing (arming denied)")
    args = ap.parse_args(argv)
    with Harness(load_vehicle(args.vehicle), targets=DEFAULT_TARGETS, certificate_ok=not args.no_certificate) as h:
        print(f"vehicle on udp {h.face.address[0]}:{h.face.address[1]} -> "
              + ", ".join(f"{a}:{p}" for a, p in DEFAULT_TARGETS), flush=True)
        end = time.monotonic() + args.seconds
        last_mode = None
        try:
            while time.monotonic() < end:
                t, s, out = h.snapshot()
                if out is not None and (out.mode, out.armed) != last_mode:
                    last_mode = (out.mode, out.armed)
                    print(f"t={t:7.2f} s  mode={out.mode:8s} armed={out.armed}  z={s[2]:.2f} m", flush=True)
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
        for k, v in sorted(h.face.counters.items()):
            print(f"{k:50s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
