"""`handover bench`: the paper's experiments in simulation, against the paper and a baseline.

Experiment I: four objects x {rotation, translation} x 20 seeded runs, one motion right
after the robot starts, the same start pose. Experiment II: 20 runs of the box from random
start poses (even seeds below the hand), the object moved after the gripper module
activates. Each runs with the authoritative and the cooperative profile (with the
cooperative one the simulated person brings the object toward the approaching gripper),
by the VMC controller and by the re-planning baseline (services.replan), on the same
seeds (0 .. runs-1 in every cell, shifted by --seed-base). Every trial is
`handover.episode.run_episode`, all cores in one process; trials run in a pool of worker
processes. A trial that raises is recorded as a failure ("error", with its traceback) and
the run goes on.

Output under --out: trials.jsonl (one record per line, appended as each trial finishes:
`--resume` runs only the trials it lacks), then report.md (Tables II and IV with the
paper's numbers beside ours), trials.json (every record, in plan order), meta.json,
fig5_trajectories.png and ta_sr.png.

The pure pieces (planning trials, summarising cells, judging targets, writing the
report) are plain functions over plain records; `main` does the I/O.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from handover.bench.journal import (
    JOURNAL,
    ResumeError,
    appending,
    read_journal,
    read_records,
    resume,
    rewrite_journal,
    write_records,
)
from handover.bench.plan import (
    PROFILES,
    QUICK_RUNS,
    RUNS,
    SAFETY_KEYS,
    SPEC_KEYS,
    TrialSpec,
    bring_for,
    exp2_start_pose,
    in_plan_order,
    longest_first,
    plan_trials,
)
from handover.bench.plots import plot_fig5, plot_ta_sr
from handover.bench.report import render_report, shortfalls, summarize
from handover.bench.wide import plot_wide, render_wide_report, wide_shortfalls
from handover.episode import CONTROLLERS, run_episode
from handover.pool import CodeMismatch, LocalPool, RayPool, make_pool
from handover.procs import machine
from shared.catalog import GRASP_SOURCES, GRASPS_ENV, load_catalog
from shared.files import write_atomically
from shared.paper import METRICS
from shared.params import ConfigError, load_profile, parse_override


def run_trial(job: tuple[TrialSpec, dict]) -> dict:
    """One trial -> its record (the worker's function). A trial that raises is a failure
    of kind "error" that carries its traceback: one bad trial must not cost the others."""
    spec, overrides = job
    t0 = time.perf_counter()
    try:
        outcome = _episode_fields(spec, overrides)
    except Exception:
        outcome = {"success": False, "failure": "error", "failure_reason": None,
                   **dict.fromkeys(METRICS),
                   **dict.fromkeys(SAFETY_KEYS), "duration_s": None, "start_q": None,
                   "brought_at": None, "transitions": [], "trace": None,
                   "traceback": traceback.format_exc()}
    wall = {"wall_s": round(time.perf_counter() - t0, 3), "overrides": overrides}
    return {k: getattr(spec, k) for k in SPEC_KEYS} | outcome | wall


def _episode_fields(spec: TrialSpec, overrides: dict) -> dict:
    start_q = exp2_start_pose(spec.seed) if spec.experiment == "II" else None
    r = run_episode(spec.object, spec.motion, spec.seed, spec.profile, overrides,
                    controller=spec.controller, start_q=start_q,
                    bring=bring_for(spec.profile), trace=spec.trace)
    metrics = r.metrics or {}
    safety = r.safety or {}
    return ({"success": r.success, "failure": r.failure, "failure_reason": r.failure_reason}
            | {m: metrics.get(m) for m in METRICS}
            | {k: safety.get(k) for k in SAFETY_KEYS} | safety
            | {"duration_s": r.duration_s, "start_q": list(r.start_q),
               "brought_at": r.brought_at, "transitions": r.transitions, "trace": r.trace})


class Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, total: int, stream=sys.stderr, width: int = 30) -> None:
        self.total, self.stream, self.width = total, stream, width
        self.done, self.failed, self.t0 = 0, 0, time.perf_counter()

    def update(self, record: dict) -> None:
        self.done += 1
        self.failed += not record["success"]
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / self.done * (self.total - self.done)
        filled = int(self.width * self.done / self.total)
        self.stream.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] "
                          f"{self.done}/{self.total} trials, {self.failed} failed, "
                          f"{elapsed:.0f} s, ETA {eta:.0f} s ")
        if self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def run_all(specs: list[TrialSpec], overrides: dict, pool: LocalPool | RayPool | int,
            progress: Progress | None = None,
            on_record: Callable[[dict], None] | None = None) -> list[dict]:
    """Every trial, on `pool` (a number: that many local worker processes, 1: in this
    process), in plan order; `on_record` sees each record as its trial finishes."""
    if isinstance(pool, int):
        pool = LocalPool(pool)
    work = [(s, overrides) for s in sorted(specs, key=longest_first)]
    records = []
    for record in pool.run(run_trial, work):
        if on_record:
            on_record(record)
        records.append(record)
        if progress:
            progress.update(record)
    return in_plan_order(specs, records)


def write_outputs(records: list[dict], cells: dict, meta: dict, out: Path) -> None:
    if meta.get("objects", "paper") != "paper":
        write_atomically(out / "report.md", render_wide_report(cells, meta, records))
        plot_wide(cells, out / "ta_sr.png")
        return
    write_atomically(out / "report.md", render_report(cells, meta, records))
    plot_fig5(records, out / "fig5_trajectories.png")
    plot_ta_sr(cells, out / "ta_sr.png")


def missed(cells: dict, objects: str) -> list[str]:
    return shortfalls(cells) if objects == "paper" else wide_shortfalls(cells)


def rerender(out: Path) -> int:
    records, meta = read_records(out)
    write_outputs(records, summarize(records), meta, out)
    print(f"rewrote {out / 'report.md'} and the plots from {len(records)} trials")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="handover bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("bench-out"), help="output directory")
    p.add_argument("--quick", action="store_true",
                   help=f"a smoke test: {QUICK_RUNS} run per cell instead of {RUNS}, and only "
                        "the authoritative profile unless --profile says otherwise")
    p.add_argument("--runs", type=int, default=None, help=f"runs per cell (default {RUNS})")
    p.add_argument("--profile", action="append", default=None,
                   help="profile name or TOML path; repeat for several (default: "
                        "authoritative and cooperative)")
    p.add_argument("--controller", action="append", choices=CONTROLLERS, default=None,
                   help="repeat for several (default: both)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a profile value in every trial, e.g. "
                        "controller.spring_main.k=30")
    p.add_argument("--grasps", choices=GRASP_SOURCES, default="catalog",
                   help="catalog: the paper objects' hand-written grasps (Tables II and IV "
                        "stay comparable); generated: every grasp generated from the "
                        "object's shape")
    p.add_argument("--objects", default="paper", metavar="SET",
                   help="paper (default): the paper's four objects, Experiments I and II; "
                        "wide: Experiment I over every catalog object (docs/objects.md); "
                        "or catalog names joined by commas")
    p.add_argument("--seed-base", type=int, default=0, metavar="N",
                   help="seeds N .. N+runs-1 in every cell (default 0); Experiment II's "
                        "start poses are drawn from the seed too")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes (default: all cores)")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run the trials on the Ray cluster whose head is ADDRESS (host:port; "
                        "every node with this checkout installed) instead of --jobs local "
                        "processes; the same trials file either way")
    p.add_argument("--resume", action="store_true",
                   help=f"run only the trials that {JOURNAL} under --out lacks (and those "
                        "that raised); the same --runs, --profile, --controller, --set and "
                        "--seed-base as the run that wrote it")
    p.add_argument("--rerender", action="store_true",
                   help="no trials: rewrite report.md and the plots from the trials.json "
                        "and meta.json already under --out")
    args = p.parse_args(argv)
    if args.rerender:
        return rerender(args.out)
    if args.seed_base < 0:
        p.error("--seed-base: a seed is 0 or more")
    runs = args.runs or (QUICK_RUNS if args.quick else RUNS)
    profiles = tuple(args.profile or (PROFILES[:1] if args.quick else PROFILES))
    controllers = tuple(args.controller or CONTROLLERS)
    try:
        overrides = dict(parse_override(s) for s in args.set)
        for name in profiles:
            load_profile(name, overrides)  # a bad key fails here, naming it
        os.environ[GRASPS_ENV] = args.grasps
        load_catalog()  # the generated grasps made once here, read by every worker
        specs = plan_trials(runs, profiles, controllers, args.seed_base, args.objects)
    except ConfigError as exc:
        print(f"handover bench: {exc}", file=sys.stderr)
        return 2
    journal = args.out / JOURNAL
    done: list[dict] = []
    todo = specs
    parameters = {name: asdict(load_profile(name, overrides)) for name in profiles}
    if args.resume:
        try:
            if not journal.exists():
                raise ResumeError(f"nothing to resume: no {journal}")
            done, todo = resume(specs, read_journal(journal), overrides, args.seed_base,
                                parameters)
        except ResumeError as exc:
            print(f"handover bench: {exc}", file=sys.stderr)
            return 2
        print(f"resuming: {len(done)} trials recorded, {len(todo)} to run", file=sys.stderr)
    try:
        pool = make_pool(args.jobs, args.ray, {GRASPS_ENV: args.grasps})
    except (CodeMismatch, ConnectionError) as exc:
        print(f"handover bench: {exc}", file=sys.stderr)
        return 2
    print(f"{len(todo)} trials on {pool.describe()}", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.resume:
        rewrite_journal(journal, done)
    with appending(journal, args.resume, parameters, args.seed_base) as append:
        records = run_all(todo, overrides, pool, Progress(len(todo)), append)
    wall = time.perf_counter() - t0
    records = in_plan_order(specs, done + records)
    cells = summarize(records)
    meta = {"trials": len(records), "runs": runs, "seed_base": args.seed_base,
            "resumed": len(done), "profiles": profiles, "controllers": controllers,
            "overrides": overrides, "grasps": args.grasps, "objects": args.objects,
            "wall_s": wall,
            "jobs": args.jobs, "machine": machine(), "pool": pool.describe()}
    write_records(args.out, records, meta)
    write_outputs(records, cells, meta, args.out)
    vmc = [r for r in records if r["controller"] == "vmc"]
    sr = 100.0 * sum(r["success"] for r in vmc) / len(vmc) if vmc else float("nan")
    raised = sum(r["failure"] == "error" for r in records)
    print(f"{len(records)} trials in {wall:.0f} s; VMC success {sr:.0f}%; "
          f"{len(missed(cells, args.objects))} target(s) missed"
          + (f"; {raised} trial(s) raised (report.md names them)" if raised else "")
          + f"; report in {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
