#!/usr/bin/env python3
"""Writes pymavlink_stream.bin: frames encoded by pymavlink from crates/mavlink/definitions/sightline.xml.

The Rust test `mav::frame::tests::decodes_the_pymavlink_fixture` decodes it, so the CRC_EXTRA of
LANDMARK_OBSERVATION and the field layout are checked against an independent implementation.
Regenerate (pymavlink 2.4.50):
    python -m pymavlink.tools.mavgen --lang=Python3 --wire-protocol=2.0 \
        --output=sightline_dialect.py crates/mavlink/definitions/sightline.xml
    python tests/data/mav/make_pymavlink_stream.py sightline_dialect.py tests/data/mav/pymavlink_stream.bin
"""
import importlib.util
import math
import sys

spec = importlib.util.spec_from_file_location("sightline_dialect", sys.argv[1])
d = importlib.util.module_from_spec(spec)
spec.loader.exec_module(d)


class Sink:
    def __init__(self):
        self.data = bytearray()

    def write(self, b):
        self.data += b


sink = Sink()
mav = d.MAVLink(sink, srcSystem=1, srcComponent=1)
nan = float("nan")
for i in range(5):
    mav.heartbeat_send(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_ARDUPILOTMEGA,
                       d.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, d.MAV_STATE_STANDBY)
    mav.landmark_observation_send(1_000_000 + i, 3_000_000_000 + i, 1,
                                  d.LANDMARK_OBSERVATION_FRAME_CAMERA_FRD, 12.5 + i, 0.25, -0.125,
                                  [0.04, 0.001, 0.0, 0.0001, 0.0, 0.0002], nan, nan, nan, 90)
    mav.odometry_send(2_000_000 + i, d.MAV_FRAME_LOCAL_FRD, d.MAV_FRAME_BODY_FRD, 1.0 + i, 2.0, -3.0,
                      [1.0, 0.0, 0.0, 0.0], 0.5, 0.0, 0.0, 0.0, 0.0, 0.1,
                      [nan] + [0.0] * 20, [nan] + [0.0] * 20, 7, d.MAV_ESTIMATOR_TYPE_VIO, 75)
    mav.mission_item_int_send(1, 1, i, d.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, d.MAV_CMD_NAV_WAYPOINT,
                              0, 1, 0.0, 0.0, 0.0, nan, 473977420 + i, 85455940, 20.0,
                              d.MAV_MISSION_TYPE_MISSION)
open(sys.argv[2], "wb").write(bytes(sink.data))
print(len(sink.data), "bytes,", 20, "frames")
