#!/usr/bin/env python3
"""Fly a square in GUIDED with SET_POSITION_TARGET_LOCAL_NED, then land.

    sightline sitl --world sitl/worlds/one-landmark.toml --speed 5 &
    .venv/bin/python sitl/examples/fly_square.py --connect udpin:127.0.0.1:14550
"""

import argparse
import math
import sys

import mavhelpers as mh
from pymavlink import mavutil

mav = mavutil.mavlink


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550")
    ap.add_argument("--side", type=float, default=30.0, help="side of the square (m)")
    ap.add_argument("--alt", type=float, default=10.0, help="altitude above home (m)")
    args = ap.parse_args()

    m = mh.connect(args.connect)
    print(f"connected to system {m.target_system}, mode {m.flightmode}")
    if mh.set_mode(m, "GUIDED") != mh.MAV_RESULT_ACCEPTED or mh.arm(m) != mh.MAV_RESULT_ACCEPTED:
        sys.exit("could not arm in GUIDED")
    if mh.takeoff(m, args.alt) != mh.MAV_RESULT_ACCEPTED:
        sys.exit("take-off refused")
    mh.wait_altitude(m, args.alt, 0.5, 60)
    start = mh.wait(m, "LOCAL_POSITION_NED", 5)
    n0, e0 = start.x, start.y
    for dn, de in [(0, args.side), (args.side, args.side), (args.side, 0), (0, 0)]:
        n, e = n0 + dn, e0 + de
        m.mav.set_position_target_local_ned_send(
            0, m.target_system, m.target_component, mav.MAV_FRAME_LOCAL_NED, 0b110111111000,
            n, e, -args.alt, 0, 0, 0, 0, 0, 0, 0, 0,
        )
        p = mh.wait(m, "LOCAL_POSITION_NED", 120, lambda p: math.hypot(p.x - n, p.y - e) < 1.0)
        print(f"reached corner north {p.x:7.1f} m, east {p.y:7.1f} m")
    mh.set_mode(m, "LAND")
    mh.wait(m, "HEARTBEAT", 120, lambda h: not h.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    truth = mh.wait(m, "SIM_STATE", 5)
    odo = mh.wait(m, "LOCAL_POSITION_NED", 5)
    print(f"landed; odometry says north {odo.x:.2f} east {odo.y:.2f}; ground truth lat {truth.lat_int} lon {truth.lon_int}")


if __name__ == "__main__":
    main()
