"""Two clients at once — a ground station (255/190) and a companion (1/195) on their own links —
plus TCP, signing, impairment and a hostile client, against the SITL process."""

import time

from mavhelpers import (
    MAV_RESULT_ACCEPTED,
    command,
    download,
    load_wpl,
    loader_to_items,
    origin,
    wait,
    write_wpl,
)
from pymavlink import mavutil

mav = mavutil.mavlink

SQUARE = [(20.0, -20.0), (20.0, 0.0), (0.0, 0.0), (0.0, -20.0)]


def companion_heartbeat(c):
    c.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)


def test_routing_between_the_ground_station_and_the_companion(make_sitl):
    s = make_sitl(companion=True)
    gcs, comp = s.client, s.companion
    # The companion's heartbeat and STATUSTEXT reach the ground station through the vehicle.
    companion_heartbeat(comp)
    comp.mav.statustext_send(mav.MAV_SEVERITY_INFO, b"sightline: planning")
    hb = wait(gcs, "HEARTBEAT", 5, lambda h: h.get_srcComponent() == 195)
    assert hb is not None and hb.get_srcSystem() == 1 and hb.type == mav.MAV_TYPE_ONBOARD_CONTROLLER
    txt = wait(gcs, "STATUSTEXT", 5, lambda t: t.get_srcComponent() == 195)
    assert txt is not None and txt.text == "sightline: planning"
    # A command from the ground station to (1, 195) reaches the companion, its ACK comes back.
    gcs.mav.command_long_send(1, 195, mav.MAV_CMD_USER_1, 0, 0, 0, 0, 0, 0, 0, 0)
    cmd = wait(comp, "COMMAND_LONG", 5, lambda c: c.command == mav.MAV_CMD_USER_1)
    assert cmd is not None and cmd.get_srcSystem() == 255
    comp.mav.command_ack_send(mav.MAV_CMD_USER_1, mav.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
    ack = wait(gcs, "COMMAND_ACK", 5, lambda a: a.command == mav.MAV_CMD_USER_1)
    assert ack is not None and ack.get_srcComponent() == 195 and ack.result == mav.MAV_RESULT_ACCEPTED
    # ...and the vehicle did not answer it itself.
    assert wait(gcs, "COMMAND_ACK", 1, lambda a: a.command == mav.MAV_CMD_USER_1) is None


def test_stream_rates_are_per_link(make_sitl):
    s = make_sitl(companion=True)
    gcs, comp = s.client, s.companion
    assert command(gcs, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 331, -1) == MAV_RESULT_ACCEPTED
    assert command(comp, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 331, 100000) == MAV_RESULT_ACCEPTED
    comp.mav.command_long_send(1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 331, 0, 0, 0, 0, 0, 0)
    mi = wait(comp, "MESSAGE_INTERVAL", 5, lambda m: m.message_id == 331)
    assert mi.interval_us == 100000
    gcs.mav.command_long_send(1, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 331, 0, 0, 0, 0, 0, 0)
    assert wait(gcs, "MESSAGE_INTERVAL", 5, lambda m: m.message_id == 331).interval_us == -1
    # The landmark feed's interval is reported too (0 = per detection, on).
    gcs.mav.command_long_send(1, 100, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 43210, 0, 0, 0, 0, 0, 0)
    assert wait(gcs, "MESSAGE_INTERVAL", 5, lambda m: m.message_id == 43210).interval_us == 0
    a = wait(comp, "ODOMETRY", 5)
    b = wait(comp, "ODOMETRY", 5)
    assert abs((b.time_usec - a.time_usec) - 100000) <= 5000
    assert wait(gcs, "ODOMETRY", 1) is None or wait(gcs, "ODOMETRY", 1) is None


def by_hand_upload(m, items, timeout=30.0, retry_s=1.0):
    """An upload that survives loss: MISSION_COUNT and the last item are repeated until answered."""
    deadline = time.monotonic() + timeout
    last = -1.0
    requested = False
    while time.monotonic() < deadline:
        if time.monotonic() - last > retry_s:
            last = time.monotonic()
            if not requested:
                m.mav.mission_count_send(1, 1, len(items), 0)
            else:
                m.mav.send(items[-1])
        msg = m.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=0.2)
        # Only the autopilot's answers: another component's MISSION_ACK to (1, 0) is routed here
        # too, as ArduPilot routes it.
        if msg is None or (msg.get_srcSystem(), msg.get_srcComponent()) != (1, 1):
            continue
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        requested = True
        last = time.monotonic()
        if 0 <= msg.seq < len(items):
            m.mav.send(items[msg.seq])
    raise TimeoutError("upload did not finish")


def lossy_download(m, timeout=40.0):
    """A download that repeats MISSION_REQUEST_LIST and each item request until answered."""
    deadline = time.monotonic() + timeout
    cnt = None
    while cnt is None and time.monotonic() < deadline:
        m.mav.mission_request_list_send(1, 1, 0)
        cnt = wait(m, "MISSION_COUNT", 1.0)
    items = []
    for seq in range(cnt.count):
        while time.monotonic() < deadline:
            m.mav.mission_request_int_send(1, 1, seq, 0)
            it = wait(m, "MISSION_ITEM_INT", 1.0, lambda i, s=seq: i.seq == s)
            if it is not None:
                items.append(it)
                break
    m.mav.mission_ack_send(1, 1, 0, 0)
    return items


def mission(m, tmp_path):
    org = origin(m)
    path = tmp_path / "mission.waypoints"
    write_wpl(path, org, SQUARE, 10.0, org[2])
    return loader_to_items(m, load_wpl(path))


def test_companion_upload_while_the_ground_station_downloads(make_sitl, tmp_path):
    s = make_sitl(companion=True)
    gcs, comp = s.client, s.companion
    items = mission(comp, tmp_path)
    comp.mav.mission_count_send(1, 1, len(items), 0)
    first = wait(comp, ["MISSION_REQUEST", "MISSION_REQUEST_INT"], 5)
    assert first is not None and first.seq == 0
    # The ground station's download and its own upload attempt happen meanwhile.
    gcs.mav.mission_count_send(1, 1, 3, 0)
    denied = wait(gcs, "MISSION_ACK", 5)
    assert denied.type == mav.MAV_MISSION_DENIED
    assert len(download(gcs)) <= 1
    # Nothing of that reached the companion's transfer: it completes.
    comp.mav.send(items[0])
    assert by_hand_upload(comp, items) == mav.MAV_MISSION_ACCEPTED
    back = download(gcs)
    assert [(i.x, i.y, i.command) for i in back[1:]] == [(i.x, i.y, i.command) for i in items[1:]]


def test_tcp_serves_several_clients(make_sitl):
    s = make_sitl(tcp=True)
    a = mavutil.mavlink_connection(f"tcp:127.0.0.1:{s.tcp_port}", source_system=254, source_component=190)
    b = mavutil.mavlink_connection(f"tcp:127.0.0.1:{s.tcp_port}", source_system=253, source_component=190)
    try:
        for c in (a, b):
            hb = c.wait_heartbeat(timeout=10)
            assert hb is not None and hb.get_srcComponent() == 1
        assert command(a, mav.MAV_CMD_REQUEST_MESSAGE, 148) == MAV_RESULT_ACCEPTED
        assert wait(a, "AUTOPILOT_VERSION", 5) is not None
        # The reply went to the asker only; both keep their telemetry.
        assert wait(b, "AUTOPILOT_VERSION", 1) is None
        assert wait(b, "ATTITUDE", 5) is not None
    finally:
        a.close()
        b.close()


def test_signing_both_ways_and_replay_rejected(make_sitl):
    s = make_sitl(signing_key="sightline test key")
    m = s.client
    # The SITL's frames carry good signatures (pymavlink verified them to deliver them).
    assert m.mav.signing.goodsig_count > 0
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 148) == MAV_RESULT_ACCEPTED
    # A signed frame replayed byte for byte is refused.
    msg = m.mav.command_long_encode(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 300, 0, 0, 0, 0, 0, 0)
    m.mav.send(msg)
    assert wait(m, "COMMAND_ACK", 5, lambda a: a.command == mav.MAV_CMD_REQUEST_MESSAGE) is not None
    m.write(msg.get_msgbuf())
    assert wait(m, "COMMAND_ACK", 1.5, lambda a: a.command == mav.MAV_CMD_REQUEST_MESSAGE) is None
    # Unsigned frames are refused.
    m.mav.signing.sign_outgoing = False
    m.mav.command_long_send(1, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    assert wait(m, "COMMAND_ACK", 1.5) is None
    m.mav.signing.sign_outgoing = True
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 148) == MAV_RESULT_ACCEPTED


def test_upload_and_download_under_30_percent_loss_both_ways(make_sitl, tmp_path):
    s = make_sitl(extra=["--link-loss", "0.3", "--link-duplicate", "0.05", "--link-reorder", "0.05"])
    m = s.client
    items = mission(m, tmp_path)
    assert by_hand_upload(m, items, timeout=60) == mav.MAV_MISSION_ACCEPTED
    back = lossy_download(m)
    assert [(i.x, i.y, i.z, i.command) for i in back[1:]] == [(i.x, i.y, i.z, i.command) for i in items[1:]]


def test_hostile_frames_do_not_stop_the_replies(make_sitl):
    s = make_sitl()
    m = s.client
    deadline = time.monotonic() + 3.0
    n = 0
    while time.monotonic() < deadline:
        n += 1
        m.write(bytes([0xFD, 9, 0, 0, n & 255, 255, 190, 76, 0, 0]) + bytes(range(40)))
        m.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0.5, 0, 0, 0, 0, 0)
        m.mav.command_long_send(1, 1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 30, 1e30, 0, 0, 0, 0, 0)
        m.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0b100111000111, 0, 0, 0, float("nan"), 0, 0, 0, 0, 0, float("nan"), 0)
        m.mav.command_long_send(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0)
        # Keep reading, so this client's own socket buffer does not overflow and drop the reply.
        while m.recv_msg() is not None:
            pass
    t0 = time.monotonic()
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 148, timeout=5) == MAV_RESULT_ACCEPTED
    assert wait(m, "AUTOPILOT_VERSION", 5) is not None
    assert time.monotonic() - t0 < 2.0
    # The heartbeat rate is clamped (50 Hz of virtual time at the 10x speed factor: ≤ 500 per wall s).
    t0 = time.monotonic()
    hbs = 0
    while time.monotonic() - t0 < 1.0:
        hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
        if hb is not None and hb.get_srcComponent() == 1:
            hbs += 1
    assert 0 < hbs <= 550, hbs
    assert s.alive()


def test_a_five_second_link_cut_leaves_the_vehicle_holding(make_sitl):
    from mavhelpers import arm, set_mode, takeoff, wait_altitude

    s = make_sitl(extra=["--link-blackout", "3:5"])
    m = s.client
    assert set_mode(m, "GUIDED") == MAV_RESULT_ACCEPTED
    assert arm(m) == MAV_RESULT_ACCEPTED
    assert takeoff(m, 10) == MAV_RESULT_ACCEPTED
    before = wait_altitude(m, 10.0, 0.5, 20)
    assert before is not None
    # The cut: nothing arrives for a while, then telemetry resumes.
    deadline = time.monotonic() + 20
    while m.recv_match(blocking=True, timeout=1.0) is not None:
        assert time.monotonic() < deadline, "no cut happened"
    assert wait(m, "HEARTBEAT", 15, lambda h: h.get_srcComponent() == 1) is not None
    hb = wait(m, "HEARTBEAT", 5, lambda h: h.get_srcComponent() == 1)
    assert mavutil.mode_string_v10(hb) == "GUIDED" and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    after = wait(m, "LOCAL_POSITION_NED", 5)
    assert abs(after.z - before.z) < 0.5 and abs(after.x - before.x) < 0.5 and abs(after.y - before.y) < 0.5
    assert command(m, mav.MAV_CMD_REQUEST_MESSAGE, 148) == MAV_RESULT_ACCEPTED
