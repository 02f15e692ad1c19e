"""`handover tune-reach`: sweep controller parameters on the scripted reach, in one process.

The controller and simbot cores run together without Zenoh (the same code the services
run, minus transport), so one 7 s reach takes about a second and a grid runs on every
core. Each `--vary key=v1,v2,...` adds an axis to the grid; results print sorted by
convergence time, best first. Use `handover reach --set ...` to confirm a choice over
Zenoh.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from handover.reach import CONVERGED_M, ReachScript, make_script
from services.controller.stack import ControlStack, RobotState, TargetInput
from services.simbot.core import SimRobot
from shared.geometry import matrix_to_pose
from shared.params import SimbotParams, load_profile, parse_override
from shared.robot import PANDA_LIMITS

TARGET_EVERY = 10  # ticks between scripted targets (100 Hz, as a headset)


def simulate_reach(profile_name: str, overrides: dict, script: ReachScript,
                   duration_s: float) -> dict:
    """Run the reach with the controller stack in-process (the stack the services run),
    the target renewed at 100 Hz as `handover reach` publishes it; the same figures."""
    params = load_profile(profile_name, overrides).controller
    stack, sim = ControlStack(params), SimRobot(SimbotParams())
    tau_max = np.array(PANDA_LIMITS.tau_max)
    q_min, q_max, _, _ = PANDA_LIMITS.arrays()
    worst, ratio, violations, prev = [], 0.0, 0, None
    rate = 0.0
    for k in range(int(duration_s * 1000)):
        t = k * PANDA_LIMITS.tick_s
        if k % TARGET_EVERY == 0:
            grasp, twist = script.grasp(t)
            target = TargetInput(t, matrix_to_pose(grasp), twist,
                                 matrix_to_pose(script.palm(grasp)), True)
        tick = stack.tick(RobotState(t, k, sim.q, sim.dq, sim.width, False), target)
        tau, out = tick.tau, tick.out
        if prev is not None:
            rate = max(rate, float(np.abs(tau - prev).max()) / PANDA_LIMITS.tick_s)
        prev = tau
        ratio = max(ratio, float(np.max(np.abs(tau) / tau_max)))
        worst.append(float(np.linalg.norm(out.target_points - out.gripper_points,
                                          axis=1).max()))
        sim.step(tau)
        violations += int(np.sum((sim.q < q_min) | (sim.q > q_max)))
    worst = np.array(worst)
    t = np.arange(len(worst)) * PANDA_LIMITS.tick_s
    static = t <= script.static_s
    hit = np.flatnonzero(static & (worst < CONVERGED_M))
    moving = (t > script.static_s) & (t <= script.static_s + script.move_s)
    return {
        "overrides": overrides,
        "convergence_s": float(t[hit[0]]) if hit.size else None,
        "tracking_max_m": float(worst[moving].max()) if moving.any() else None,
        "final_m": float(worst[-1]),
        "max_torque_ratio": ratio,
        "max_torque_rate_nm_s": rate,
        "joint_limit_violations": violations,
    }


def _run(job: tuple) -> dict:
    return simulate_reach(*job)


def parse_axes(specs: list[str]) -> list[tuple[str, list]]:
    axes = []
    for spec in specs:
        key, raw = spec.split("=", 1) if "=" in spec else (spec, "")
        values = [parse_override(f"{key}={v}")[1] for v in raw.split(",") if v]
        if not values:
            raise SystemExit(f"--vary {spec!r}: expected key=v1,v2,...")
        axes.append((key, values))
    return axes


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover tune-reach", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", default="authoritative")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=V1,V2",
                   help="a grid axis, e.g. controller.spring_main.k=20,40")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--duration", type=float, default=7.0, help="simulated seconds per run")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    fixed = dict(parse_override(s) for s in args.set)
    axes = parse_axes(args.vary)
    load_profile(args.profile, fixed)  # fail early on a bad profile or key
    script = make_script(0.40, 20.0, 0.30, 0.30, 4.0, load_profile(args.profile).controller.alpha)
    grid = [dict(fixed, **dict(zip([k for k, _ in axes], combo)))
            for combo in itertools.product(*[v for _, v in axes])] or [fixed]
    jobs = [(args.profile, g, script, args.duration) for g in grid]
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        results = list(pool.map(_run, jobs))
    results.sort(key=lambda r: (r["convergence_s"] is None, r["convergence_s"] or 0.0))
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"{'convergence':>11} {'tracking':>9} {'final':>8} {'|tau|/max':>9} "
          f"{'rate':>6} {'limits':>6}  overrides")
    for r in results:
        conv = "-" if r["convergence_s"] is None else f"{r['convergence_s']:.3f} s"
        track = "-" if r["tracking_max_m"] is None else f"{100 * r['tracking_max_m']:.2f} cm"
        print(f"{conv:>11} {track:>9} {100 * r['final_m']:6.2f}cm {r['max_torque_ratio']:9.3f} "
              f"{r['max_torque_rate_nm_s']:6.0f} {r['joint_limit_violations']:6d}  "
              f"{' '.join(f'{k}={v}' for k, v in r['overrides'].items())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
