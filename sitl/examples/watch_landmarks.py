#!/usr/bin/env python3
"""Print LANDMARK_OBSERVATION detections (decoded with the generated sightline dialect) next to
the vehicle's odometry and ground truth. Run it beside any flight.

    .venv/bin/python sitl/examples/watch_landmarks.py --connect udpin:127.0.0.1:14550
"""

import argparse
import math

import mavhelpers as mh


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--connect", default="udpin:127.0.0.1:14550")
    ap.add_argument("--count", type=int, default=0, help="stop after this many (0 = never)")
    args = ap.parse_args()
    m = mh.connect(args.connect)
    n = 0
    tracks = {}
    while args.count == 0 or n < args.count:
        o = mh.wait(m, "LANDMARK_OBSERVATION", 60)
        if o is None:
            continue
        n += 1
        new = o.track_id not in tracks
        tracks[o.track_id] = tracks.get(o.track_id, 0) + 1
        print(
            f"t={o.time_usec * 1e-6:8.2f} s  track {o.track_id:3d}{' (new)' if new else '      '}  "
            f"range {o.range:6.2f} m  azimuth {math.degrees(o.azimuth):7.2f}°  elevation {math.degrees(o.elevation):6.2f}°"
        )
    print({k: v for k, v in sorted(tracks.items())})


if __name__ == "__main__":
    main()
