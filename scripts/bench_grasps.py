#!/usr/bin/env python3
"""Times the grasp generator (shared/grasp_candidates.py) on every catalog object, from
its shape, without the cache: the seconds each takes and how many candidates it keeps,
and the best grasp's figures. Then the bridge's choice among an object's kept candidates
for a new pose of it (services.headset_bridge.core.GraspChooser), per hand frame with the
object turning. Prints tables; nothing is written.

    .venv/bin/python scripts/bench_grasps.py [--repeat N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from shared.catalog import CATALOG_PATH, load_catalog  # noqa: E402
from shared.generated_grasps import candidates  # noqa: E402
from shared.geometry import axis_angle_to_matrix, make_pose  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=1, help="runs per object (default 1)")
    args = p.parse_args()
    times = []
    print("| object | shape | faces | candidates | s (best of runs) | width (cm) | depth (cm) "
          "| clearance (cm) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for obj in load_catalog(CATALOG_PATH, "catalog").values():
        runs = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            found = candidates(obj)
            runs.append(time.perf_counter() - t0)
        times.append(min(runs))
        best = found[0]
        faces = len(obj.geometry().surface().faces)
        print(f"| {obj.name} | {obj.mesh or obj.shape} | {faces} | {len(found)} | "
              f"{min(runs):.2f} | {100 * best.width:.1f} | {100 * best.depth:.1f} | "
              f"{100 * best.clearance:.1f} |")
    t = np.array(times)
    print(f"\n{len(t)} objects: p50 {np.percentile(t, 50):.2f} s, p99 "
          f"{np.percentile(t, 99):.2f} s, max {t.max():.2f} s per object")
    choosing()
    return 0


def choosing(frames: int = 2000) -> None:
    """The chooser's time per hand frame, the palm turning a full turn about the vertical
    over `frames` frames, for every object with a generated grasp."""
    from handover.bench.plan import PALM_START
    from services.headset_bridge.core import BridgeParams, grasp_chooser
    from shared.catalog import with_grasp

    times, changes = [], 0
    for obj in load_catalog(CATALOG_PATH, "catalog").values():
        chooser = grasp_chooser(with_grasp(obj, "generated"), BridgeParams())
        for k in range(frames):
            turn = axis_angle_to_matrix([0.0, 0.0, 1.0], 2 * np.pi * k / frames)
            palm = make_pose(PALM_START[:3, 3], turn @ PALM_START[:3, :3])
            t0 = time.perf_counter()
            chooser.choose(0.01 * k, palm)
            times.append(time.perf_counter() - t0)
        changes += chooser.changes
    us = 1e6 * np.array(times)
    print(f"\nchoosing a grasp for a new pose: {len(us)} frames, p50 "
          f"{np.percentile(us, 50):.0f} us, p99 {np.percentile(us, 99):.0f} us, max "
          f"{us.max():.0f} us; {changes} changes of choice over a full turn of each object")


if __name__ == "__main__":
    sys.exit(main())
