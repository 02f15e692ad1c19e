"""Starting and stopping service processes (for composition roots: CLI, demo, tests).

Each service runs as its own `python -m services.<name>.service` process in its own
process group, so that stopping it also stops anything it started.

Services die with the process that started them, however it ends (SIGKILL included):
- the kernel sends each service SIGTERM when its parent dies (Linux PR_SET_PDEATHSIG):
  the clean stop every service has (shared.bus.stop_on_signals), the robot side braking;
- a guardian process (handover/guardian.py, one per starting process) then sends SIGTERM
  to each service's whole process group (children a service started included) and
  SIGKILL to whatever is left after the service's grace, so a service that ignores or
  hangs on SIGTERM does not survive either.
The kernel's signal fires when the *thread* that started the service ends, not only the
process: start services (ServiceGroup, ServiceProcess) from a thread that lives as long
as they should, such as the main thread, never from a short-lived worker thread. A child
of a service that leaves its process group (its own session) is the service's to stop.
"""

from __future__ import annotations

import ctypes
import functools
import os
import platform
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
# How long the recorder may take to write what it still holds and close its file.
RECORDER_GRACE_S = 60.0
# The signal a service gets when the process that started it dies.
PARENT_DEATH_SIGNAL = signal.SIGTERM
_PR_SET_PDEATHSIG = 1


def _load_prctl():
    """libc's prctl, looked up once in the parent: the child, between fork and exec, only
    calls it."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong,
                      ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    return prctl


_PRCTL = _load_prctl()


def _die_with_parent(parent_pid: int) -> None:
    """In the child before exec: SIGTERM when the parent dies; and if it died already,
    before this took effect, end now. (The setting survives exec; children of the service
    do not inherit it.)"""
    _PRCTL(_PR_SET_PDEATHSIG, PARENT_DEATH_SIGNAL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(128 + PARENT_DEATH_SIGNAL)


class _Guardian:
    """The guardian process of this process's services (see handover/guardian.py): told
    of each service's process group, it stops them all when this process dies."""

    SCRIPT = Path(__file__).with_name("guardian.py")

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._groups: dict[int, float] = {}
        self._proc: subprocess.Popen | None = None
        self._pipe: int | None = None

    def watch(self, pgid: int, grace_s: float) -> None:
        with self._lock:
            self._groups[pgid] = grace_s
            self._send(f"watch {pgid} {grace_s:.3f}\n")

    def forget(self, pgid: int) -> None:
        with self._lock:
            if self._groups.pop(pgid, None) is not None:
                self._send(f"forget {pgid}\n")

    def forked(self) -> None:
        """In a child forked without exec: its parent's guardian is not its own (and its
        copy of the pipe would keep that guardian from seeing the parent die)."""
        self._lock = threading.Lock()
        self._groups, self._proc = {}, None
        if self._pipe is not None:
            os.close(self._pipe)
            self._pipe = None

    def _send(self, line: str) -> None:
        if self._pipe is not None:
            try:
                os.write(self._pipe, line.encode())
                return
            except OSError:  # the guardian is gone: a new one, told of every group
                os.close(self._pipe)
        self._start()

    def _start(self) -> None:
        read, write = os.pipe()  # neither end is inherited by the services
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-I", "-S", str(self.SCRIPT)], stdin=read,
                stdout=subprocess.DEVNULL, start_new_session=True)
        finally:
            os.close(read)
        self._proc.wait()  # its first half, which leaves the guardian to run on its own
        self._pipe = write
        for pgid, grace_s in self._groups.items():
            os.write(write, f"watch {pgid} {grace_s:.3f}\n".encode())


_guardian = _Guardian()
os.register_at_fork(after_in_child=_guardian.forked)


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


def private_cell_bus(out: Path, prefix: str) -> tuple[Path, Path, int]:
    """Bus files in `out` for a cell of its own: the robot side's router on a free loopback
    TCP port and a client of it, both under the key `prefix` (unique per run), so that the
    cell does not meet another on this machine. (robot.toml, loopback.toml, the port.)"""
    port = free_port()
    robot, local = out / "robot.toml", out / "loopback.toml"
    robot.write_text(f'[bus]\nmode = "router"\nlisten = ["tcp/127.0.0.1:{port}"]\n'
                     f'prefix = "{prefix}"\n')
    local.write_text(f'[bus]\nmode = "client"\nconnect = ["tcp/127.0.0.1:{port}"]\n'
                     f'prefix = "{prefix}"\n')
    return robot, local, port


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
            preexec_fn=functools.partial(_die_with_parent, os.getpid()) if _PRCTL else None,
        )
        _guardian.watch(self.proc.pid, grace_s)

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
        _guardian.forget(self.proc.pid)
        if self._out is not subprocess.DEVNULL:
            self._out.close()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL: the process dies without any clean-up, as in a crash."""
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        _guardian.forget(self.proc.pid)

    def tail(self, n: int = 20) -> str:
        if not self.log_path or not self.log_path.exists():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])


class ServiceGroup:
    """Several services started together and stopped together, in start order: the
    robot side is started first and so stopped first (on its brakes), before the
    services that command it go away. Use it from a long-lived thread (the main thread):
    its services get SIGTERM when the thread that started them ends (module docstring)."""

    def __init__(self) -> None:
        self.services: list[ServiceProcess] = []

    def start(self, name: str, module: str, args: list[str], log_dir: Path | None = None,
              env: dict[str, str] | None = None, grace_s: float = 5.0) -> ServiceProcess:
        """Start a service; `grace_s` is how long it may take to stop before SIGKILL."""
        log_path = log_dir / f"{name}.log" if log_dir else None
        svc = ServiceProcess(name, module, args, log_path, env, grace_s)
        self.services.append(svc)
        return svc

    def start_all(self, launches, log_dir: Path | None = None) -> None:
        """Start a cell's processes in order (handover.cell.plan's Launch: name, module,
        argv, grace_s)."""
        for n in launches:
            self.start(n.name, n.module, list(n.argv), log_dir, grace_s=n.grace_s)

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
