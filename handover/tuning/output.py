"""What a study leaves beside its journal: the best set judged on held-out seeds against
the profile's own values, the tuned profile as a TOML file `--profile` loads (with its
provenance), report.md, and the plots a researcher looks at (Optuna's matplotlib
visualisations: the history, the parameters' importances, the front of t_a against the
near-hand speed)."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

from handover.bench.cli import run_trial
from handover.tuning.score import Evaluation, evaluate, ta_ratios
from handover.tuning.space import Space
from handover.tuning.study import ARMING_SEEDS, HELD_OUT_SEEDS, StudyPlan
from shared.files import write_atomically


def held_out_seed_sets(runs: int) -> tuple[tuple[int, ...], ...]:
    """The first `runs` seeds of each held-out set (all 20 by default)."""
    return tuple(seeds[:runs] for seeds in HELD_OUT_SEEDS)


def judge_held_out(plan: StudyPlan, tuned: dict, pool, runs: int = 20) -> dict:
    """The profile's own values and the tuned set on every held-out seed set, never pruned:
    {seed set name: {"profile" | "tuned": (records, Evaluation)}}."""
    out = {}
    for seeds in held_out_seed_sets(runs):
        name = f"{seeds[0]}-{seeds[-1]}"
        out[name] = {}
        for label, overrides in (("profile", {}), ("tuned", tuned)):
            jobs = [(s, overrides) for s in plan.specs(seeds=seeds)]
            records = list(pool.run(run_trial, jobs))
            out[name][label] = (records, evaluate(records, plan.space.objective))
    return out


def read_held_out(out: Path, plan: StudyPlan, trial: int, runs: int) -> dict | None:
    """The judgement held-out.jsonl keeps, if it judged this trial on these seeds."""
    path = out / "held-out.jsonl"
    if not path.is_file():
        return None
    records = [json.loads(line) for line in path.read_text().splitlines() if line]
    sets = {f"{s[0]}-{s[-1]}" for s in held_out_seed_sets(runs)}
    if not records or {r.get("trial") for r in records} != {trial} \
            or {r["seed_set"] for r in records} != sets:
        return None
    judged: dict = {name: {} for name in sorted(sets)}
    for name in judged:
        for label in ("profile", "tuned"):
            rs = [r for r in records if r["seed_set"] == name and r["tuned"] == (label == "tuned")]
            judged[name][label] = (rs, evaluate(rs, plan.space.objective))
    return judged


def write_held_out(out: Path, judged: dict, trial: int) -> Path:
    """held-out.jsonl: every held-out trial's record, with its seed set, profile and the
    study's trial it judged."""
    lines = [json.dumps(dict(r, seed_set=name, tuned=label == "tuned", trial=trial))
             for name, pair in judged.items() for label, (records, _) in pair.items()
             for r in records]
    path = out / "held-out.jsonl"
    write_atomically(path, "\n".join(lines) + "\n")
    return path


def better_on_held_out(judged: dict) -> bool:
    """The tuned set is better: feasible on every held-out seed set, and there lower in
    the objective than the profile's own values, or those infeasible."""
    for pair in judged.values():
        tuned, hand = pair["tuned"][1], pair["profile"][1]
        if not tuned.feasible or (hand.feasible and tuned.value >= hand.value):
            return False
    return True


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{v} has no TOML form here")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"{v!r}: no TOML form")


def tuned_profile_text(space: Space, values: dict, provenance: dict) -> str:
    """A profile that extends the space's and sets `values` (dotted keys), with a
    [provenance] table."""
    lines = [f"# Written by `handover tune` (study {provenance.get('study', '?')}); "
             "docs/tuning.md says how it was judged.",
             f"extends = {_toml_value(space.profile)}",
             f"description = {_toml_value(provenance.get('description', ''))}", "",
             "[provenance]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in provenance.items() if k != "description"]
    tables: dict[str, list[str]] = {}
    for key, value in values.items():
        table, _, leaf = key.rpartition(".")
        tables.setdefault(table, []).append(f"{leaf} = {_toml_value(value)}")
    for table, entries in tables.items():
        lines += ["", f"[{table}]", *entries]
    return "\n".join(lines) + "\n"


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "-"
    return f"{v:.{digits}g}" if isinstance(v, float) else str(v)


def _evaluation_row(label: str, ev: Evaluation) -> str:
    return (f"| {label} | {ev.successes}/{ev.n} | {_fmt(ev.ta_ratio)} | "
            f"{_fmt(ev.ta_ratio_worst)} | {_fmt(ev.mean_t_a)} | {_fmt(ev.energy)} | "
            f"{ev.still_hand_speed:.3f} | {ev.joint_speed:.2f} | {ev.reflexes} | "
            f"{ev.contacts} | {'yes' if ev.feasible else 'no'} |")


def render_report(plan: StudyPlan, summary: dict, best, judged: dict | None) -> str:
    """report.md: the study, the tuned against the profile's own values, and the held-out
    judgement, per seed set and per cell."""
    space = plan.space
    figure = ("the mean over the cells of t_a over the paper's" if space.objective == "t_a"
              else "the mean peak kinetic energy near the hand")
    out = [f"# Tuning study {summary['study']}: the {space.profile} profile", "",
           f"Objective: SR first, then {figure}; "
           "constraints in every trial: no reflex, no contact, the TCP within 0.25 m/s of "
           "a still hand within 20 cm, joints within 80 % of their speed limit.", "",
           f"- machine: {summary['machine']}; trials ran on {summary['pool']}",
           f"- sampler: {plan.sampler} (seed {plan.sampler_seed}); "
           f"{summary['sets']} parameter sets, {summary['pruned']} stopped early after a "
           f"failure; {summary['trials']} trials in {summary['wall_s']:.0f} s of its sets' run",
           f"- training seeds: {_seed_text(plan.seeds)} in each of {len(plan.cells)} cells; "
           "held out (never run by the study): "
           + ", ".join(f"{s[0]}-{s[-1]}" for s in HELD_OUT_SEEDS)]
    out += _arming_lines(plan, summary) + [""]
    if best is None:
        out += ["No parameter set met every constraint at SR 100 % on the training seeds: "
                "nothing to ship.", ""] + _failure_lines(summary)
        return "\n".join(out)
    hand = space.profile_values()
    out += ["## The best set (training seeds)", "", "| parameter | the profile | tuned |",
            "| --- | --- | --- |"]
    out += [f"| `{k}` | {_fmt(hand.get(k), 4)} | {_fmt(v, 4)} |" for k, v in best.params.items()]
    out += ["", f"Training value {best.value:.4g} (trial {best.number})."]
    if "arming_refused" in best.user_attrs:
        out += [f"It refuses {len(best.user_attrs['arming_refused'])} of the "
                f"{plan.arming_seeds} Experiment II starts of the arming check."]
    out += [""]
    if judged:
        out += _held_out_section(judged)
    return "\n".join(out)


def _failure_lines(summary: dict) -> list[str]:
    """The failed training trials, with how many sets each failed in (the most first)."""
    failures = summary.get("failures") or []
    if not failures:
        return []
    return (["The training trials that failed, with the number of sets they failed in:", ""]
            + [f"- {trial}: {sets}" for trial, sets in failures[:15]] + [""])


def _arming_lines(plan: StudyPlan, summary: dict) -> list[str]:
    if not plan.arming_seeds:
        return ["- arming: not checked (a set's springs may refuse more Experiment II "
                "starts than the training seeds show)"]
    return [f"- arming: each set's controller judged on the first target of "
            f"{plan.arming_seeds} Experiment II starts (seeds {ARMING_SEEDS[0]}-"
            f"{ARMING_SEEDS[plan.arming_seeds - 1]}) before its trials; "
            f"{summary.get('arming_pruned', 0)} set(s) refused more of them than the "
            "profile's own values and ran no trial"]


def _held_out_section(judged: dict) -> list[str]:
    out = ["## On the held-out seeds", "",
           "| seeds, profile | SR | t_a / paper (mean of cells) | worst cell | mean t_a (s) | "
           "energy near the hand (J) | still-hand speed (m/s) | joint speed | reflexes | "
           "contacts | feasible |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- "
           "| --- | --- |"]
    for name, pair in judged.items():
        for label, (_, ev) in pair.items():
            out.append(_evaluation_row(f"{name}, {label}", ev))
    failed = [f"{name}, {label}: {r['experiment']} {r['object']} {r['motion']} seed "
              f"{r['seed']}, {r['failure']}" + (f" ({r['failure_reason']})"
                                                 if r.get("failure_reason") else "")
              for name, pair in judged.items()
              for label, (records, _) in pair.items() for r in records if not r["success"]]
    if failed:
        out += ["", "Failed held-out trials (held-out.jsonl has every record):", ""]
        out += [f"- {f}" for f in failed]
    out += ["", f"Better on the held-out seeds: {'yes' if better_on_held_out(judged) else 'no'}.",
            "", "Per cell, t_a over the paper's (held-out seeds, the profile -> tuned):", ""]
    for name, pair in judged.items():
        hand, tuned = (ta_ratios(pair[k][0]) for k in ("profile", "tuned"))
        cells = ", ".join(f"{c[0]} {c[1]} {c[2]} {_fmt(hand.get(c))} -> {_fmt(tuned.get(c))}"
                          for c in sorted(set(hand) | set(tuned)))
        out.append(f"- {name}: {cells}")
    return out + [""]


def _seed_text(seeds: tuple[int, ...]) -> str:
    if seeds and list(seeds) == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


def write_plots(study, out: Path) -> list[Path]:
    """history.png and importances.png (from two different finished sets on), Optuna's
    own plots, and pareto.png (`plot_front`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.exceptions import ExperimentalWarning
    from optuna.trial import TrialState
    from optuna.visualization import matplotlib as ov

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    plots = [("history.png", lambda: ov.plot_optimization_history(study))]
    if len(complete) >= 2 and len({json.dumps(t.params, sort_keys=True) for t in complete}) > 1:
        plots.append(("importances.png", lambda: ov.plot_param_importances(study)))
    written = []
    if any(t.user_attrs.get("ta_ratio") is not None for t in complete):
        written.append(plot_front(complete, out / "pareto.png"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ExperimentalWarning)
        for name, draw in plots:
            ax = draw()
            ax.figure.set_size_inches(8, 5)
            ax.figure.tight_layout()
            ax.figure.savefig(out / name, dpi=100)
            plt.close(ax.figure)
            written.append(out / name)
    return written


def pareto_front(points: list[tuple[float, float]]) -> list[int]:
    """The indices of the points no other point beats in both coordinates (both lower is
    better), in order of the first coordinate."""
    order = sorted(range(len(points)), key=lambda i: points[i])
    front, best_second = [], math.inf
    for i in order:
        if points[i][1] < best_second:
            front.append(i)
            best_second = points[i][1]
    return front


def plot_front(trials: list, path: Path) -> Path:
    """Every finished set's t_a over the paper's against its TCP speed near a still hand,
    the sets no other beats in both joined, the study's best marked, the bound drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handover.tuning.score import STILL_HAND_SPEED_MAX

    trials = [t for t in trials if t.user_attrs.get("ta_ratio") is not None]
    points = [(t.user_attrs["ta_ratio"], t.user_attrs["still_hand_speed"]) for t in trials]
    front = pareto_front(points)
    best = min(range(len(trials)), key=lambda i: trials[i].value)
    fig, ax = plt.subplots(figsize=(8, 5))
    ax.scatter(*zip(*points), s=18, color="0.6", label="parameter sets")
    ax.plot(*zip(*[points[i] for i in front]), "o-", color="tab:blue", label="Pareto front")
    ax.plot(*points[best], "*", ms=14, color="tab:red", label="best (the objective)")
    ax.axhline(STILL_HAND_SPEED_MAX, color="tab:red", lw=0.8, ls="--", label="bound")
    ax.set_xlabel("t_a / the paper's (mean of the cells)")
    ax.set_ylabel("TCP speed near a still hand (m/s)")
    ax.legend(loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_tuned_profile(out: Path, space: Space, values: dict, provenance: dict) -> Path:
    path = out / f"{space.profile}-tuned.toml"
    write_atomically(path, tuned_profile_text(space, values, provenance))
    return path
