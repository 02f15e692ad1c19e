"""Where trials run: worker processes on this machine, or tasks on a Ray cluster.

Both take the same jobs (picklable tuples for `handover.bench.cli.run_trial`) and yield
each record as its trial finishes; `handover bench` and `handover tune` use either. A run
can stop early (`stop` says so after each record): the trials not yet started are
cancelled, those running are waited for.

On Ray every node must run the same code: the driver hashes the project's sources and
refuses a cluster whose nodes hash them otherwise (`CodeMismatch`), since mixing trials
of two commits in one report would be a silent error.
"""

from __future__ import annotations

import hashlib
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SOURCES = ("handover", "services", "shared", "configs")


class CodeMismatch(RuntimeError):
    """A Ray node runs other code than the driver."""


def code_fingerprint(root: Path = ROOT) -> str:
    """A hash of the project's Python sources and configs (what a trial depends on)."""
    h = hashlib.sha256()
    for top in SOURCES:
        for path in sorted((root / top).rglob("*")):
            if path.suffix in (".py", ".toml", ".json", ".urdf") and path.is_file():
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _node_fingerprint() -> tuple[str, str]:
    import socket

    return socket.gethostname(), code_fingerprint()


class LocalPool:
    """`workers` processes forked from this one (1: the trials run in this process)."""

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)

    def describe(self) -> str:
        return f"{self.workers} local worker process(es)"

    def run(self, fn: Callable[[Any], dict], jobs: Iterable,
            stop: Callable[[], bool] | None = None) -> Iterator[dict]:
        jobs = list(jobs)
        if self.workers == 1:
            for job in jobs:
                yield fn(job)
                if stop and stop():
                    return
            return
        ctx = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(self.workers, mp_context=ctx) as pool:
            yield from _drain([pool.submit(fn, job) for job in jobs], stop,
                              lambda f: f.cancel())


def _drain(futures: list, stop, cancel) -> Iterator[dict]:
    pending = set(futures)
    stopping = False
    while pending:
        done, pending = wait(pending, return_when=FIRST_COMPLETED)
        for future in done:
            if future.cancelled():
                continue
            yield future.result()
            if not stopping and stop and stop():
                stopping = True
                for f in pending:
                    cancel(f)


class RayPool:
    """Tasks on the Ray cluster at `address` (host:port of its head), one CPU each.

    The cluster's token (Ray's token authentication) comes from the environment, as for
    any Ray client: RAY_AUTH_TOKEN or RAY_AUTH_TOKEN_PATH, or Ray's default token file."""

    def __init__(self, address: str, env: dict[str, str] | None = None) -> None:
        import ray

        self._ray = ray
        self.address = address
        _reachable(address)
        if not ray.is_initialized():
            # The environment a cell is configured by (e.g. HANDOVER_GRASPS) reaches the
            # workers on other machines only this way.
            ray.init(address=address, log_to_driver=False, logging_level="warning",
                     runtime_env={"env_vars": env} if env else None)
        self._check_code()

    def describe(self) -> str:
        cpus = int(self._ray.cluster_resources().get("CPU", 0))
        return f"Ray cluster {self.address} ({cpus} CPUs)"

    def _check_code(self) -> None:
        """Every alive node hashes the sources as the driver does, or CodeMismatch."""
        ray = self._ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        probe = ray.remote(num_cpus=0)(_node_fingerprint)
        nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
        answers = ray.get([probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(
            node, soft=False)).remote() for node in nodes])
        mine = code_fingerprint()
        wrong = [host for host, fingerprint in answers if fingerprint != mine]
        if wrong:
            raise CodeMismatch(f"Ray node(s) {', '.join(wrong)} run other code than this "
                               f"checkout ({mine}): install the same commit on every node")

    def run(self, fn: Callable[[Any], dict], jobs: Iterable,
            stop: Callable[[], bool] | None = None) -> Iterator[dict]:
        ray = self._ray
        task = ray.remote(num_cpus=1, max_retries=1)(fn)
        refs = [task.remote(job) for job in jobs]
        pending, stopping = list(refs), False
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    record = ray.get(ref)
                except ray.exceptions.TaskCancelledError:
                    continue
                yield record
                if not stopping and stop and stop():
                    stopping = True
                    for r in pending:
                        ray.cancel(r)


def _reachable(address: str, timeout_s: float = 5.0) -> None:
    """ConnectionError unless something listens at host:port (Ray's own client would
    retry an unreachable head for minutes)."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ConnectionError(f"--ray {address}: expected HOST:PORT of the cluster's head")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(f"no Ray head at {address}: {exc}") from None


def make_pool(workers: int, ray_address: str | None = None,
              env: dict[str, str] | None = None) -> LocalPool | RayPool:
    """The pool a command line asks for: Ray's at `ray_address`, else local processes.
    `env`: variables every worker runs with (local workers inherit this process's)."""
    if env:
        os.environ.update(env)
    return RayPool(ray_address, env) if ray_address else LocalPool(workers)
