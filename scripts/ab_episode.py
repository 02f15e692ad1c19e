#!/usr/bin/env python3
"""Compare the in-process episode's speed with another commit's, rounds interleaved.

    scripts/ab_episode.py --base REV [--rounds 6] [--controller vmc]

A virtual machine's speed can move by a factor of two within minutes, so two figures
taken at different times do not compare. This checks REV out into a temporary worktree,
compiles its kernels there, then alternates: in each round one process of each side runs
the same trials (scripts/bench_episode.py's) and reports its CPU time per simulated 1 ms
tick, best of two repetitions, the side that goes first changing every round. It prints
every round, each side's median and the ratio of the medians (this tree over REV). The
trials' verdicts are compared too: a speed-up that changes a handover is no speed-up
(the whole bench's trials: scripts/compare_trials.py).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TRIALS = (("banana", "rotation", 2), ("plastic_cup", "translation", 0),
          ("cardboard_box", "rotation", 1))

# Run by each side's interpreter, with that side's tree first on the path.
MEASURE = """
import json, sys, time
from handover.episode import run_episode
trials, controller = json.loads(sys.argv[1]), sys.argv[2]
for t in trials:
    run_episode(*t, controller=controller)  # warm: the kernels loaded, the caches filled
best, verdicts = float("inf"), []
for _ in range(2):
    cpu, ticks, verdicts = 0.0, 0, []
    for t in trials:
        t0 = time.process_time()
        r = run_episode(*t, controller=controller)
        cpu += time.process_time() - t0
        ticks += round(r.duration_s / 0.001)
        verdicts.append([r.success, r.failure, r.t_a_s])
    best = min(best, 1e6 * cpu / ticks)
print(json.dumps({"us_per_tick": best, "verdicts": verdicts}))
"""


def run_side(tree: Path, controller: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", MEASURE, json.dumps(TRIALS), controller],
                         cwd=tree, env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def add_worktree(rev: str, where: Path) -> None:
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(where),
                    rev], check=True)
    # Each checkout has its own numba cache: compile REV's kernels before timing them.
    subprocess.run([sys.executable, "-m", "handover.kernels"], cwd=where, check=True,
                   env={**os.environ, "PYTHONPATH": str(where)})


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--base", required=True, help="the commit to compare with (e.g. HEAD~3)")
    p.add_argument("--rounds", type=int, default=6)
    p.add_argument("--controller", default="vmc", choices=("vmc", "replan"))
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ab-episode-") as tmp:
        base = Path(tmp) / "base"
        add_worktree(args.base, base)
        try:
            times: dict[str, list[float]] = {"base": [], "this": []}
            verdicts: dict[str, list] = {}
            for i in range(args.rounds):
                order = (("base", base), ("this", ROOT)) if i % 2 == 0 else \
                    (("this", ROOT), ("base", base))
                for side, tree in order:
                    got = run_side(tree, args.controller)
                    times[side].append(got["us_per_tick"])
                    verdicts[side] = got["verdicts"]
                print(f"round {i + 1}: {args.base} {times['base'][-1]:6.1f} us, this tree "
                      f"{times['this'][-1]:6.1f} us per tick", flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force",
                            str(base)], check=False)
    b, t = statistics.median(times["base"]), statistics.median(times["this"])
    print(f"{args.controller}: median {b:.1f} us ({args.base}) -> {t:.1f} us (this tree) "
          f"per tick: {t / b:.3f}x")
    if verdicts["base"] != verdicts["this"]:
        print(f"the trials' verdicts differ: {verdicts['base']} -> {verdicts['this']}")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
