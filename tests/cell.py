"""Helpers for end-to-end tests: a simbot + controller cell on loopback, as real processes,
and the child processes of a process (the services it started)."""

from __future__ import annotations

import os
import signal
import subprocess
import uuid
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from handover.procs import ServiceGroup, free_port
from shared.bus import BusConfig, open_session

# The longest a test waits on a command it runs (a bench, a study, a Ray head) before it
# calls it hung. `scripts/test --full` runs the unit tests as SCHED_IDLE beside the
# soak, on the half core its cell leaves: a 36-trial quick bench then takes 5-10
# minutes instead of one (CI, 2026-12-25: killed at 300 s with nothing wrong).
HANG_GUARD_S = 1500


@contextmanager
def cell(timing: str, log_dir: Path, controller_args: tuple[str, ...] = (),
         simbot_args: tuple[str, ...] = (), subscribe: Callable | None = None):
    """Yields (session, topics, group) with simbot as the cell's router and the controller
    connected to it as a client, as the test's own session is. `subscribe(session, topics)`
    declares the test's subscribers before the controller starts: what the controller says
    once (an event at its first RobotInfo) is then never said before the test listens."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    bus = BusConfig(mode="client", connect=(endpoint,),
                    prefix=f"handover/test/{uuid.uuid4().hex[:10]}")
    common = ["--prefix", bus.prefix, "--timing", timing, "--log-level", "INFO"]
    with ServiceGroup() as group:
        group.start("simbot", "services.simbot.service",
                    common + ["--mode", "router", "--listen", endpoint, *simbot_args], log_dir)
        with open_session(bus) as session:  # waits for simbot, the router
            subs = subscribe(session, bus.topics) if subscribe else []
            group.start("controller", "services.controller.service",
                        common + ["--mode", "client", "--connect", endpoint,
                                  *controller_args], log_dir)
            yield session, bus.topics, group
            for sub in subs:
                sub.undeclare()


def children(pid: int) -> list[int]:
    """The pids of `pid`'s children (the services a `handover run` started)."""
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def interrupt_group(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Ctrl-C to `proc`'s process group (started with start_new_session), and SIGKILL to
    it if it has not stopped within `timeout_s`."""
    os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
