#!/usr/bin/env python3
"""Times the grasp generator (shared/grasp_candidates.py) on every catalog object, from
its shape, without the cache: the seconds each takes and how many candidates it keeps,
and the best grasp's figures. Prints a table; nothing is written.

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
    return 0


if __name__ == "__main__":
    sys.exit(main())
