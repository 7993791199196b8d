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
    """A running SITL process and a connected pymavlink client (the ground station, 255/190);
    with ``companion=True`` a second client (the companion computer, 1/195) on its own link;
    with ``tcp=True`` a ``tcpin:`` endpoint on a free port (``self.tcp_port``)."""

    def __init__(
        self,
        world="one-landmark.toml",
        speed=10.0,
        seed=None,
        extra=(),
        tmp=None,
        companion=False,
        tcp=False,
        signing_key=None,
    ):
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
        self.companion = None
        if companion:
            self.companion = mavutil.mavlink_connection(
                "udpin:127.0.0.1:0", source_system=1, source_component=195
            )
            args += ["--out", f"udpout:127.0.0.1:{self.companion.port.getsockname()[1]}"]
        if tcp:
            # Port 0: the SITL picks a free port and logs it; nothing is guessed.
            args += ["--out", "tcpin:127.0.0.1:0"]
        if signing_key is not None:
            key_file = tmp / "signing.key"
            key_file.write_text(signing_key + "\n")
            args += ["--signing-key", str(key_file)]
        if seed is not None:
            args += ["--seed", str(seed)]
        args += list(extra)
        self.log_path = tmp / "sitl.log" if tmp else None
        self.log = open(self.log_path, "w") if tmp else subprocess.DEVNULL
        self.proc = subprocess.Popen(
            args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE if tcp else self.log, text=True
        )
        self.tcp_port = self._tcp_port() if tcp else None
        if signing_key is not None:
            # Everything the SITL sends is signed: the client must know the key to read it.
            import hashlib

            key = hashlib.sha256(signing_key.encode()).digest()
            for c in (self.client, self.companion):
                if c is not None:
                    c.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=None)
        hb = self.client.wait_heartbeat(timeout=20)
        if hb is None:
            self.close()
            raise RuntimeError("the SITL sent no heartbeat")
        self.heartbeat = hb
        if self.companion is not None and self.companion.wait_heartbeat(timeout=20) is None:
            self.close()
            raise RuntimeError("the SITL sent the companion no heartbeat")

    def _tcp_port(self):
        """The port of the tcpin endpoint, read from the SITL's log as it starts (it binds
        port 0); the rest of its log is copied on to the log file by a thread."""
        import re
        import threading

        port = None
        for line in self.proc.stderr:
            if self.log is not subprocess.DEVNULL:
                self.log.write(line)
            found = re.search(r"endpoint=tcpin:\S+ local=127\.0\.0\.1:(\d+)", line)
            if found:
                port = int(found.group(1))
                break
        if port is None:
            raise RuntimeError("the SITL exited before it opened its tcpin endpoint")

        def copy():
            for line in self.proc.stderr:
                if self.log is not subprocess.DEVNULL and not self.log.closed:
                    self.log.write(line)

        threading.Thread(target=copy, daemon=True).start()
        return port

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
        if self.companion is not None:
            self.companion.close()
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

