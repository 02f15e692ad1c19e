#!/usr/bin/env python3
"""Benchmark one in-process handover (handover.episode.run_episode), per 1 ms tick.

Runs a few Experiment I trials with each controller and reports the CPU time per
simulated tick (process time, so that other processes on the machine count less), the
best of three repetitions. The bench (`handover bench`) is these trials on every core.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.episode import run_episode  # noqa: E402
from handover.procs import machine  # noqa: E402

TRIALS = (("banana", "rotation", 2), ("plastic_cup", "translation", 0),
          ("cardboard_box", "rotation", 1))


def per_tick_us(controller: str, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        cpu = ticks = 0.0
        for obj, motion, seed in TRIALS:
            t0 = time.process_time()
            r = run_episode(obj, motion, seed, controller=controller)
            cpu += time.process_time() - t0
            ticks += r.duration_s / 0.001
        best = min(best, 1e6 * cpu / ticks)
    return best


def main() -> int:
    print(f"machine: {machine()}")
    for controller in ("vmc", "replan"):
        print(f"{controller:6s} episode tick (everything in process): "
              f"{per_tick_us(controller):6.1f} us CPU per 1 ms tick")
    return 0


if __name__ == "__main__":
    sys.exit(main())
