#!/usr/bin/env python3
"""Benchmark one in-process handover (handover.episode.run_episode), per 1 ms tick.

Runs a few Experiment I trials with each controller and reports the CPU time per
simulated tick (process time, so that other processes on the machine count less), the
best of three repetitions, and, from the best repetition, where a tick's wall time goes
(handover.episode.PartClock): the physics step (simbot's arm: MuJoCo, its limits and
reflexes), the controller stack, the gripper module, the bridge, the person and the
headset, the safety meter, the judge, the trial's set-up and record. The ratio of the
tick to the physics step, both measured in the same run, holds on any machine. The
bench (`handover bench`) is these trials on every core.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.episode import PartClock, run_episode  # noqa: E402
from handover.procs import machine  # noqa: E402

TRIALS = (("banana", "rotation", 2), ("plastic_cup", "translation", 0),
          ("cardboard_box", "rotation", 1))


def measure(controller: str, repeats: int = 3) -> tuple[float, PartClock, float]:
    """(CPU us per tick, the best repetition's parts, its ticks)."""
    best = (float("inf"), PartClock(), 0.0)
    for _ in range(repeats):
        clock, cpu, ticks = PartClock(), 0.0, 0.0
        for obj, motion, seed in TRIALS:
            t0 = time.process_time()
            r = run_episode(obj, motion, seed, controller=controller, clock=clock)
            cpu += time.process_time() - t0
            ticks += round(r.duration_s / 0.001)
        if 1e6 * cpu / ticks < best[0]:
            best = (1e6 * cpu / ticks, clock, ticks)
    return best


def report(controller: str) -> None:
    cpu_us, clock, ticks = measure(controller)
    total = sum(clock.seconds.values())
    physics = clock.seconds["physics"]
    print(f"{controller:6s} episode tick (everything in process): {cpu_us:6.1f} us CPU per "
          f"1 ms tick; {1e6 * total / ticks:6.1f} us wall, {total / physics:4.2f}x its "
          f"physics step ({1e6 * physics / ticks:5.1f} us)")
    for part, seconds in sorted(clock.seconds.items(), key=lambda kv: -kv[1]):
        print(f"    {part:20s} {1e6 * seconds / ticks:6.1f} us  {100 * seconds / total:5.1f} %")


def main() -> int:
    print(f"machine: {machine()}")
    for controller in ("vmc", "replan"):
        report(controller)
    return 0


if __name__ == "__main__":
    sys.exit(main())
