#!/usr/bin/env python3
"""Benchmark where trials run: one tuning set's trials (the bench's VMC trials, every
cell, four training seeds each: 36) on the local worker pool and on a local Ray cluster
of as many CPUs, in turn, and print each pool's throughput (trials per second of wall
time) and their ratio, with the records compared (they must be the same).

The Ray cluster is started by the script on 127.0.0.1 with a token of its own and
stopped at the end. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.bench.cli import run_trial  # noqa: E402
from handover.pool import LocalPool, RayPool  # noqa: E402
from handover.procs import machine  # noqa: E402
from handover.tuning.space import load_space  # noqa: E402
from handover.tuning.study import StudyPlan, all_cells  # noqa: E402

COMPARED = ("success", "failure", "t_a", "e_d", "transitions")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_cluster(cpus: int, home: Path) -> tuple[subprocess.Popen, str]:
    token = home / "token"
    token.write_text(secrets.token_hex(32))
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(token)
    ray = shutil.which("ray", path=os.path.dirname(sys.executable)) or "ray"
    port = _free_port()
    head = subprocess.Popen([ray, "start", "--head", "--block", "--num-cpus", str(cpus),
                             "--port", str(port), "--node-ip-address", "127.0.0.1",
                             "--include-dashboard=false", "--disable-usage-stats"],
                            cwd=home, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    address = f"127.0.0.1:{port}"
    while subprocess.run([ray, "status", "--address", address],
                         capture_output=True).returncode != 0:
        if head.poll() is not None:
            raise SystemExit("the Ray head did not start")
        time.sleep(1)
    return head, address


def timed(pool, jobs) -> tuple[float, dict]:
    t0 = time.perf_counter()
    records = list(pool.run(run_trial, jobs))
    wall = time.perf_counter() - t0
    return wall, {(r["experiment"], r["object"], r["motion"], r["seed"]): r for r in records}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args(argv)
    plan = StudyPlan(load_space("authoritative"), (2000, 2001, 2002, 2003), all_cells(), 1)
    jobs = [(s, {}) for s in plan.specs()]
    print(f"machine: {machine()}; {len(jobs)} trials a round, {args.workers} CPUs each pool")
    home = Path(tempfile.mkdtemp(prefix="bench-pool-"))
    head, address = start_cluster(args.workers, home)
    try:
        pools = {"local": LocalPool(args.workers), "ray": RayPool(address)}
        walls: dict[str, list[float]] = {name: [] for name in pools}
        reference = None
        for round_ in range(args.rounds):
            for name, pool in pools.items():
                wall, records = timed(pool, jobs)
                walls[name].append(wall)
                reference = reference or records
                same = all(records[k][f] == reference[k][f] for k in reference
                           for f in COMPARED)
                print(f"round {round_ + 1}, {name:5s}: {wall:6.1f} s, "
                      f"{len(records) / wall:5.2f} trials/s; records "
                      f"{'the same' if same else 'DIFFER'}", flush=True)
        best = {name: min(w) for name, w in walls.items()}
        print(f"best: local {len(jobs) / best['local']:.2f} trials/s, Ray "
              f"{len(jobs) / best['ray']:.2f} trials/s: Ray at "
              f"{100 * best['local'] / best['ray']:.0f} % of the local pool's throughput")
    finally:
        os.killpg(head.pid, signal.SIGTERM)
        try:
            head.wait(timeout=5)
        except subprocess.TimeoutExpired:  # `ray start --block` lingering over its children
            os.killpg(head.pid, signal.SIGKILL)
        shutil.rmtree(home, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
