"""Mission upload/download by hand from a QGC WPL 110 file, and AUTO flights to completion."""

import math
import time

import pytest
from mavhelpers import (
    MAV_RESULT_ACCEPTED,
    arm,
    command,
    download,
    latlon_to_enu,
    load_wpl,
    loader_to_items,
    origin,
    set_mode,
    upload,
    wait,
    write_wpl,
)
from pymavlink import mavutil

mav = mavutil.mavlink

SQUARE = [(20.0, -20.0), (20.0, 0.0), (0.0, 0.0), (0.0, -20.0)]


def mission_file(m, tmp_path, points=SQUARE, alt=10.0):
    org = origin(m)
    path = tmp_path / "mission.waypoints"
    write_wpl(path, org, points, alt, org[2])
    return path


@pytest.mark.parametrize("exact", [False, True])
def test_upload_and_download_identical(make_sitl, tmp_path, exact):
    s = make_sitl(extra=[] if exact else ["--request-int"])
    m = s.client
    loader = load_wpl(mission_file(m, tmp_path))
    items = loader_to_items(m, loader)
    result, requests = upload(m, items)
    assert result == mav.MAV_MISSION_ACCEPTED
    # Every item requested in order, with the message kind the option asks for.
    assert [r[1] for r in requests] == list(range(len(items)))
    kind = "MISSION_REQUEST" if exact else "MISSION_REQUEST_INT"
    assert {r[0] for r in requests} == {kind}
    back = download(m)
    assert len(back) == len(items)
    # Item 0 comes back as home, as ArduPilot returns it.
    home = wait(m, "HOME_POSITION", 10)
    assert (back[0].x, back[0].y) == (home.latitude, home.longitude)
    for a, b in zip(items[1:], back[1:]):
        for f in ["seq", "frame", "command", "param1", "param2", "param3", "param4", "x", "y", "z", "autocontinue"]:
            assert getattr(a, f) == getattr(b, f), (a.seq, f, getattr(a, f), getattr(b, f))


def test_local_frames_refused(sitl):
    m = sitl.client
    items = [
        m.mav.mission_item_int_encode(1, 1, 0, 0, 16, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0),
        m.mav.mission_item_int_encode(1, 1, 1, mav.MAV_FRAME_LOCAL_NED, 16, 0, 1, 0, 0, 0, 0, 10, 0, -10, 0),
    ]
    result, _ = upload(m, items)
    assert result == mav.MAV_MISSION_UNSUPPORTED_FRAME


def fly_auto(m, timeout_s):
    """MISSION_START in GUIDED, armed; returns (reached seqs, MISSION_CURRENT seqs) at disarm."""
    assert set_mode(m, "GUIDED") == MAV_RESULT_ACCEPTED
    assert arm(m) == MAV_RESULT_ACCEPTED
    assert command(m, mav.MAV_CMD_MISSION_START, 0, 0) == MAV_RESULT_ACCEPTED
    reached, current = [], []
    armed_seen = False
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = m.recv_match(type=["MISSION_ITEM_REACHED", "MISSION_CURRENT", "HEARTBEAT"], blocking=True, timeout=0.5)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "MISSION_ITEM_REACHED":
            reached.append(msg.seq)
        elif t == "MISSION_CURRENT":
            if not current or current[-1] != msg.seq:
                current.append(msg.seq)
        elif msg.get_srcComponent() == 1:
            armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            armed_seen |= armed
            if armed_seen and not armed:
                return reached, current
    raise TimeoutError(f"mission not finished; reached {reached}")


def test_auto_flight_to_completion(make_sitl, tmp_path):
    s = make_sitl(speed=20.0)
    m = s.client
    items = loader_to_items(m, load_wpl(mission_file(m, tmp_path)))
    assert upload(m, items)[0] == mav.MAV_MISSION_ACCEPTED
    reached, current = fly_auto(m, 60)
    assert reached == list(range(1, len(items)))
    assert current == sorted(current) and current[-1] == len(items) - 1
    assert set(range(1, len(items))) <= set(current)
    st = wait(m, "EXTENDED_SYS_STATE", 5)
    assert st.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    # Landed where the odometry says the last waypoint is (drift makes the truth differ a little).
    g = wait(m, "LOCAL_POSITION_NED", 5)
    assert abs(g.x - (-20.0)) < 2.5 and abs(g.y - 0.0) < 2.5


def test_thesis_world_flight_within_30_s(make_sitl, tmp_path):
    """The SLAM leg to P = (200, -20), then T2 back around to the goal, at 30x real time."""
    s = make_sitl(world="multi-landmark.toml", speed=40.0)
    m = s.client
    t2 = [(200.0, -20.0), (200.0, -60.0), (-20.0, -60.0), (-20.0, -20.0), (30.0, -20.0), (30.0, 40.0), (50.0, 40.0)]
    items = loader_to_items(m, load_wpl(mission_file(m, tmp_path, points=t2)))
    assert upload(m, items)[0] == mav.MAV_MISSION_ACCEPTED
    # The test reads only mission progress: thin out the 30 Hz streams so a slow client keeps up.
    for msg_id in (331, 108):
        assert command(m, mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 200000) == MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    m.mav.param_set_send(1, 1, b"WPNAV_SPEED", 1000.0, mav.MAV_PARAM_TYPE_REAL32)
    assert wait(m, "PARAM_VALUE", 5, lambda p: p.param_id == "WPNAV_SPEED").param_value == 1000.0
    reached, _ = fly_auto(m, 30)
    wall = time.monotonic() - t0
    assert reached == list(range(1, len(items)))
    assert wall < 30.0
    sim = wait(m, "SIM_STATE", 5)
    org = origin(m)
    # Truly landed near the goal (50, 40), within the drift of ~700 m of flight, but not on it.
    east, north = latlon_to_enu(org, sim.lat_int * 1e-7, sim.lon_int * 1e-7)
    miss = math.hypot(east - 50.0, north - 40.0)
    assert 0.01 < miss < 15.0, (east, north)
