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
import math
import multiprocessing
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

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
    EXP2_MOTION,
    EXP2_OBJECT,
    FAILURES,
    PEAKS,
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
    trial_name,
)
from handover.episode import CONTROLLERS, run_episode
from handover.procs import machine
from shared.paper import EXP1_MOTIONS, METRICS, PAPER_OBJECTS, paper_cell, paper_tables
from shared.params import ConfigError, load_profile, parse_override

AR_NOTE = ("The AR visuals (the user study's conditions A vs B and C vs D: the headset "
           "showing the robot's intended grasp, or not) are a human factor: a simulated "
           "person does not look at them, so this simulation cannot measure their effect. "
           "The cooperative rows use a simulated person who brings the object toward the "
           "gripper once it has come near; they say nothing about preference.")


def run_trial(job: tuple[TrialSpec, dict]) -> dict:
    """One trial -> its record (the worker's function). A trial that raises is a failure
    of kind "error" that carries its traceback: one bad trial must not cost the others."""
    spec, overrides = job
    t0 = time.perf_counter()
    try:
        outcome = _episode_fields(spec, overrides)
    except Exception:
        outcome = {"success": False, "failure": "error", **dict.fromkeys(METRICS),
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
    return ({"success": r.success, "failure": r.failure}
            | {m: metrics.get(m) for m in METRICS}
            | {k: safety.get(k) for k in SAFETY_KEYS} | safety
            | {"duration_s": r.duration_s, "start_q": list(r.start_q),
               "brought_at": r.brought_at, "transitions": r.transitions, "trace": r.trace})


# --- pure: cells, targets, report ----------------------------------------------------------

def _mean_std(values: list[float]) -> tuple[float, float] | None:
    v = [x for x in values if x is not None]
    if not v:
        return None
    return float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0


def cell_key(r: dict) -> tuple[str, str, str, str, str]:
    return (r["experiment"], r["controller"], r["profile"], r["object"], r["motion"])


def summarize(records: list[dict]) -> dict[tuple, dict]:
    """Per cell: n, SR (%), failures by category, mean (std) of every Table I metric over
    the successful trials (t_a, e_d, e_theta exist only for those), and the safety
    figures' worst over every trial (None where no record has them)."""
    groups: dict[tuple, list[dict]] = {}
    for r in records:
        groups.setdefault(cell_key(r), []).append(r)
    cells = {}
    for key, rs in sorted(groups.items()):
        ok = [r for r in rs if r["success"]]
        cell = {"n": len(rs), "SR": 100.0 * len(ok) / len(rs),
                "failures": {f: sum(r["failure"] == f for r in rs) for f in FAILURES},
                "safety": _worst_safety(rs)}
        for m in METRICS:
            cell[m] = _mean_std([r[m] for r in ok])
        cells[key] = cell
    return cells


def _worst_safety(rs: list[dict]) -> dict:
    def worst(key: str, pick=max) -> float | None:
        v = [r[key] for r in rs if r.get(key) is not None]
        return pick(v) if v else None

    out = {k: worst(k) for k in PEAKS}
    out["min_hand_clearance"] = worst("min_hand_clearance", min)
    out["reflexes"] = sum(bool(r.get("reflex")) for r in rs)
    return out


def _paper(key: tuple) -> dict:
    experiment, _, _, obj, motion = key
    return paper_cell(experiment, obj, motion)


def shortfalls(cells: dict[tuple, dict]) -> list[str]:
    """Every VMC cell that misses a target (SR 100%, mean t_a at or below the paper's, no
    hand contact, ahead of the baseline at equal or better SR), in plain words."""
    out = []
    for key, cell in cells.items():
        experiment, controller, profile, obj, motion = key
        if controller != "vmc":
            continue
        name = f"Exp {experiment} {PAPER_OBJECTS[obj]} {motion}, VMC {profile}"
        paper_ta = _paper(key)["t_a"][0]
        if cell["SR"] < 100.0:
            f = ", ".join(f"{v} {k}" for k, v in cell["failures"].items() if v)
            out.append(f"{name}: SR {cell['SR']:.0f}% < 100% ({f} of {cell['n']})")
        if cell["failures"]["contact"]:
            out.append(f"{name}: {cell['failures']['contact']} trial(s) touched the hand")
        if cell["t_a"] is None:
            out.append(f"{name}: no successful trial, no t_a")
        elif cell["t_a"][0] > paper_ta:
            out.append(f"{name}: mean t_a {cell['t_a'][0]:.2f} s > paper {paper_ta:.2f} s")
        base = cells.get((experiment, "replan", profile, obj, motion))
        if base is not None and cell["t_a"] is not None:
            if cell["SR"] < base["SR"]:
                out.append(f"{name}: SR {cell['SR']:.0f}% below the baseline's "
                           f"{base['SR']:.0f}%")
            if base["t_a"] is not None and cell["t_a"][0] >= base["t_a"][0]:
                out.append(f"{name}: mean t_a {cell['t_a'][0]:.2f} s not ahead of the "
                           f"baseline's {base['t_a'][0]:.2f} s")
    return out


def _fmt(ms: tuple[float, float] | list | None, digits: int = 2) -> str:
    if ms is None:
        return "-"
    return f"{ms[0]:.{digits}f} ({ms[1]:.{digits}f})"


def _sources(cells: dict) -> list[tuple[str, str]]:
    """(controller, profile) pairs present, VMC first."""
    pairs = sorted({(k[1], k[2]) for k in cells}, key=lambda p: (p[0] != "vmc", p[1]))
    return pairs


def _label(controller: str, profile: str) -> str:
    who = "VMC" if controller == "vmc" else "re-plan baseline"
    return f"{who}, {profile}"


def _table_two(cells: dict) -> list[str]:
    cols = [(o, m) for o in PAPER_OBJECTS for m in EXP1_MOTIONS]
    head = "| metric | source | " + " | ".join(
        f"{PAPER_OBJECTS[o]} {'R' if m == 'rotation' else 'T'}" for o, m in cols) + " |"
    lines = [head, "|" + " --- |" * (len(cols) + 2)]
    for metric in ("t_a", "SR") + METRICS[1:]:
        paper_row = [paper_cell("I", o, m)[metric] for o, m in cols]
        cells_paper = [f"{v:.0f}%" if metric == "SR" else _fmt(v) for v in paper_row]
        lines.append(f"| {metric} | paper | " + " | ".join(cells_paper) + " |")
        for controller, profile in _sources(cells):
            row = []
            for o, m in cols:
                c = cells.get(("I", controller, profile, o, m))
                if c is None:
                    row.append("-")
                elif metric == "SR":
                    row.append(f"{c['SR']:.0f}%")
                else:
                    row.append(_fmt(c[metric]))
            lines.append(f"| {metric} | {_label(controller, profile)} | " + " | ".join(row)
                         + " |")
    return lines


def _table_four(cells: dict) -> list[str]:
    head = "| source | n | t_a | SR | " + " | ".join(METRICS[1:]) + " |"
    lines = [head, "|" + " --- |" * (len(METRICS) + 3)]
    p = paper_cell("II")
    lines.append("| paper | 20 | " + _fmt(p["t_a"]) + f" | {p['SR']:.0f}% | "
                 + " | ".join(_fmt(p[m]) for m in METRICS[1:]) + " |")
    for controller, profile in _sources(cells):
        c = cells.get(("II", controller, profile, EXP2_OBJECT, EXP2_MOTION))
        if c is None:
            continue
        lines.append(f"| {_label(controller, profile)} | {c['n']} | {_fmt(c['t_a'])} | "
                     f"{c['SR']:.0f}% | " + " | ".join(_fmt(c[m]) for m in METRICS[1:])
                     + " |")
    return lines


def _cell_name(key: tuple) -> str:
    experiment, _, _, obj, motion = key
    return f"Exp {experiment} {PAPER_OBJECTS[obj]} {motion}"


def _failure_table(cells: dict) -> list[str]:
    lines = ["| cell | source | n | SR | " + " | ".join(FAILURES) + " |",
             "|" + " --- |" * (4 + len(FAILURES))]
    for key, c in cells.items():
        f = c["failures"]
        lines.append(f"| {_cell_name(key)} | {_label(key[1], key[2])} | {c['n']} | "
                     f"{c['SR']:.0f}% | " + " | ".join(str(f[k]) for k in FAILURES) + " |")
    return lines


def _safety_table(cells: dict) -> list[str]:
    lines = ["| cell | source | n | reflexes | max dq / limit | max TCP speed (m/s) | "
             "max TCP speed rel. to the hand, within 20 cm (m/s) | the same, the hand "
             "still (m/s) | max TCP speed within 20 cm (m/s) | max kinetic energy near "
             "the hand (J) | min hand clearance (m) |",
             "|" + " --- |" * 11]
    for key, c in cells.items():
        s = c["safety"]
        figures = [s[k] for k in (*PEAKS, "min_hand_clearance")]
        lines.append(f"| {_cell_name(key)} | {_label(key[1], key[2])} | {c['n']} | "
                     f"{s['reflexes']} | "
                     + " | ".join("-" if v is None else f"{v:.3f}" for v in figures) + " |")
    return lines


def _errors(records: list[dict]) -> list[str]:
    """One line per trial that raised: which, and the last line of its traceback."""
    out = []
    for r in records:
        if r["failure"] == "error":
            last = (r.get("traceback") or "").strip().splitlines()[-1:] or ["?"]
            out.append(f"- {trial_name(r)}: `{last[0]}` (the traceback is in trials.json)")
    return out


def _run_line(meta: dict) -> str:
    first = meta.get("seed_base", 0)
    seeds = f"seed {first}" if meta["runs"] == 1 else \
        f"seeds {first}-{first + meta['runs'] - 1}"
    resumed = f" ({meta['resumed']} of them recorded by an earlier run, --resume)" \
        if meta.get("resumed") else ""
    return (f"{meta['trials']} trials{resumed}, {meta['runs']} seeded runs per cell "
            f"({seeds} in every cell; Experiment II's start poses are drawn from the seed), "
            f"profiles {', '.join(meta['profiles'])}, controllers "
            f"{', '.join(meta['controllers'])}; overrides: {meta['overrides'] or 'none'}. "
            f"Wall time {meta['wall_s']:.0f} s{' (this run only)' if meta.get('resumed') else ''}"
            f" with {meta['jobs']} worker processes on "
            f"{meta['machine']}.")


def render_report(cells: dict, meta: dict, records: list[dict] = ()) -> str:
    """report.md: Tables II and IV laid out as in the paper, ours beside the paper's;
    `records` (the trials) name the trials that raised."""
    hs = paper_tables()["handoversim_baseline"]
    missed = shortfalls(cells)
    out = [
        "# Handover benchmark: the paper's experiments in simulation",
        "",
        _run_line(meta),
        "",
        "Every trial is one simulated handover with every core in one process (MuJoCo "
        "Panda at 1 kHz, simulated person and Quest-like headset, bridge, gripper module, "
        "controller, torque limiter), judged as HandoverSim does (success: the object held "
        "0.5 s after the release; failure: robot touches the hand, object dropped, 13 s "
        "timeout). Table I metrics run from the robot's start to the fingers' closing; "
        "cells give mean (standard deviation) over the successful trials, the paper's "
        "row first. Units: s, cm, degrees.",
        "",
        f"**AR visuals.** {AR_NOTE}",
        "",
        "## Targets missed",
        "",
        "Targets for VMC: SR 100% in every cell, mean t_a at or below the paper's, no hand "
        "contact, ahead of the baseline (lower mean t_a) at equal or better SR.",
        "",
    ]
    out += [f"- {m}" for m in missed] if missed else ["- none: every VMC cell meets them."]
    out += ["", "## Where the simulation differs from the paper's setup", "",
            "- Experiment I starts from the Franka ready pose, whose gripper is turned 90 "
            "degrees from our catalog's box, banana and spoon grasps and lined up with the "
            "cup's: theta_i is 90 or 0 degrees where the paper's was 12-17 (box, cup) and "
            "84-99 (banana, spoon). With 45 cm virtual links a 90-degree turn alone puts the "
            "outer points 64 cm apart, so d_i, L_r and theta_r are larger than the paper's.",
            "- The simulated person's translations do not turn the hand (theta_o = 0); a "
            "real hand turns a little as it moves.",
            "- The simulated person's moves end only where the grasp is within the Panda's "
            "reach (inverse kinematics on the URDF, joints 0.05 rad inside their limits); "
            "a move that would put it out of reach is drawn again from the same seed. In "
            "Experiment I this redraws seed 8's 49-degree turn of the box and of the cup, "
            "which no controller could grasp (the baseline timed out on both too).",
            "- Both controllers take the catalog's grasp or its half turn about the approach "
            "axis (the Franka Hand's fingers swapped), whichever leaves joint 7 the more "
            "room (`symmetric_grasp`, docs/tuning.md); the paper's grasp pose was fixed. "
            "Turn it off with --set controller.symmetric_grasp=false --set "
            "replan.symmetric_grasp=false.",
            "- Both also tilt the grasp about its finger axis toward the arm, within the "
            "object's `grasp_tilt` in the catalog (20 degrees for the four objects; "
            "docs/safety.md, 4d), and the VMC's authoritative profile pulls its target "
            "back while the gripper is off the approach axis (`controller.funnel`, 4e). "
            "Turn them off with --set controller.grasp_tilt=false --set "
            "replan.grasp_tilt=false --set controller.funnel.enabled=false.",
            "- The simulated headset places the hand with a per-session offset of about "
            "1 cm (up to 2 cm for some seeds) that the simulated person does not correct; "
            "in the paper the AR preview let the person see and correct the robot's grasp. "
            "On such seeds a finger can land on top of the object instead of beside it; "
            "the VMC's gripper module then backs off and searches 1 cm to either side "
            "(docs/tuning.md), the baseline closes where it is.",
            ]
    out += ["", "## Experiment I (Table II): one rotation or translation right after the "
            "start", ""] + _table_two(cells)
    out += ["", "## Experiment II (Table IV): random start pose, a move after the gripper "
            "module activates", ""] + _table_four(cells)
    out += ["", "## Failures by HandoverSim category", "",
            "HandoverSim's contact, drop and timeout; reflex: the simulated arm stopped as "
            "a Franka's reflexes stop it; error: the trial raised (a fault of the bench or "
            "the code, not of the handover).", ""] + _failure_table(cells)
    errors = _errors(list(records))
    if errors:
        out += ["", "Trials that raised:", ""] + errors
    out += ["", "## Safety near the person", "",
            "Worst over every trial of the cell: joint speed against its limit, TCP speed, "
            "TCP speed relative to the hand while within 20 cm of it (over all ticks, and "
            "over the ticks the hand was still), the TCP's own speed within 20 cm, the "
            "kinetic energy near the hand, and the closest the robot came to the hand. A "
            "dash: "
            "the trials do not have that figure.", ""] + _safety_table(cells)
    out += ["", "For scale: the Yang et al. 2021 policy in HandoverSim (s0 test, 144 "
            f"scenes) succeeded in {hs['success']}% with a mean time of "
            f"{hs['mean_time_s']} s (failures: {hs['contact_fail']}% contact, "
            f"{hs['drop_fail']}% drop, {hs['timeout']}% timeout). Our baseline is a "
            "re-planner in its style (re-plan every 0.1 s to a pre-grasp 0.2 m short of the "
            "latest grasp, then in and close), not that policy; Table III of the paper "
            "reports 8.23 s (box) and 16.34 s (banana) for it on real rotations.", "",
            "Plots: `fig5_trajectories.png` (a gripper finger and its target point over "
            "time, as in Fig. 5), `ta_sr.png` (t_a and SR per cell, ours against the paper "
            "and the baseline).", ""]
    return "\n".join(out)


# --- I/O: running, plotting, the command line ----------------------------------------------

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


def run_all(specs: list[TrialSpec], overrides: dict, jobs: int,
            progress: Progress | None = None,
            on_record: Callable[[dict], None] | None = None) -> list[dict]:
    """Every trial, on `jobs` worker processes (1: in this process), in plan order;
    `on_record` sees each record as its trial finishes."""
    work = [(s, overrides) for s in sorted(specs, key=longest_first)]
    records = []

    def finished(record: dict) -> None:
        if on_record:
            on_record(record)
        records.append(record)
        if progress:
            progress.update(record)

    if jobs <= 1:
        for job in work:
            finished(run_trial(job))
    else:
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(jobs) as pool:
            for record in pool.imap_unordered(run_trial, work, chunksize=1):
                finished(record)
    return in_plan_order(specs, records)


def plot_fig5(records: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traced = [r for r in records if r.get("trace")]
    fig, axes = plt.subplots(1, max(1, len(traced)), figsize=(6 * max(1, len(traced)), 4),
                             squeeze=False)
    for ax, r in zip(axes[0], traced):
        tr = r["trace"]
        t, finger, target = np.array(tr["t"]), np.array(tr["finger"]), np.array(tr["target"])
        for i, (axis, colour) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"))):
            ax.plot(t, finger[:, i], color=colour, label=f"finger {axis}")
            ax.plot(t, target[:, i], color=colour, linestyle="--", label=f"target {axis}")
        if tr.get("t_a") is not None:
            ax.axvline(tr["t_a"], color="k", linewidth=0.8, label="fingers close (t_a)")
        ax.set_xlabel("time since the robot started (s)")
        ax.set_ylabel("position, robot base frame (m)")
        ax.set_title(f"Exp {r['experiment']}: {PAPER_OBJECTS[r['object']]} {r['motion']}, "
                     f"seed {r['seed']}")
        ax.grid(alpha=0.3)
    if traced:
        axes[0][0].legend(fontsize=7, ncol=2)
    fig.suptitle("Right gripper finger point (solid) and its target point (dashed), VMC "
                 "authoritative")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_ta_sr(cells: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [(o, m) for o in PAPER_OBJECTS for m in EXP1_MOTIONS] + \
        [(EXP2_OBJECT, EXP2_MOTION)]
    labels = [f"{PAPER_OBJECTS[o]} {'R' if m == 'rotation' else 'T'}" for o, m in names[:-1]]
    labels.append("Exp II")
    sources = _sources(cells)
    x = np.arange(len(names))
    width = 0.8 / (len(sources) + 1)
    fig, (ax_t, ax_s) = plt.subplots(2, 1, figsize=(11, 7), sharex=True)

    def exp(o, m):
        return "II" if m == EXP2_MOTION else "I"

    paper = [paper_cell(exp(o, m), o, m) for o, m in names]
    ax_t.bar(x, [p["t_a"][0] for p in paper], width, yerr=[p["t_a"][1] for p in paper],
             label="paper", color="0.6", capsize=2)
    ax_s.bar(x, [p["SR"] for p in paper], width, label="paper", color="0.6")
    for j, (controller, profile) in enumerate(sources, start=1):
        cs = [cells.get((exp(o, m), controller, profile, o, m)) for o, m in names]
        ta = [c["t_a"][0] if c and c["t_a"] else math.nan for c in cs]
        sd = [c["t_a"][1] if c and c["t_a"] else 0.0 for c in cs]
        sr = [c["SR"] if c else math.nan for c in cs]
        ax_t.bar(x + j * width, ta, width, yerr=sd, capsize=2,
                 label=_label(controller, profile))
        ax_s.bar(x + j * width, sr, width, label=_label(controller, profile))
    ax_t.set_ylabel("mean t_a (s)")
    ax_s.set_ylabel("SR (%)")
    ax_s.set_ylim(0, 105)
    ax_s.set_xticks(x + 0.4 - width / 2, labels)
    ax_t.legend(fontsize=8)
    ax_t.grid(axis="y", alpha=0.3)
    ax_s.grid(axis="y", alpha=0.3)
    fig.suptitle("Approach time and success rate per cell: paper, VMC and the re-planning "
                 "baseline")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(records: list[dict], cells: dict, meta: dict, out: Path) -> None:
    (out / "report.md").write_text(render_report(cells, meta, records))
    plot_fig5(records, out / "fig5_trajectories.png")
    plot_ta_sr(cells, out / "ta_sr.png")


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
    p.add_argument("--seed-base", type=int, default=0, metavar="N",
                   help="seeds N .. N+runs-1 in every cell (default 0); Experiment II's "
                        "start poses are drawn from the seed too")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help="worker processes (default: all cores)")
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
    except ConfigError as exc:
        print(f"handover bench: {exc}", file=sys.stderr)
        return 2
    specs = plan_trials(runs, profiles, controllers, args.seed_base)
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
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if args.resume:
        rewrite_journal(journal, done)
    with appending(journal, args.resume, parameters, args.seed_base) as append:
        records = run_all(todo, overrides, args.jobs, Progress(len(todo)), append)
    wall = time.perf_counter() - t0
    records = in_plan_order(specs, done + records)
    cells = summarize(records)
    meta = {"trials": len(records), "runs": runs, "seed_base": args.seed_base,
            "resumed": len(done), "profiles": profiles, "controllers": controllers,
            "overrides": overrides, "wall_s": wall, "jobs": args.jobs, "machine": machine()}
    write_records(args.out, records, meta)
    write_outputs(records, cells, meta, args.out)
    vmc = [r for r in records if r["controller"] == "vmc"]
    sr = 100.0 * sum(r["success"] for r in vmc) / len(vmc) if vmc else float("nan")
    raised = sum(r["failure"] == "error" for r in records)
    print(f"{len(records)} trials in {wall:.0f} s; VMC success {sr:.0f}%; "
          f"{len(shortfalls(cells))} target(s) missed"
          + (f"; {raised} trial(s) raised (report.md names them)" if raised else "")
          + f"; report in {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
