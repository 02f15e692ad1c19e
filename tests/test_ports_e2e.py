"""A port another process holds ends a service at once, with one line that names the port,
what it is for and the holder's pid: no traceback. The test holds the ports itself."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import uuid

import pytest

from handover.procs import REPO_ROOT, free_udp_port

pytestmark = pytest.mark.e2e

BRIDGE = "services.headset_bridge.service"


def held(kind: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    if kind == socket.SOCK_STREAM:
        s.listen()
    return s


def run(module: str, args: list[str]) -> subprocess.CompletedProcess:
    prefix = f"handover/test/{uuid.uuid4().hex[:10]}"
    return subprocess.run([sys.executable, "-m", module, "--prefix", prefix, *args],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("kind, module, args, what", [
    (socket.SOCK_DGRAM, BRIDGE, ["--udp", "127.0.0.1:{port}"],
     "headset_bridge: the bridge's headset UDP port"),
    (socket.SOCK_DGRAM, BRIDGE, ["--udp", "127.0.0.1:{free}", "--timing", "realtime",
                                 "--client", "hts", "--hts-udp", "127.0.0.1:{port}",
                                 "--hts-tcp", "off"],
     "headset_bridge: the bridge's HTS UDP port"),
    (socket.SOCK_STREAM, BRIDGE, ["--udp", "127.0.0.1:{free}", "--timing", "realtime",
                                  "--client", "hts", "--hts-udp", "off",
                                  "--hts-tcp", "127.0.0.1:{port}"],
     "headset_bridge: the bridge's HTS TCP port"),
    (socket.SOCK_STREAM, BRIDGE, ["--udp", "127.0.0.1:{free}", "--timing", "realtime",
                                  "--web", "127.0.0.1:{port}"],
     "headset_bridge: the bridge's headset page port"),
    # Any service can be the cell's router; the gripper module starts quickest.
    (socket.SOCK_STREAM, "services.gripper.service",
     ["--mode", "router", "--listen", "tcp/127.0.0.1:{port}"],
     "gripper: the Zenoh router's TCP listen port"),
], ids=["bridge-udp", "hts-udp", "hts-tcp", "page", "router"])
def test_a_service_on_a_port_in_use_exits_with_one_line_naming_port_and_holder(
        kind, module, args, what):
    with held(kind) as holder:
        port = holder.getsockname()[1]
        done = run(module, [a.format(port=port, free=free_udp_port()) for a in args])
    out = done.stdout + done.stderr
    assert done.returncode != 0, out
    assert "Traceback" not in out, out
    line = f"{what} 127.0.0.1:{port} is in use by pid {os.getpid()} ("
    assert line in done.stderr, out
    assert "pytest" in done.stderr, out  # the holder's command line
    last = [s for s in done.stderr.splitlines() if s.strip()][-1]
    assert last.startswith(what), out  # the reason is the last word, not buried
