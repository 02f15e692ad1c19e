#!/usr/bin/env python3
"""Benchmark the pure cores, without transport: one tick of the controller stack (the
per-tick policy, the compiled VMC tick, the torque limiter: what every host runs) and one
MuJoCo physics step, in a tight loop on a reaching Panda; the target renewed at 100 Hz as
from a headset, each new hand frame prepared once after the tick's torque went out, as
the hosted loop does (timed on its own), with the simulated hand's 26 joints for the hand
repulsors.

Compare with scripts/bench_realtime.py, which measures the same stack inside the loops.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from handover.procs import machine  # noqa: E402
from handover.reach import make_script  # noqa: E402
from services.controller.core import Target, VmcController  # noqa: E402
from services.controller.stack import ControlStack, RobotState, TargetInput  # noqa: E402
from services.simbot.core import SimRobot  # noqa: E402
from shared.catalog import lookup  # noqa: E402
from shared.geometry import matrix_to_pose  # noqa: E402
from shared.hand_model import open_hand_offsets  # noqa: E402
from shared.params import SimbotParams, load_profile  # noqa: E402

HAND = open_hand_offsets()  # the simulated open hand's joints on the script's palm
TILT = math.radians(lookup("cardboard_box").grasp_tilt)  # as the bridge sends the box's


def hand_rows(palm: np.ndarray) -> np.ndarray:
    """The hand's joints on `palm`, every one tracked, as a HandTarget carries them."""
    return np.column_stack([HAND @ palm[:3, :3].T + palm[:3, 3], np.ones(len(HAND))])


def main() -> int:
    ticks = 20000
    stack = ControlStack(load_profile().controller)  # compiles (or loads) and warms up
    sim = SimRobot(SimbotParams())
    script = make_script(0.40, 20.0, 0.30, 0.30, 4.0, 0.10)
    tick_us, step_us, prepare_us = [], [], []
    target = None
    for k in range(ticks):
        t = k * 0.001
        t0 = time.perf_counter()
        tau = stack.tick(RobotState(t, k, sim.q, sim.dq, sim.width, False), target).tau
        t1 = time.perf_counter()
        sim.step(tau)
        t2 = time.perf_counter()
        tick_us.append((t1 - t0) * 1e6)
        step_us.append((t2 - t1) * 1e6)
        if k % 10 == 0:  # a new hand frame at 100 Hz, prepared after the torque went out
            grasp, twist = script.grasp(t)
            palm = script.palm(grasp)
            target = TargetInput(t, matrix_to_pose(grasp), twist, matrix_to_pose(palm), True,
                                 hand_rows(palm), TILT)
            t3 = time.perf_counter()
            stack.prepare_target(target, sim.q)
            prepare_us.append((time.perf_counter() - t3) * 1e6)
    posture_us = _posture_cost(stack, sim, target)
    spheres_us = _hand_spheres_cost(stack, sim, target)
    print(f"machine: {machine()}")
    for name, v in (("controller stack tick", tick_us),
                    ("hand-frame preparation (100 Hz)", prepare_us),
                    ("simbot physics step (MuJoCo)", step_us),
                    ("  the posture push's extra", posture_us),
                    ("  the hand spheres' share", spheres_us)):
        p50, p99, worst = np.percentile(v[50:], [50, 99, 100])
        print(f"{name:32s} p50 {p50:6.1f} us   p99 {p99:6.1f} us   max {worst:7.1f} us"
              + ("   (target p99 <= 50 us)" if "controller" in name else ""))
    return 0


def _hand_spheres_cost(stack: ControlStack, sim: SimRobot, target,
                       n: int = 5000) -> list[float]:
    """What the hand's spheres (controller.hand_repulsors) add to a controller step (us):
    the step with them, less the same step by a controller without them (paired)."""
    with_spheres = stack.core
    params = with_spheres.params
    without = VmcController(dataclasses.replace(
        params, hand_repulsors=dataclasses.replace(params.hand_repulsors, enabled=False)))
    target = Target.from_wire(target.grasp_pose, target.twist, target.palm_pose,
                              target.hand_joints)
    a, b = with_spheres.prepare(target, sim.q), without.prepare(target, sim.q)
    args = (sim.q, sim.dq, sim.width)
    extra = []
    for _ in range(n):
        t0 = time.perf_counter()
        without.step(*args, b, True, 0.05, 0.0, True)
        t1 = time.perf_counter()
        with_spheres.step(*args, a, True, 0.05, 0.0, True)
        t2 = time.perf_counter()
        extra.append(((t2 - t1) - (t1 - t0)) * 1e6)
    return extra


def _posture_cost(stack: ControlStack, sim: SimRobot, target, n: int = 5000) -> list[float]:
    """What a stalled approach's posture push adds to a tick (us): the controller's step
    at the last state with the push, less without (paired, the same inputs)."""
    core = stack.core
    prepared = core.prepare(Target.from_wire(target.grasp_pose, target.twist,
                                             target.palm_pose), sim.q)
    args = (sim.q, sim.dq, sim.width, prepared, True, 0.0, 0.0, True)
    extra = []
    for _ in range(n):
        t0 = time.perf_counter()
        core.step(*args)
        t1 = time.perf_counter()
        core.step(*args, posture=True)
        t2 = time.perf_counter()
        extra.append(((t2 - t1) - (t1 - t0)) * 1e6)
    return extra


if __name__ == "__main__":
    sys.exit(main())
