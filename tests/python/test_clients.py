"""Real ground-station software against the SITL: MAVProxy scripted with --cmd (``wp load`` of a
QGC WPL file over TCP, also under 30 % loss) and MAVSDK-Python (``mission_raw`` upload and
download, ``telemetry``), each checked from a pymavlink ground station on another link."""

import asyncio
import os
import subprocess
import sys
import time

import pytest
from mavhelpers import download, origin, wait, write_wpl
from pymavlink import mavutil

mav = mavutil.mavlink

SQUARE = [(20.0, -20.0), (20.0, 0.0), (0.0, 0.0), (0.0, -20.0)]


def mavproxy_bin():
    return os.path.join(os.path.dirname(sys.executable), "mavproxy.py")


def wait_for_mission(m, n, timeout):
    """Downloads until the stored mission has ``n`` items (None on time-out)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            items = download(m, timeout=3.0)
        except TimeoutError:
            continue
        if len(items) == n:
            return items
        m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
    return None


@pytest.mark.parametrize("loss", ["0", "0.3"])
def test_mavproxy_wp_load_over_tcp(make_sitl, tmp_path, loss):
    s = make_sitl(tcp=True, extra=["--link-loss", loss])
    m = s.client
    org = origin(m) if loss == "0" else (32.7767, 35.0231, 200.0)
    path = tmp_path / "square.waypoints"
    write_wpl(path, org, SQUARE, 10.0, org[2])
    n = 2 + len(SQUARE) + 1
    log = open(tmp_path / "mavproxy.log", "w")
    # --cmd runs before MAVProxy has found the vehicle; the load is typed on its console once its
    # heartbeat has come through the vehicle's routing to this ground station.
    proxy = subprocess.Popen(
        [
            sys.executable,
            mavproxy_bin(),
            f"--master=tcp:127.0.0.1:{s.tcp_port}",
            "--cmd",
            "set heartbeat 1; set moddebug 1",
        ],
        cwd=tmp_path,
        stdin=subprocess.PIPE,
        stdout=log,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        hb = None
        deadline = time.monotonic() + 30
        while hb is None and time.monotonic() < deadline:
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
            if hb is not None and hb.get_srcSystem() != 255:
                hb = None
        assert hb is not None, "MAVProxy's heartbeat did not reach the ground station"
        status = wait(m, "SYS_STATUS", 5)
        assert status.onboard_control_sensors_health & mav.MAV_SYS_STATUS_GEOFENCE
        proxy.stdin.write(f"wp load {path}\n")
        proxy.stdin.flush()
        items = wait_for_mission(m, n, 120 if loss != "0" else 30)
        assert items is not None, (tmp_path / "mavproxy.log").read_text()[-3000:]
        lines = [ln.split("\t") for ln in path.read_text().splitlines()[1:]]
        for it, ln in zip(items[1:], lines[1:]):
            assert it.command == int(ln[3])
            assert abs(it.x * 1e-7 - float(ln[8])) < 1e-6 and abs(it.y * 1e-7 - float(ln[9])) < 1e-6
            assert abs(it.z - float(ln[10])) < 1e-3
        text = (tmp_path / "mavproxy.log").read_text()
        assert "fence breach" not in text
    finally:
        proxy.terminate()
        try:
            proxy.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proxy.kill()
        log.close()


def test_mavsdk_mission_raw_and_telemetry(make_sitl, tmp_path):
    from mavhelpers import enu_to_latlon
    from mavsdk.asyncio import Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.component_type import ComponentType
    from mavsdk.plugins.mission_raw import MissionItem

    s = make_sitl(tcp=True)
    gcs = s.client
    org = origin(gcs)  # sets the origin on this GPS-denied vehicle

    items = [MissionItem(0, 0, 16, 1, 1, 0, 0, 0, 0, int(org[0] * 1e7), int(org[1] * 1e7), float(org[2]), 0)]
    items.append(MissionItem(1, 3, 22, 0, 1, 0, 0, 0, 0, 0, 0, 10.0, 0))
    for i, (e, nn) in enumerate(SQUARE):
        lat, lon = enu_to_latlon(org, e, nn)
        items.append(MissionItem(2 + i, 3, 16, 0, 1, 0, 0, 0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), 10.0, 0))

    async def fly():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"tcpout://127.0.0.1:{s.tcp_port}")
            system = await sdk.first_autopilot(timeout_s=20.0)
            assert system is not None, "MAVSDK found no autopilot"
            mission = MissionRawAsync(system)
            telemetry = TelemetryAsync(system)
            await mission.upload_mission(items)
            back = await mission.download_mission()
            armed = await telemetry.armed()
            pos = None
            async for p in telemetry.subscribe_position():
                pos = p
                break
            return back, armed, pos

    back, armed, pos = asyncio.run(asyncio.wait_for(fly(), 60))
    assert len(back) == len(items)
    assert [(b.x, b.y, b.command) for b in back[1:]] == [(i.x, i.y, i.command) for i in items[1:]]
    assert armed is False
    assert abs(pos.latitude_deg - org[0]) < 0.01 and abs(pos.longitude_deg - org[1]) < 0.01
    # The ground station on its own link sees the same mission.
    assert len(download(gcs)) == len(items)
