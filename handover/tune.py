"""`handover tune`: tune a profile on Optuna, honestly.

A study varies the values a search space names (configs/tuning/<space>.toml: ranges or
choices of `--set` keys) and judges each parameter set on the bench's VMC trials (every
cell, --seeds seeds each) at training seeds only (from 2000). The objective is SR first,
then the mean t_a over the paper's (or, for the cooperative space, the peak kinetic
energy near the hand); the constraints, in every trial: no reflex, no contact, the TCP
within 0.25 m/s of a still hand within 20 cm, joints within 80 % of their speed limit.
A set is stopped as soon as one of its trials fails (Optuna's pruned state), and runs no
trial at all if its controller would refuse to start more of 1000 Experiment II starts
than the profile's own values do (--arming-seeds; handover.tuning.arming).

The study is stored in --out/study.journal and resumes when run again with the same
arguments (more --sets adds sets). Its best set is then run on the held-out seeds 0-19
and 1000-1019, which the study never ran, beside the profile's own values; --out gets
report.md, the tuned profile (<profile>-tuned.toml, with its provenance: `--profile
PATH` loads it), history.png, importances.png and pareto.png.

Trials run on --jobs local processes, or on a Ray cluster with --ray ADDRESS.
"""

from __future__ import annotations

import argparse
import datetime
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

from handover.pool import ROOT, CodeMismatch, code_fingerprint, make_pool
from handover.procs import machine
from handover.tuning.output import (
    better_on_held_out,
    held_out_seed_sets,
    judge_held_out,
    read_held_out,
    render_report,
    write_held_out,
    write_plots,
    write_tuned_profile,
)
from handover.tuning.score import CONSTRAINTS, Evaluation
from handover.tuning.space import load_space
from handover.tuning.study import (
    SAMPLERS,
    TRAIN_SEEDS,
    StudyMismatch,
    StudyPlan,
    all_cells,
    best_feasible,
    finished,
    open_study,
    optimise,
)
from shared.files import write_atomically
from shared.paper import EXP1_MOTIONS, PAPER_OBJECTS
from shared.params import ConfigError


def _cells(specs: list[str]) -> tuple[tuple[str, str, str], ...]:
    """--cell EXPERIMENT:OBJECT:MOTION, each one of the bench's cells (all by default)."""
    cells = all_cells()
    if not specs:
        return cells
    chosen = []
    for spec in specs:
        cell = tuple(spec.split(":"))
        if cell not in cells:
            known = ", ".join(":".join(c) for c in cells)
            raise ConfigError(f"--cell {spec}: not a bench cell (one of {known})")
        chosen.append(cell)
    return tuple(dict.fromkeys(chosen))


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    return out.stdout.strip() if out.returncode == 0 else "unknown"


def _say_set(number: int, overrides: dict, ev: Evaluation, attrs: dict) -> None:
    trials_run = attrs["trials_run"]
    values = " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                      for k, v in overrides.items())
    if attrs.get("arming_excess", 0) > 0:
        print(f"set {number:3d}: not run: refuses {len(attrs['arming_refused'])} Experiment "
              f"II starts, {attrs['arming_excess']} more than the profile's own values  "
              f"{values}", flush=True)
        return
    t_a = "-" if ev.ta_ratio is None else f"{ev.ta_ratio:.3f}x"
    energy = "-" if ev.energy is None else f"{ev.energy:.3f} J"
    broke = [name for name, c in zip(CONSTRAINTS, ev.constraints) if c > 0]
    verdict = "" if ev.feasible else " (infeasible: " + ", ".join(
        ([f"{trials_run - ev.successes} failed"]
         if ev.successes < trials_run else []) + broke
        + ([f"stopped after {trials_run} of {ev.n}"] if trials_run < ev.n else [])) + ")"
    print(f"set {number:3d}: {ev.successes}/{trials_run} succeeded, t_a {t_a} the paper's, "
          f"energy {energy}, still-hand {ev.still_hand_speed:.3f} m/s, value {ev.value:.4g}"
          f"{verdict}  {values}", flush=True)


def parse_args(argv: list[str] | None):
    p = argparse.ArgumentParser(prog="handover tune", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--space", default="authoritative",
                   help="search space: a name in configs/tuning or a TOML path")
    p.add_argument("--sets", type=int, default=50, help="parameter sets in the study, in all")
    p.add_argument("--seeds", type=int, default=4,
                   help="training seeds per cell and set (from --train-base)")
    p.add_argument("--train-base", type=int, default=TRAIN_SEEDS[0],
                   help=f"the first training seed (default {TRAIN_SEEDS[0]})")
    p.add_argument("--cell", action="append", default=[], metavar="EXP:OBJECT:MOTION",
                   help="a bench cell to train on, e.g. I:banana:rotation or "
                        "II:cardboard_box:after_activation (repeat; default: all "
                        f"{1 + len(PAPER_OBJECTS) * len(EXP1_MOTIONS)})")
    p.add_argument("--sampler", choices=SAMPLERS, default="tpe",
                   help="tpe (default: constraints and mixed spaces), cmaes (ranges only; an "
                        "infeasible set is told as failed), grid (every space entry a list "
                        "of choices), random")
    p.add_argument("--sampler-seed", type=int, default=0)
    p.add_argument("--arming-seeds", type=int, default=1000,
                   help="Experiment II starts (training seeds from 2000) a set must arm "
                        "from as often as the profile's own values do, checked before its "
                        "trials (0: no check; default 1000, about 2 minutes on 2 cores)")
    p.add_argument("--no-prune", action="store_true",
                   help="run every trial of a set, even after one failed")
    p.add_argument("--held-out-runs", type=int, default=20,
                   help="held-out seeds per set (the first N of 0-19 and of 1000-1019)")
    p.add_argument("--no-held-out", action="store_true",
                   help="stop after the study: no held-out judgement, no tuned profile")
    p.add_argument("--out", type=Path, default=None,
                   help="the study's directory (default tune-out/<space>)")
    p.add_argument("--study", default=None, help="the study's name (default: the space's)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="local worker processes (default: all cores)")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run the trials on the Ray cluster whose head is ADDRESS (host:port)")
    args = p.parse_args(argv)
    if args.sets < 1 or args.seeds < 1 or not 1 <= args.held_out_runs <= 20:
        p.error("--sets and --seeds are 1 or more, --held-out-runs 1 to 20")
    return args


def main(argv: list[str] | None = None) -> int:
    import optuna

    args = parse_args(argv)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    space = load_space(args.space)
    seeds = tuple(range(args.train_base, args.train_base + args.seeds))
    try:
        plan = StudyPlan(space, seeds, _cells(args.cell), args.sets, args.sampler,
                         args.sampler_seed, not args.no_prune, args.arming_seeds)
        if plan.sampler == "grid":
            space.grid()
    except ValueError as exc:
        print(f"handover tune: {exc}", file=sys.stderr)
        return 2
    out = args.out or Path("tune-out") / space.name
    name = args.study or space.name
    try:
        pool = make_pool(args.jobs, args.ray)
        study = open_study(plan, out, name)
    except (CodeMismatch, ConnectionError, StudyMismatch) as exc:
        print(f"handover tune: {exc}", file=sys.stderr)
        return 2
    before = len(finished(study))
    print(f"study {name!r} in {out}: {before} of {plan.sets} sets done; each set "
          f"{len(plan.specs())} trials (seeds {seeds[0]}-{seeds[-1]}, {len(plan.cells)} "
          f"cells) on {pool.describe()}", flush=True)
    arming = None
    if before < plan.sets and plan.arming_seeds:
        arming = plan.arming(pool)
        print(f"arming: the profile's own values are refused at {len(arming.baseline)} of "
              f"{plan.arming_seeds} Experiment II starts (seeds {sorted(arming.baseline)})",
              flush=True)
    optimise(study, plan, pool, on_set=_say_set, arming=arming)
    best = best_feasible(study)
    judged = None
    if best is not None and not args.no_held_out:
        judged = _judge(args, plan, study, best, pool, out, name)
    write_atomically(out / "report.md",
                     render_report(plan, _summary(study, name, pool), best, judged))
    plots = write_plots(study, out)
    print(f"report: {out / 'report.md'}; plots: {', '.join(p.name for p in plots)}")
    return 0


def _summary(study, name: str, pool) -> dict:
    """The study's figures for its report: sets, trials, pruned sets, its sets' time."""
    trials = finished(study)
    return {"study": name, "machine": machine(), "pool": pool.describe(), "sets": len(trials),
            "trials": sum(t.user_attrs.get("trials_run", 0) for t in trials
                          if "repeat_of" not in t.user_attrs),
            "pruned": sum(t.state.name == "PRUNED" for t in trials),
            "arming_pruned": sum(t.user_attrs.get("arming_excess", 0) > 0 for t in trials),
            "failures": Counter(f for t in trials if "repeat_of" not in t.user_attrs
                                for f in t.user_attrs.get("failures", ())).most_common(),
            "wall_s": sum((t.datetime_complete - t.datetime_start).total_seconds()
                          for t in trials if t.datetime_complete and t.datetime_start)}


def _judge(args, plan: StudyPlan, study, best, pool, out: Path, name: str) -> dict:
    """The best set on the held-out seeds (read back if already judged), and the tuned
    profile written with its provenance."""
    print(f"best set: trial {best.number}, value {best.value:.4g}; judged on the held-out "
          "seeds beside the profile's own values", flush=True)
    judged = read_held_out(out, plan, best.number, args.held_out_runs)
    if judged is None:
        judged = judge_held_out(plan, dict(best.params), pool, args.held_out_runs)
        write_held_out(out, judged, best.number)
    better = better_on_held_out(judged)
    space, seeds = plan.space, plan.seeds
    provenance = {
        "description": f"{space.profile}, tuned by study {name}",
        "study": name, "space": space.name, "objective": space.objective,
        "sampler": plan.sampler, "sets": len(finished(study)), "trial": best.number,
        "training_seeds": f"{seeds[0]}-{seeds[-1]}",
        "held_out_seeds": ", ".join(f"{s[0]}-{s[-1]}"
                                    for s in held_out_seed_sets(args.held_out_runs)),
        "better_on_held_out": better,
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": _commit(), "code": code_fingerprint()}
    path = write_tuned_profile(out, space, dict(best.params), provenance)
    print(f"tuned profile: {path} ({'better' if better else 'not better'} than the "
          "profile's own values on the held-out seeds)")
    return judged

if __name__ == "__main__":
    sys.exit(main())
