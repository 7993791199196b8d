#!/usr/bin/env python3
"""Upload a QGC WPL 110 mission (by hand, item by item), fly it in AUTO, report progress.

    sightline sitl --world sitl/worlds/multi-landmark.toml --speed 10 &
    .venv/bin/python sitl/examples/fly_mission.py --connect udpin:127.0.0.1:14550 [--file M.waypoints]

Without --file it writes the thesis' SLAM leg plus trajectory T2 (docs/design.md §5) around the
vehicle's origin and flies that.
"""

import argparse
import sys
import tempfile
import time

import mavhelpers as mh
from pymavlink import mavutil

mav = mavutil.mavlink
T2 = [(200, -20), (200, -60), (-20, -60), (-20, -20), (30, -20), (30, 40), (50, 40)]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550")
    ap.add_argument("--file", help="QGC WPL 110 mission file")
    ap.add_argument("--alt", type=float, default=10.0)
    args = ap.parse_args()

    m = mh.connect(args.connect)
    path = args.file
    # A GPS-denied vehicle boots without an origin: this sets the default one if it has none.
    org = mh.origin(m)
    if path is None:
        path = tempfile.mktemp(suffix=".waypoints")
        mh.write_wpl(path, org, T2, args.alt, org[2])
    items = mh.loader_to_items(m, mh.load_wpl(path))
    result, requests = mh.upload(m, items)
    if result != mav.MAV_MISSION_ACCEPTED:
        sys.exit(f"upload refused: MAV_MISSION_RESULT {result}")
    print(f"uploaded {len(items)} items ({len(requests)} requests)")
    mh.set_mode(m, "GUIDED")
    if mh.arm(m) != mh.MAV_RESULT_ACCEPTED:
        sys.exit("could not arm")
    mh.command(m, mav.MAV_CMD_MISSION_START, 0, 0)
    t0 = time.monotonic()
    armed = True
    while armed:
        msg = m.recv_match(type=["MISSION_ITEM_REACHED", "HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=1)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ITEM_REACHED":
            print(f"{time.monotonic() - t0:6.1f} s  reached item {msg.seq}")
        elif msg.get_type() == "STATUSTEXT":
            print(f"{time.monotonic() - t0:6.1f} s  {msg.text}")
        elif msg.get_srcComponent() == 1:
            armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    print("landed and disarmed")


if __name__ == "__main__":
    main()
