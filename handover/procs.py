"""Starting and stopping service processes (for composition roots: CLI, demo, tests).

Each service runs as its own `python -m services.<name>.service` process in its own
process group, so that stopping it also stops anything it started.
"""

from __future__ import annotations

import os
import platform
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
# How long the recorder may take to write what it still holds and close its file.
RECORDER_GRACE_S = 60.0


def machine() -> str:
    """The machine, for benchmark reports: CPU model, cores, Python."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}"


def free_port() -> int:
    """A TCP port on loopback that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_udp_port() -> int:
    """A UDP port on loopback that nothing is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServiceProcess:
    """A running service; `stop()` sends SIGINT, then SIGKILL after a grace period."""

    def __init__(self, name: str, module: str, args: list[str], log_path: Path | None = None,
                 env: dict[str, str] | None = None, grace_s: float = 5.0) -> None:
        self.name = name
        self.grace_s = grace_s
        self.log_path = log_path
        out = open(log_path, "w") if log_path else subprocess.DEVNULL  # noqa: SIM115
        self._out = out
        full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", module, *args], cwd=REPO_ROOT, stdout=out,
            stderr=subprocess.STDOUT, start_new_session=True, env=full_env,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, grace_s: float | None = None) -> int | None:
        grace_s = self.grace_s if grace_s is None else grace_s
        if self.alive():
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if self._out is not subprocess.DEVNULL:
            self._out.close()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL: the process dies without any clean-up, as in a crash."""
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def tail(self, n: int = 20) -> str:
        if not self.log_path or not self.log_path.exists():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])


class ServiceGroup:
    """Several services started together and stopped together, in start order: the
    robot side is started first and so stopped first (on its brakes), before the
    services that command it go away."""

    def __init__(self) -> None:
        self.services: list[ServiceProcess] = []

    def start(self, name: str, module: str, args: list[str], log_dir: Path | None = None,
              env: dict[str, str] | None = None, grace_s: float = 5.0) -> ServiceProcess:
        """Start a service; `grace_s` is how long it may take to stop before SIGKILL."""
        log_path = log_dir / f"{name}.log" if log_dir else None
        svc = ServiceProcess(name, module, args, log_path, env, grace_s)
        self.services.append(svc)
        return svc

    def check_alive(self) -> None:
        for svc in self.services:
            if not svc.alive():
                raise RuntimeError(f"service {svc.name} exited with code "
                                   f"{svc.proc.returncode}:\n{svc.tail()}")

    def stop(self) -> None:
        for svc in self.services:
            svc.stop()

    def __enter__(self) -> ServiceGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def wait_for_listener(group: ServiceGroup, endpoint: str, timeout_s: float = 60.0) -> None:
    """Wait until something listens on `endpoint` ("tcp/host:port"), as a client session
    would wait for its router forever; fail at once, with the log's tail, if a service of
    `group` dies meanwhile (a router that crashed at start-up)."""
    host, _, port = endpoint.split("/", 1)[1].rpartition(":")

    def listening() -> bool:
        group.check_alive()
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            return s.connect_ex((host, int(port))) == 0

    if not wait_until(listening, timeout_s, poll_s=0.05):
        raise RuntimeError(f"nothing listens on {endpoint} after {timeout_s:.0f} s")


def wait_until(predicate, timeout_s: float, poll_s: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()
