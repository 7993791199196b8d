"""`sightline sitl` and `sightline run` as separate processes on loopback, with a pymavlink
ground station on the SITL's GCS port: it flies the survey, the daemon plans at its end and
uploads T2, the ground station sees the daemon's heartbeat and decision, downloads T2's waypoints,
sees every item reached and the vehicle at the goal; MAV_CMD_USER_1 asks the daemon to plan."""

import math
import os
import pathlib
import socket
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "sitl" / "examples"))

import mavhelpers as mh  # noqa: E402
from conftest import sitl_binary  # noqa: E402
from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink
GOAL = (50.0, 40.0)
T2 = [(200, -60), (-20, -60), (-20, -20), (30, -20), (30, 40), (50, 40)]
SPEED = 8.0


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Pair:
    """A SITL with a GCS (this pymavlink client) and a companion port, and the daemon on it."""

    def __init__(self, tmp, daemon_args=(), sitl_args=()):
        self.gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        gcs_port = self.gcs.port.getsockname()[1]
        comp_port = free_udp_port()
        self.sitl_log = open(tmp / "sitl.log", "w")
        self.daemon_log = open(tmp / "daemon.log", "w")
        self.sitl = subprocess.Popen(
            [sitl_binary(), "sitl", "--world", str(ROOT / "sitl/worlds/one-landmark.toml"),
             "--speed", str(SPEED), "--gcs", f"udpout:127.0.0.1:{gcs_port}",
             "--companion", f"udpin:127.0.0.1:{comp_port}", *sitl_args],
            stdout=subprocess.DEVNULL, stderr=self.sitl_log)
        self.tlog = tmp / "daemon.tlog"
        self.daemon = subprocess.Popen(
            [sitl_binary(), "run", "--config", str(ROOT / "config/sightline.toml"),
             "--connect", f"udpout:127.0.0.1:{comp_port}", "--tlog", str(self.tlog),
             "--json-log", str(tmp / "decisions.jsonl"), *daemon_args],
            stdout=subprocess.DEVNULL, stderr=self.daemon_log)
        if self.gcs.wait_heartbeat(timeout=20) is None:
            raise RuntimeError("no SITL heartbeat")

    def close(self):
        for p in (self.daemon, self.sitl):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
        self.gcs.close()
        self.sitl_log.close()
        self.daemon_log.close()


@pytest.fixture
def pair(tmp_path):
    p = Pair(tmp_path)
    yield p
    p.close()


def wait_daemon_heartbeat(m, timeout=20.0):
    return mh.wait(m, "HEARTBEAT", timeout, lambda h: h.get_srcComponent() == 195)


def survey_items(m, org):
    """Home, take-off to 10 m, the survey's end P = (200, -20)."""
    lat, lon = mh.enu_to_latlon(org, 200.0, -20.0)
    f = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    return [
        mh.item_int(m, 0, mav.MAV_FRAME_GLOBAL_INT, mav.MAV_CMD_NAV_WAYPOINT, 1, 1, 0, 0, 0, 0,
                    int(org[0] * 1e7), int(org[1] * 1e7), org[2]),
        mh.item_int(m, 1, f, mav.MAV_CMD_NAV_TAKEOFF, 0, 1, 0, 0, 0, 0, 0, 0, 10.0),
        mh.item_int(m, 2, f, mav.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                    int(lat * 1e7), int(lon * 1e7), 10.0),
    ]


def wait_origin(m, timeout=30.0):
    """The vehicle's origin (the daemon sets it when the vehicle has none)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 49, 0, 0, 0, 0, 0, 0)
        o = mh.wait(m, "GPS_GLOBAL_ORIGIN", 1.0)
        if o is not None:
            return o.latitude * 1e-7, o.longitude * 1e-7, o.altitude * 1e-3
    raise TimeoutError("no GPS_GLOBAL_ORIGIN")


def test_the_daemon_plans_at_the_survey_end_and_flies_t2_to_the_goal(pair):
    fly_survey_plan_goal(pair)


@pytest.mark.skipif(os.environ.get("SIGHTLINE_VISION") != "1",
                    reason="needs a binary built with --features vision (SIGHTLINE_VISION=1)")
def test_with_the_sift_camera_the_daemon_flies_unmodified_and_uploads_its_choice(tmp_path):
    # The SITL renders its camera and OpenCV's SIFT + RANSAC decide the track ids; the wire and
    # the daemon are the same, and the landmark seen again along T2 is re-identified.
    p = Pair(tmp_path, sitl_args=("--camera", "sift"))
    try:
        fly_survey_plan_goal(p)
    finally:
        p.close()


def fly_survey_plan_goal(pair):
    m = pair.gcs
    m.target_system, m.target_component = 1, 1
    org = wait_origin(m)
    result, _ = mh.upload(m, survey_items(m, org))
    assert result == mav.MAV_MISSION_ACCEPTED
    assert mh.set_mode(m, "GUIDED") == mh.MAV_RESULT_ACCEPTED
    assert mh.arm(m) == mh.MAV_RESULT_ACCEPTED
    assert mh.command(m, mav.MAV_CMD_MISSION_START, 1, 0) == mh.MAV_RESULT_ACCEPTED
    # The survey: 10 m up, 200 m east at 5 m/s (at SPEED x).
    decision = mh.wait(m, "STATUSTEXT", 120.0, lambda s: "chosen" in s.text)
    assert decision is not None, "no decision STATUSTEXT from the daemon"
    assert decision.get_srcComponent() == 195
    assert decision.text.startswith("sightline: T2 chosen"), decision.text
    assert wait_daemon_heartbeat(m) is not None, "the daemon's heartbeat reaches the GCS"
    # The daemon's upload, then AUTO: download what the vehicle holds.
    auto = mh.wait(m, "HEARTBEAT", 30.0, lambda h: h.get_srcComponent() == 1 and h.custom_mode == 3)
    assert auto is not None, "the daemon put the vehicle in AUTO"
    items = mh.download(m)
    assert len(items) == len(T2) + 1
    for it, (e, n) in zip(items[1:], T2):
        east, north = mh.latlon_to_enu(org, it.x * 1e-7, it.y * 1e-7)
        # Map → odometry correction at the planning point: metres, not tens of metres.
        assert math.hypot(east - e, north - n) < 10.0, (it.seq, east, north, e, n)
    # Re-uploads of the remaining items renumber them, so the daemon says when the last is reached.
    done = mh.wait(m, "STATUSTEXT", 200.0, lambda s: "goal reached" in s.text)
    assert done is not None, "the plan was flown to its last item"
    sim = mh.wait(m, "SIM_STATE", 10.0)
    east, north = mh.latlon_to_enu(org, sim.lat_int * 1e-7, sim.lon_int * 1e-7)
    assert math.hypot(east - GOAL[0], north - GOAL[1]) < 8.0, (east, north)
    # Our tlog is readable by pymavlink and holds both directions.
    pair.daemon.terminate()
    pair.daemon.wait(timeout=10)
    log = mavutil.mavlink_connection(str(pair.tlog), dialect="sightline")
    srcs = set()
    n = 0
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        n += 1
        srcs.add(msg.get_srcComponent())
    assert n > 1000 and 195 in srcs and 1 in srcs, (n, srcs)


def test_user_1_asks_the_daemon_to_plan(pair):
    m = pair.gcs
    assert wait_daemon_heartbeat(m) is not None
    wait_origin(m)
    # Before any landmark is mapped the daemon refuses, saying why.
    m.mav.command_long_send(1, 195, mav.MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = why = None
    deadline = time.monotonic() + 20.0
    while (ack is None or why is None) and time.monotonic() < deadline:
        msg = m.recv_match(type=["COMMAND_ACK", "STATUSTEXT"], blocking=True, timeout=0.5)
        if msg is None:
            continue
        if msg.get_type() == "COMMAND_ACK" and msg.command == mav.MAV_CMD_USER_1:
            ack = msg
        elif msg.get_type() == "STATUSTEXT" and "cannot plan" in msg.text:
            why = msg
    assert ack is not None and ack.result == mh.MAV_RESULT_DENIED
    assert why is not None and "no map yet" in why.text, why
