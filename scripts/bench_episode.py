#!/usr/bin/env python3
"""Benchmark one in-process handover (handover.episode.run_episode), per 1 ms tick.

Runs a few Experiment I trials with each controller and reports the CPU time per
simulated tick (process time, so that other processes on the machine count less), the
best of three repetitions, and, from the best repetition, where a tick's wall time goes
(handover.episode.PartClock): the bridge, the controller node, the gripper module node,
simbot's step (the person and the headset, its arm's physics: MuJoCo, limits, finger
force, reflexes), the safety meter, simbot's judge and its next state, the trial's
set-up and record; inside simbot's step, the person and the headset and the arm's physics
apart. The ratio of the tick to MuJoCo's own step (`mujoco.mj_step`, timed inside the
same trials, so with the same contacts), both measured in the same run, holds on any
machine. The bench (`handover bench`) is these trials on every core.
"""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import mujoco  # noqa: E402

from handover.episode import PartClock, run_episode  # noqa: E402
from handover.procs import machine  # noqa: E402
from services.simbot.core import SimRobot  # noqa: E402
from services.simbot.person import SimulatedPerson  # noqa: E402

TRIALS = (("banana", "rotation", 2), ("plastic_cup", "translation", 0),
          ("cardboard_box", "rotation", 1))


class Timed:
    """A function timed in place: while in use, every call of `owner.name` (a module's
    function or a class's method) adds its wall time to `seconds` (the timer's own cost,
    two perf_counter calls, counts in it)."""

    def __init__(self, owner, name: str) -> None:
        self.owner, self.name = owner, name
        self.seconds = 0.0
        self._original = getattr(owner, name)

    def __enter__(self) -> Timed:
        original = self._original

        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            out = original(*args, **kwargs)
            self.seconds += time.perf_counter() - t0
            return out

        setattr(self.owner, self.name, timed)
        return self

    def __exit__(self, *exc) -> None:
        setattr(self.owner, self.name, self._original)


# Inside simbot's step, timed apart: (label, owner, function).
INSIDE_SIMBOT = (("person and headset", SimulatedPerson, "before_step"),
                 ("SimRobot.step", SimRobot, "step"))  # the arm: MuJoCo, limits, reflexes


def measure(controller: str, repeats: int = 3) -> tuple[float, PartClock, float, dict]:
    """(CPU us per tick, the best repetition's parts, its ticks, the seconds of MuJoCo's
    step and of the pieces inside simbot's step)."""
    best = (float("inf"), PartClock(), 0.0, {})
    for _ in range(repeats):
        clock, cpu, ticks = PartClock(), 0.0, 0.0
        timers = {"mj_step": Timed(mujoco, "mj_step"),
                  **{label: Timed(owner, name) for label, owner, name in INSIDE_SIMBOT}}
        with contextlib.ExitStack() as stack:
            for timer in timers.values():
                stack.enter_context(timer)
            for obj, motion, seed in TRIALS:
                t0 = time.process_time()
                r = run_episode(obj, motion, seed, controller=controller, clock=clock)
                cpu += time.process_time() - t0
                ticks += round(r.duration_s / 0.001)
        if 1e6 * cpu / ticks < best[0]:
            best = (1e6 * cpu / ticks, clock, ticks,
                    {label: timer.seconds for label, timer in timers.items()})
    return best


def report(controller: str) -> None:
    cpu_us, clock, ticks, inside = measure(controller)
    total, mj_step = sum(clock.seconds.values()), inside.pop("mj_step")
    print(f"{controller:6s} episode tick (everything in process): {cpu_us:6.1f} us CPU per "
          f"1 ms tick; {1e6 * total / ticks:6.1f} us wall, {total / mj_step:4.2f}x "
          f"MuJoCo's step ({1e6 * mj_step / ticks:5.1f} us)")
    for part, seconds in sorted(clock.seconds.items(), key=lambda kv: -kv[1]):
        print(f"    {part:35s} {1e6 * seconds / ticks:6.1f} us  {100 * seconds / total:5.1f} %")
        if part.startswith("simbot: person"):
            for label, inner in inside.items():
                print(f"      of which {label:20s} {1e6 * inner / ticks:6.1f} us  "
                      f"{100 * inner / total:5.1f} %")


def main() -> int:
    print(f"machine: {machine()}")
    for controller in ("vmc", "replan"):
        report(controller)
    return 0


if __name__ == "__main__":
    sys.exit(main())
