"""LANDMARK_OBSERVATION and SIM_STATE against the world; garbage on the port."""

import math
import random
import tomllib

from mavhelpers import MAV_RESULT_ACCEPTED, arm, command, latlon_to_enu, origin, set_mode, takeoff, wait, wait_altitude
from pymavlink import mavutil

mav = mavutil.mavlink


def world_of(sitl):
    with open(sitl.world, "rb") as f:
        return tomllib.load(f)


def sim_enu(org, s):
    """SIM_STATE position → world ENU (the vehicle's local chart around the origin)."""
    east, north = latlon_to_enu(org, s.lat_int * 1e-7, s.lon_int * 1e-7)
    return east, north, s.alt - org[2]


def test_sim_state_consistent_with_the_world(sitl):
    m = sitl.client
    w = world_of(sitl)
    org = origin(m)
    assert abs(org[0] - w["origin"]["lat_deg"]) < 1e-6 and abs(org[1] - w["origin"]["lon_deg"]) < 1e-6
    s = wait(m, "SIM_STATE", 5)
    e, n, u = sim_enu(org, s)
    sx, sy, _ = w["start"]["p_enu_m"]
    assert abs(e - sx) < 0.05 and abs(n - sy) < 0.05 and abs(u) < 0.05  # on the ground below start
    assert abs(s.yaw - (math.pi / 2 - math.radians(w["start"].get("yaw_deg", 0.0)))) < 0.01
    assert set_mode(m, "GUIDED") == MAV_RESULT_ACCEPTED
    assert arm(m) == MAV_RESULT_ACCEPTED
    assert takeoff(m, 10) == MAV_RESULT_ACCEPTED
    assert wait_altitude(m, 10.0, 0.4, 30)
    s = wait(m, "SIM_STATE", 5)
    e, n, u = sim_enu(org, s)
    assert abs(u - 10.0) < 0.6 and abs(e - sx) < 0.5 and abs(n - sy) < 0.5


def test_landmark_observations_decode_and_match_truth(sitl):
    m = sitl.client
    w = world_of(sitl)
    lm = w["landmarks"][0]["p_enu_m"]
    org = origin(m)
    assert set_mode(m, "GUIDED") == MAV_RESULT_ACCEPTED
    assert arm(m) == MAV_RESULT_ACCEPTED
    assert takeoff(m, 10) == MAV_RESULT_ACCEPTED
    assert wait_altitude(m, 10.0, 0.4, 30)
    # Fly east along y = -20 (NED: x north = -20, y east = 40): the landmark at (50, 0) is ahead-left.
    m.mav.set_position_target_local_ned_send(0, 1, 1, mav.MAV_FRAME_LOCAL_NED, 0b110111111000, -20, 40, -10, 0, 0, 0, 0, 0, 0, 0, 0)
    obs = []
    last_truth = None
    while len(obs) < 20:
        msg = wait(m, ["LANDMARK_OBSERVATION", "SIM_STATE"], 10)
        assert msg is not None, "no LANDMARK_OBSERVATION"
        if msg.get_type() == "SIM_STATE":
            last_truth = msg
        elif last_truth is not None:
            obs.append((msg, last_truth))
    for o, s in obs:
        assert o.get_msgId() == 43210
        assert o.frame == 0  # camera FRD
        assert 0 < o.range <= 60.0
        assert abs(o.azimuth) <= math.radians(45) + 0.1
        assert o.azimuth < 0  # FRD: positive right, the landmark is to the left
        assert abs(o.covariance[0] - 0.25) < 1e-6 and abs(o.covariance[3] - math.radians(1) ** 2) < 1e-9
        e, n, u = sim_enu(org, s)
        true_range = math.dist((e, n, u), lm)
        # The SIM_STATE sample is at most 1/30 s older than the image; 5 m/s × 33 ms + 4σ noise.
        assert abs(o.range - true_range) < 2.0 + 0.2, (o.range, true_range)
    # One track identity while it is kept in view from nearby directions.
    assert len({o.track_id for o, _ in obs}) == 1


def test_garbage_and_truncated_frames_do_not_stop_it(sitl):
    m = sitl.client
    peer = next(iter(m.clients))  # the SITL's sending address (udpin side keeps a client set)
    sock = m.port
    rng = random.Random(7)
    good = m.mav.command_long_encode(1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(m.mav)
    for i in range(200):
        kind = i % 4
        if kind == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif kind == 1:
            data = good[: rng.randrange(1, len(good))]  # truncated
        elif kind == 2:
            bad = bytearray(good)
            bad[-1] ^= 0xFF  # bad CRC
            data = bytes(bad)
        else:
            data = b"\xfd\xff" + bytes(rng.randrange(256) for _ in range(20))  # absurd length
        sock.sendto(data, peer)
    # Unknown message id in a well-formed frame, and a v1 frame.
    sock.sendto(bytes([0xFD, 1, 0, 0, 0, 255, 190, 0x39, 0x30, 0x00, 0, 0x12, 0x34]), peer)
    assert sitl.alive()
    hb = wait(m, "HEARTBEAT", 5)
    assert hb is not None
    # Still answers commands.
    assert set_mode(m, "GUIDED") == MAV_RESULT_ACCEPTED
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 148) == MAV_RESULT_ACCEPTED
    # The bad CRC arm command was not obeyed.
    hb = wait(m, "HEARTBEAT", 5)
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
