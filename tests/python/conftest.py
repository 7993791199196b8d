"""Fixtures: the SITL started as a process on a free loopback port, and a pymavlink client.

The client binds an ephemeral UDP port first (``udpin:127.0.0.1:0``) and the SITL is started with
``--gcs udpout:127.0.0.1:PORT``, exactly as ArduPilot's SITL streams to a ground station, so no
port is guessed and none can be taken in between.
"""

import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "sitl" / "examples"))

import mavhelpers  # noqa: E402  (sets MAVLINK20 and the dialect before mavutil is imported)
from pymavlink import mavutil  # noqa: E402

WORLDS = ROOT / "sitl" / "worlds"


def sitl_binary():
    b = os.environ.get("SIGHTLINE_BIN")
    if b:
        return b
    for p in (ROOT / "target" / "release" / "sightline", ROOT / "target" / "debug" / "sightline"):
        if p.exists():
            return str(p)
    raise RuntimeError("set SIGHTLINE_BIN or build the binary (cargo build --release)")


class Sitl:
    """A running SITL process and a connected pymavlink client."""

    def __init__(self, world="one-landmark.toml", speed=10.0, seed=None, extra=(), tmp=None):
        self.client = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=255, source_component=190
        )
        port = self.client.port.getsockname()[1]
        self.world = WORLDS / world
        args = [
            sitl_binary(),
            "sitl",
            "--world",
            str(self.world),
            "--speed",
            str(speed),
            "--gcs",
            f"udpout:127.0.0.1:{port}",
            "--companion",
            "none",
        ]
        if seed is not None:
            args += ["--seed", str(seed)]
        args += list(extra)
        self.log = open(tmp / "sitl.log", "w") if tmp else subprocess.DEVNULL
        self.proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=self.log)
        hb = self.client.wait_heartbeat(timeout=20)
        if hb is None:
            self.close()
            raise RuntimeError("the SITL sent no heartbeat")
        self.heartbeat = hb

    def alive(self):
        return self.proc.poll() is None

    def close(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.client.close()
        if self.log is not subprocess.DEVNULL:
            self.log.close()


@pytest.fixture
def make_sitl(tmp_path):
    started = []

    def make(**kw):
        s = Sitl(tmp=tmp_path, **kw)
        started.append(s)
        return s

    yield make
    for s in started:
        s.close()


@pytest.fixture
def sitl(make_sitl):
    return make_sitl()

