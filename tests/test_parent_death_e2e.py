"""Services die with the process that started them: after a SIGKILL of `handover run sim`
no service is left and their ports are free again; a service that ignores SIGTERM, and a
child it started, are killed after the service's grace."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
import uuid

import pytest

from handover.procs import REPO_ROOT, free_udp_port, private_cell_bus, wait_until
from shared.ports import port_holder
from tests.cell import children

pytestmark = pytest.mark.e2e


def alive(pid: int) -> bool:
    """Running (a zombie has ended: it only waits for a parent to reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
    except FileNotFoundError:
        return False
    return stat[stat.rfind(")") + 2] != "Z"


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode()
    except FileNotFoundError:
        return ""


def tcp_free(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as a router binds
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


def udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
        return True


SERVICE_GRACE_S = 5.0  # handover run's, for every service but the recorder


def _module(command: str) -> str:
    """The service module a `python -m <module> ...` command line runs."""
    words = command.split()
    return words[words.index("-m") + 1] if "-m" in words[:-1] else command


def test_a_killed_run_leaves_no_service_and_frees_its_ports(tmp_path):
    udp = free_udp_port()
    robot_bus, bus, router = private_cell_bus(tmp_path,
                                              f"handover/test/{uuid.uuid4().hex[:10]}")
    logs = tmp_path / "logs"
    run = subprocess.Popen(
        [sys.executable, "-m", "handover", "run", "sim", "--no-record", "--logs", str(logs),
         "--robot-bus", str(robot_bus), "--bus", str(bus), "--udp", f"127.0.0.1:{udp}"],
        cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    names = {"simbot": "simbot", "bridge": "headset_bridge", "gripper": "gripper"}
    try:
        def up() -> bool:
            assert run.poll() is None, run.stdout.read()
            return all(f"{service} up" in (logs / f"{name}.log").read_text()
                       for name, service in names.items()
                       if (logs / f"{name}.log").exists()) \
                and all((logs / f"{name}.log").exists() for name in names)

        assert wait_until(up, 90.0, poll_s=0.2), "the services never came up"
        services = children(run.pid)
        assert len(services) == len(names), [cmdline(p) for p in services]
        assert port_holder("tcp", router, "127.0.0.1") is not None
        assert port_holder("udp", udp, "127.0.0.1") is not None
        commands = {p: _module(cmdline(p)) for p in services}
        run.kill()
        run.wait(timeout=10)
        killed = time.monotonic()
        ended: dict[int, float] = {}

        def all_gone() -> bool:
            for p in services:
                if p not in ended and not alive(p):
                    ended[p] = time.monotonic() - killed
            return len(ended) == len(services)

        gone = wait_until(all_gone, 10.0, poll_s=0.05)
        assert gone, f"left running: {[commands[p] for p in services if p not in ended]}"
        # Each stops on SIGTERM at once (0.0-0.06 s measured); one that hangs on the way
        # out is killed when its 5 s grace ends (the bridge, in 2 of about 40 runs: its
        # log says where it was, "stopping" / "closing its session" / "down").
        took = {commands[p]: round(t, 2) for p, t in ended.items()}
        print(f"gone after SIGKILL of the run (s): {took}", file=sys.stderr)
        assert max(ended.values()) < SERVICE_GRACE_S + 1.0, took
    finally:
        if run.poll() is None:
            run.kill()
    # Their ports are free again: a new run could start at once.
    assert wait_until(lambda: tcp_free(router) and udp_free(udp), 5.0, poll_s=0.05)
    assert port_holder("tcp", router, "127.0.0.1") is None
    assert port_holder("udp", udp, "127.0.0.1") is None
    simbot = (logs / "simbot.log").read_text()
    assert "Traceback" not in simbot, simbot[-2000:]


ROOT = textwrap.dedent("""
    import sys, time
    from handover.procs import ServiceGroup
    group = ServiceGroup()
    group.start("stubborn", "tests.stubborn_service", [sys.argv[1]], grace_s=2.0)
    print("started", flush=True)
    time.sleep(600)
""")


def test_a_service_that_ignores_sigterm_and_its_child_are_killed_after_its_grace(tmp_path):
    pids = tmp_path / "pids"
    root = subprocess.Popen([sys.executable, "-c", ROOT, str(pids)], cwd=REPO_ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert wait_until(lambda: pids.exists() and pids.read_text().endswith("\n"), 30.0,
                          poll_s=0.05), root.stdout.read() if root.poll() is not None else ""
        service, child = map(int, pids.read_text().split())
        assert children(root.pid) == [service]  # the guardian is not one of the root's
        assert child in children(service)
        os.kill(root.pid, signal.SIGKILL)
        root.wait(timeout=10)
        killed = time.monotonic()
        time.sleep(1.0)  # within its grace: SIGTERM was sent, and ignored
        assert alive(service) and alive(child)
        assert wait_until(lambda: not alive(service) and not alive(child), 5.0, poll_s=0.05)
        assert time.monotonic() - killed < 2.0 + 3.0
    finally:
        if root.poll() is None:
            root.kill()
        if pids.exists():
            for pid in map(int, pids.read_text().split()):
                if alive(pid):
                    os.kill(pid, signal.SIGKILL)
