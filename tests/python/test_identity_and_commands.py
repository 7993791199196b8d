"""Heartbeat, modes, commands, parameters and message intervals, against the SITL process."""

from mavhelpers import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    arm,
    command,
    origin,
    set_mode,
    takeoff,
    wait,
    wait_altitude,
)
from pymavlink import mavutil

mav = mavutil.mavlink


def test_heartbeat_fields_and_mode_names(sitl):
    m = sitl.client
    hb = sitl.heartbeat
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == mav.MAV_TYPE_QUADROTOR
    assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.base_mode & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav.MAV_STATE_STANDBY
    assert hb.mavlink_version == 3
    assert m.flightmode == "STABILIZE"
    # The mode names pymavlink derives from custom_mode, for every mode the vehicle flies.
    for name in ["GUIDED", "LOITER", "BRAKE", "ALT_HOLD", "STABILIZE", "GUIDED"]:
        assert set_mode(m, name) == MAV_RESULT_ACCEPTED
        hb = wait(m, "HEARTBEAT", 5, lambda h: mavutil.mode_string_v10(h) == name)
        assert hb is not None, name
    # SET_MODE (the message, as pymavlink's set_mode sends it) works too.
    m.set_mode("LOITER")
    assert wait(m, "HEARTBEAT", 5, lambda h: mavutil.mode_string_v10(h) == "LOITER")
    m.set_mode("GUIDED")
    assert arm(m) == MAV_RESULT_ACCEPTED
    hb = wait(m, "HEARTBEAT", 5, lambda h: h.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == mav.MAV_STATE_ACTIVE
    assert hb.base_mode & mav.MAV_MODE_FLAG_GUIDED_ENABLED


def test_arm_and_takeoff_in_guided(sitl):
    m = sitl.client
    assert set_mode(m, "GUIDED") == MAV_RESULT_ACCEPTED
    assert arm(m) == MAV_RESULT_ACCEPTED
    assert takeoff(m, 10) == MAV_RESULT_ACCEPTED
    assert wait_altitude(m, 10.0, 0.5, 30) is not None
    st = wait(m, "EXTENDED_SYS_STATE", 5)
    assert st.landed_state == mav.MAV_LANDED_STATE_IN_AIR
    # A second take-off while flying is refused like ArduCopter's do_user_takeoff.
    assert takeoff(m, 20) == MAV_RESULT_FAILED


def test_commands_that_must_fail(sitl):
    m = sitl.client
    assert set_mode(m, "GUIDED") == MAV_RESULT_ACCEPTED
    assert takeoff(m, 10) == MAV_RESULT_FAILED  # disarmed
    assert command(m, 31999) == MAV_RESULT_UNSUPPORTED  # not in any dialect
    assert command(m, mav.MAV_CMD_DO_SET_SERVO, 5, 1500) == MAV_RESULT_UNSUPPORTED  # known, unsupported
    # COMMAND_INT with an unknown id is NACKed too (read from the raw frame).
    m.mav.command_int_send(1, 1, 0, 31998, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = wait(m, "COMMAND_ACK", 5, lambda a: a.command == 31998)
    assert ack is not None and ack.result == MAV_RESULT_UNSUPPORTED
    assert set_mode(m, "AUTO") == MAV_RESULT_FAILED  # no mission
    assert command(m, mav.MAV_CMD_DO_SET_MODE, 1, 12345) == MAV_RESULT_FAILED  # no such mode
    # Arming in GUIDED works; take-off then succeeds.
    assert arm(m) == MAV_RESULT_ACCEPTED
    assert takeoff(m, 5) == MAV_RESULT_ACCEPTED


def test_requested_messages(sitl):
    m = sitl.client
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 148) == MAV_RESULT_ACCEPTED
    v = wait(m, "AUTOPILOT_VERSION", 5)
    caps = v.capabilities
    for bit in [
        mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
        mav.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
        mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
        mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT,
    ]:
        assert caps & bit, bit
    assert not caps & mav.MAV_PROTOCOL_CAPABILITY_FTP
    # No home before the GPS-denied vehicle has an origin (as ArduPilot), then a home.
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 242) == MAV_RESULT_FAILED
    origin(m)
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 242) == MAV_RESULT_ACCEPTED
    home = wait(m, "HOME_POSITION", 5)
    assert home.latitude != 0 and home.longitude != 0
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 300) == MAV_RESULT_ACCEPTED
    pv = wait(m, "PROTOCOL_VERSION", 5)
    assert pv.version == 200
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 9999) == MAV_RESULT_FAILED


def test_parameters(sitl):
    m = sitl.client
    m.mav.param_request_list_send(1, 1)
    seen = {}
    count = None
    while count is None or len(seen) < count:
        p = wait(m, "PARAM_VALUE", 5)
        assert p is not None, f"got {len(seen)} of {count}"
        count = p.param_count
        seen[p.param_index] = (p.param_id, p.param_value)
    assert sorted(seen) == list(range(count))
    names = {n: (i, v) for i, (n, v) in seen.items()}
    assert names["WPNAV_SPEED"][1] == 500.0
    # By name and by index.
    m.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
    p = wait(m, "PARAM_VALUE", 5, lambda p: p.param_id == "RTL_ALT")
    assert p.param_value == 1500.0 and p.param_index == names["RTL_ALT"][0]
    m.mav.param_request_read_send(1, 1, b"", names["LAND_SPEED"][0])
    p = wait(m, "PARAM_VALUE", 5, lambda p: p.param_id == "LAND_SPEED")
    assert p.param_value == 50.0
    # PARAM_SET echoes the new value.
    m.mav.param_set_send(1, 1, b"WPNAV_SPEED", 800.0, mav.MAV_PARAM_TYPE_REAL32)
    p = wait(m, "PARAM_VALUE", 5, lambda p: p.param_id == "WPNAV_SPEED")
    assert p.param_value == 800.0 and p.param_count == count


def test_set_message_interval_is_honoured(sitl):
    m = sitl.client
    # ODOMETRY at 5 Hz of virtual time: consecutive time_usec 200 ms apart.
    assert command(m, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 331, 200000) == MAV_RESULT_ACCEPTED
    first = wait(m, "ODOMETRY", 5)
    stamps = [first.time_usec]
    while len(stamps) < 8:
        stamps.append(wait(m, "ODOMETRY", 5).time_usec)
    # The first few may have been queued before the change.
    gaps = [b - a for a, b in zip(stamps[3:], stamps[4:])]
    assert all(abs(g - 200000) <= 5000 for g in gaps), gaps
    # Off, then back to the default 30 Hz.
    assert command(m, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 331, -1) == MAV_RESULT_ACCEPTED
    hb = wait(m, "HEARTBEAT", 5)
    hb2 = wait(m, "HEARTBEAT", 5)
    assert hb is not None and hb2 is not None
    assert wait(m, "ODOMETRY", 0.3) is None
    assert command(m, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 331, 0) == MAV_RESULT_ACCEPTED
    a = wait(m, "ODOMETRY", 5)
    b = wait(m, "ODOMETRY", 5)
    assert abs((b.time_usec - a.time_usec) - 33333) <= 5000
