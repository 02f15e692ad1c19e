"""A tuning study on Optuna: parameter sets drawn by a sampler, each judged on the
bench's trials at training seeds only, stored in a journal file so that a stopped study
resumes; then the best set judged on held-out seeds the study never ran.

The driver asks Optuna for a set, runs its trials on a pool (local processes or a Ray
cluster, handover.pool) and tells Optuna the result: Optuna's storage stays one local
file however many machines run trials, and no worker needs a database or a shared disk.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from handover.bench.cli import run_trial
from handover.bench.plan import (
    EXP2_MOTION,
    EXP2_OBJECT,
    TrialSpec,
    longest_first,
)
from handover.tuning.arming import ArmingCheck
from handover.tuning.score import CONSTRAINTS, Evaluation, evaluate, should_stop
from handover.tuning.space import Space
from shared.paper import EXP1_MOTIONS, PAPER_OBJECTS

SAMPLERS = ("tpe", "cmaes", "grid", "random")
# Training seeds: a study's sets each run the first --seeds of these (docs/tuning.md).
TRAIN_SEEDS = tuple(range(2000, 2200))
# Experiment II's starts a set's arming is judged on (handover.tuning.arming): the first
# --arming-seeds of these, training seeds too, never held out.
ARMING_SEEDS = tuple(range(2000, 3000))
HELD_OUT_SEEDS = (tuple(range(0, 20)), tuple(range(1000, 1020)))  # never in a study
JOURNAL = "study.journal"


def all_cells() -> tuple[tuple[str, str, str], ...]:
    """The bench's cells: Experiment II's box, and Experiment I's objects x motions."""
    return (("II", EXP2_OBJECT, EXP2_MOTION),) + tuple(
        ("I", obj, motion) for obj in PAPER_OBJECTS for motion in EXP1_MOTIONS)


@dataclass(frozen=True)
class StudyPlan:
    """What a study runs: the space, the cells and seeds of every set's trials, how many
    sets in all, the sampler and its seed, and whether a failing set is stopped early."""

    space: Space
    seeds: tuple[int, ...]
    cells: tuple[tuple[str, str, str], ...]
    sets: int
    sampler: str = "tpe"
    sampler_seed: int = 0
    prune: bool = True
    arming_seeds: int = 0  # Experiment II starts each set must arm from (0: no check)

    def __post_init__(self) -> None:
        if not 0 <= self.arming_seeds <= len(ARMING_SEEDS):
            raise ValueError(f"arming seeds {self.arming_seeds}: 0 to {len(ARMING_SEEDS)}")
        held = set().union(*HELD_OUT_SEEDS) & set(self.seeds)
        if held:
            raise ValueError(f"training seeds {sorted(held)} are held-out seeds "
                             "(0-19, 1000-1019): a study must never run them")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler {self.sampler!r}: one of {list(SAMPLERS)}")

    def specs(self, profile: str | None = None, seeds=None) -> list[TrialSpec]:
        """Every trial of one set (VMC, the space's profile unless told), longest first."""
        specs = [TrialSpec(e, "vmc", profile or self.space.profile, o, m, s)
                 for s in (self.seeds if seeds is None else seeds)
                 for e, o, m in self.cells]
        return sorted(specs, key=longest_first)

    def identity(self) -> dict:
        """What a resumed study must share with the one it resumes (JSON-able): the
        profile's values too, since every set is the profile with the set's changes."""
        from shared.params import profile_data

        return json.loads(json.dumps({"space": asdict(self.space), "seeds": self.seeds,
                                      "profile": profile_data(self.space.profile),
                                      "cells": self.cells, "sampler": self.sampler,
                                      "sampler_seed": self.sampler_seed,
                                      "prune": self.prune,
                                      "arming_seeds": self.arming_seeds}))

    def arming(self, pool) -> ArmingCheck | None:
        """The arming check over the plan's Experiment II starts, made on `pool`."""
        if not self.arming_seeds:
            return None
        return ArmingCheck.make(self.space.profile, ARMING_SEEDS[:self.arming_seeds], pool)


def make_sampler(plan: StudyPlan):
    import optuna

    if plan.sampler == "tpe":  # it reads the constraints each set is told (set_constraint)
        return optuna.samplers.TPESampler(seed=plan.sampler_seed, multivariate=True,
                                          n_startup_trials=min(10, max(1, plan.sets // 4)))
    if plan.sampler == "cmaes":  # no constraints: an infeasible set is told as failed
        return optuna.samplers.CmaEsSampler(seed=plan.sampler_seed,
                                            warn_independent_sampling=False)
    if plan.sampler == "grid":
        return optuna.samplers.GridSampler(plan.space.grid(), seed=plan.sampler_seed)
    return optuna.samplers.RandomSampler(seed=plan.sampler_seed)


class StudyMismatch(ValueError):
    """A study under --out was made with another plan."""


def open_study(plan: StudyPlan, out: Path, name: str):
    """The study `name` in out/study.journal, created or resumed (the same plan only)."""
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    out.mkdir(parents=True, exist_ok=True)
    storage = JournalStorage(JournalFileBackend(str(out / JOURNAL)))
    study = optuna.create_study(storage=storage, study_name=name, direction="minimize",
                                sampler=make_sampler(plan), load_if_exists=True)
    recorded = study.user_attrs.get("plan")
    if recorded is None:
        study.set_user_attr("plan", plan.identity())
        if plan.sampler != "grid":  # the grid runs every point once, the profile's included
            _enqueue_profile_values(study, plan.space)
    elif recorded != plan.identity():
        raise StudyMismatch(f"the study {name!r} in {out / JOURNAL} was made with another "
                            "space, seeds, cells, sampler or profile: resume it with the "
                            "same, or use another --out")
    return study


def _enqueue_profile_values(study, space: Space) -> None:
    """The profile's own values first, where the space contains them: a study
    starts from what is known to work and never reports a set worse than it as best."""
    from shared.params import load_profile

    values = {k: v for k, v in space.profile_values().items()
              if v is not None and space.param(k).contains(v)}
    if len(values) == len(space.params):
        load_profile(space.profile, values)
        study.enqueue_trial(values, user_attrs={"profile_values": True})


def finished(study) -> list:
    from optuna.trial import TrialState

    return [t for t in study.get_trials(deepcopy=False)
            if t.state in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)]


def run_set(plan: StudyPlan, overrides: dict, pool,
            on_record: Callable[[dict], None] | None = None) -> tuple[list[dict], Evaluation]:
    """One parameter set's trials on `pool` (stopped after a failure if the plan
    prunes), and its evaluation."""
    specs = plan.specs()
    records: list[dict] = []
    stop = (lambda: should_stop(records)) if plan.prune else None
    for record in pool.run(run_trial, [(s, overrides) for s in specs], stop):
        records.append(record)
        if on_record:
            on_record(record)
    return records, evaluate(records, plan.space.objective, planned=len(specs))


def optimise(study, plan: StudyPlan, pool, on_set: Callable | None = None,
             arming: ArmingCheck | None = None) -> None:
    """Run parameter sets until the study has `plan.sets` of them. A set drawn again is
    not run again: its trials are deterministic, so it is told its first result. With
    `arming`, a set that would refuse more Experiment II starts than the profile's own
    values runs no trial: it is told as infeasible (and pruned)."""
    remaining = plan.sets - len(finished(study))
    if remaining > 0:
        study.optimize(lambda trial: _objective(trial, study, plan, pool, on_set, arming),
                       n_trials=remaining, gc_after_trial=False)


def _objective(trial, study, plan: StudyPlan, pool, on_set: Callable | None,
               arming: ArmingCheck | None) -> float:
    import optuna

    overrides = {p.key: p.suggest(trial) for p in plan.space.params}
    seen = _same_set(study, overrides)
    if seen is not None:
        ev, attrs = _evaluation_of(seen), dict(seen.user_attrs, repeat_of=seen.number)
        attrs.pop("profile_values", None)
    else:
        refused = arming.refused(overrides) if arming else ()
        excess = len(refused) - len(arming.baseline) if arming else 0
        records, ev = ([], evaluate([], plan.space.objective, len(plan.specs()))) \
            if excess > 0 else run_set(plan, overrides, pool)
        attrs = _set_attrs(records, ev) | ({"arming_refused": list(refused),
                                            "arming_excess": excess} if arming else {})
    for key, value in attrs.items():
        trial.set_user_attr(key, value)
    for name, value in zip(CONSTRAINTS, ev.constraints):
        trial.set_constraint(name, value)
    if arming:
        trial.set_constraint("arming", float(attrs["arming_excess"]))
    if on_set:
        on_set(trial.number, overrides, ev, attrs)
    if plan.prune and (attrs["trials_run"] < ev.n or not ev.feasible):
        trial.report(ev.value, step=attrs["trials_run"])
        raise optuna.TrialPruned(f"{ev.successes} of {ev.n} trials succeeded")
    if plan.sampler == "cmaes" and not ev.feasible:
        return float("nan")  # failed: CMA-ES takes no constraints
    return ev.value


def _set_attrs(records: list[dict], ev: Evaluation) -> dict:
    """What a set's trial keeps of its run: the evaluation, the seeds it ran, its
    failures."""
    attrs = {k: list(v) if isinstance(v, tuple) else v for k, v in ev.as_dict().items()}
    attrs["seeds"] = sorted({r["seed"] for r in records})
    attrs["trials_run"] = len(records)
    attrs["failures"] = sorted({f"{r['object']} {r['motion']} seed {r['seed']}: "
                                f"{r['failure']}" for r in records if not r["success"]})
    return attrs


def _same_set(study, overrides: dict):
    """A finished trial of the study with exactly these parameters, or None."""
    for t in finished(study):
        if t.params == overrides and "trials_run" in t.user_attrs:
            return t
    return None


def _evaluation_of(trial) -> Evaluation:
    names = {f.name for f in fields(Evaluation)}
    attrs = {k: v for k, v in trial.user_attrs.items() if k in names}
    return Evaluation(**dict(attrs, constraints=tuple(attrs["constraints"])))


def best_feasible(study):
    """The complete trial with the lowest value whose constraints all hold, or None."""
    from optuna.trial import TrialState

    feasible = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                if t.user_attrs.get("feasible")]
    return min(feasible, key=lambda t: t.value, default=None)
