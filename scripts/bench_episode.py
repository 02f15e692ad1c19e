#!/usr/bin/env python3
"""Benchmark one in-process handover (handover.episode.run_episode), per 1 ms tick.

Runs a few Experiment I trials with each controller and reports the CPU time per
simulated tick (process time, so that other processes on the machine count less), the
best of three repetitions, and, from the best repetition, where a tick's wall time goes
(handover.episode.PartClock): the bridge, the controller node, the gripper module node,
simbot's step (the person and the headset, its arm's physics: MuJoCo, limits, finger
force, reflexes), the safety meter, simbot's judge and its next state, the trial's
set-up and record. The ratio of the tick to MuJoCo's own step (`mujoco.mj_step`, timed
inside the same trials, so with the same contacts), both measured in the same run, holds
on any machine. The bench (`handover bench`) is these trials on every core.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import mujoco  # noqa: E402

from handover.episode import PartClock, run_episode  # noqa: E402
from handover.procs import machine  # noqa: E402

TRIALS = (("banana", "rotation", 2), ("plastic_cup", "translation", 0),
          ("cardboard_box", "rotation", 1))


class StepTimer:
    """mujoco.mj_step, timed: while in use, every step of the process adds its wall time
    to `seconds` (the timer's own cost, two perf_counter calls, counts in it)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._step = mujoco.mj_step

    def _timed(self, model, data) -> None:
        t0 = time.perf_counter()
        self._step(model, data)
        self.seconds += time.perf_counter() - t0

    def __enter__(self) -> StepTimer:
        mujoco.mj_step = self._timed
        return self

    def __exit__(self, *exc) -> None:
        mujoco.mj_step = self._step


def measure(controller: str, repeats: int = 3) -> tuple[float, PartClock, float, float]:
    """(CPU us per tick, the best repetition's parts, its ticks, its mj_step seconds)."""
    best = (float("inf"), PartClock(), 0.0, 0.0)
    for _ in range(repeats):
        clock, cpu, ticks = PartClock(), 0.0, 0.0
        with StepTimer() as steps:
            for obj, motion, seed in TRIALS:
                t0 = time.process_time()
                r = run_episode(obj, motion, seed, controller=controller, clock=clock)
                cpu += time.process_time() - t0
                ticks += round(r.duration_s / 0.001)
        if 1e6 * cpu / ticks < best[0]:
            best = (1e6 * cpu / ticks, clock, ticks, steps.seconds)
    return best


def report(controller: str) -> None:
    cpu_us, clock, ticks, mj_step = measure(controller)
    total = sum(clock.seconds.values())
    print(f"{controller:6s} episode tick (everything in process): {cpu_us:6.1f} us CPU per "
          f"1 ms tick; {1e6 * total / ticks:6.1f} us wall, {total / mj_step:4.2f}x "
          f"MuJoCo's step ({1e6 * mj_step / ticks:5.1f} us)")
    for part, seconds in sorted(clock.seconds.items(), key=lambda kv: -kv[1]):
        print(f"    {part:20s} {1e6 * seconds / ticks:6.1f} us  {100 * seconds / total:5.1f} %")


def main() -> int:
    print(f"machine: {machine()}")
    for controller in ("vmc", "replan"):
        report(controller)
    return 0


if __name__ == "__main__":
    sys.exit(main())
