"""`handover view --web` serves the recording unauthenticated: on loopback only unless
--bind opens it, for both the page and the stream it reads the recording from."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest
import rerun as rr

from handover.procs import REPO_ROOT, free_port
from tests.cell import interrupt_group

pytestmark = pytest.mark.e2e


def listening_addresses(port: int) -> set[str]:
    """The IPv4/IPv6 addresses something listens on at TCP `port` (from /proc/net)."""
    found = set()
    for table, family in (("/proc/net/tcp", socket.AF_INET), ("/proc/net/tcp6",
                                                              socket.AF_INET6)):
        try:
            rows = open(table).read().splitlines()[1:]
        except FileNotFoundError:
            continue
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            address, port_hex = local.split(":")
            if state != "0A" or int(port_hex, 16) != port:  # 0A: LISTEN
                continue
            raw = bytes.fromhex(address)
            # /proc prints each 32-bit word in host (little-endian) order.
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            found.add(socket.inet_ntop(family, raw))
    return found


def served_on(tmp_path, extra: list[str]) -> dict[str, set[str]]:
    path = tmp_path / "s.rrd"
    if not path.exists():
        rec = rr.RecordingStream("test")
        rec.save(str(path))
        rec.log("/plots/x", rr.Scalars(1.0))
        rec.flush()
        rec.disconnect()
    web, grpc = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "handover", "view", str(path), "--web",
                             "--web-port", str(web), "--grpc-port", str(grpc), *extra],
                            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True,
                            env=dict(os.environ, BROWSER="true"))
    try:
        deadline = time.monotonic() + 30
        while not (listening_addresses(web) and listening_addresses(grpc)):
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, "the viewer never listened"
            time.sleep(0.1)
        return {"web": listening_addresses(web), "grpc": listening_addresses(grpc)}
    finally:
        interrupt_group(proc)


def test_the_web_viewer_listens_on_loopback_unless_bind_opens_it(tmp_path):
    assert served_on(tmp_path, []) == {"web": {"127.0.0.1"}, "grpc": {"127.0.0.1"}}
    assert served_on(tmp_path, ["--bind", "0.0.0.0"]) == {"web": {"0.0.0.0"},
                                                          "grpc": {"0.0.0.0"}}
