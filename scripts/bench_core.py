#!/usr/bin/env python3
"""Benchmark the pure cores, without transport: one controller tick (VMC forces, torque
limiter) and one MuJoCo physics step, in a tight loop on a reaching Panda.

These are the costs a faster transport or a compiled driver loop would leave; compare
with scripts/bench_realtime.py, which measures the same tick inside the Zenoh service.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.procs import machine  # noqa: E402
from handover.reach import make_script  # noqa: E402
from services.controller.core import Target, TickInput, TorqueLimiter, VmcController  # noqa: E402
from services.simbot.core import SimRobot  # noqa: E402
from shared.params import SimbotParams, load_profile  # noqa: E402


def main() -> int:
    ticks = 5000
    ctrl, limiter = VmcController(load_profile().controller), TorqueLimiter()
    sim = SimRobot(SimbotParams())
    script = make_script(0.40, 20.0, 0.30, 0.30, 4.0, 0.10)
    tick_us, step_us = [], []
    for k in range(ticks):
        if k % 10 == 0:  # a new target at 100 Hz, as from a headset
            grasp, twist = script.grasp(k * 0.001)
            target = Target(grasp, twist, script.palm(grasp)[:3, 3], np.eye(3))
        t0 = time.perf_counter()
        out = ctrl.step(TickInput(sim.q, sim.dq, sim.width, target, True, 0.1, True))
        if k == 0:
            limiter.reset(out.gravity)
        tau, _ = limiter.limit(out.tau_request)
        t1 = time.perf_counter()
        sim.step(tau)
        t2 = time.perf_counter()
        tick_us.append((t1 - t0) * 1e6)
        step_us.append((t2 - t1) * 1e6)
    print(f"machine: {machine()}")
    for name, v in (("controller tick (step + limiter)", tick_us),
                    ("simbot physics step (MuJoCo)", step_us)):
        p50, p99 = np.percentile(v[500:], [50, 99])
        print(f"{name:34s} p50 {p50:6.1f} us   p99 {p99:6.1f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
