"""The bench's judgement of its trials: per cell a summary (SR, failures by category, the
Table I metrics over the successful trials, the worst safety figures), the targets VMC
misses, and report.md (Tables II and IV with the paper's numbers beside ours). Pure: plain
functions over plain records."""

from __future__ import annotations

import numpy as np

from handover.bench.plan import EXP2_MOTION, EXP2_OBJECT, FAILURES, PEAKS, trial_name
from shared.paper import EXP1_MOTIONS, METRICS, PAPER_OBJECTS, paper_cell, paper_tables

AR_NOTE = ("The AR visuals (the user study's conditions A vs B and C vs D: the headset "
           "showing the robot's intended grasp, or not) are a human factor: a simulated "
           "person does not look at them, so this simulation cannot measure their effect. "
           "The cooperative rows use a simulated person who brings the object toward the "
           "gripper once it has come near; they say nothing about preference.")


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


def cell_sources(cells: dict) -> list[tuple[str, str]]:
    """(controller, profile) pairs present, VMC first."""
    pairs = sorted({(k[1], k[2]) for k in cells}, key=lambda p: (p[0] != "vmc", p[1]))
    return pairs


def source_label(controller: str, profile: str) -> str:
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
        for controller, profile in cell_sources(cells):
            row = []
            for o, m in cols:
                c = cells.get(("I", controller, profile, o, m))
                if c is None:
                    row.append("-")
                elif metric == "SR":
                    row.append(f"{c['SR']:.0f}%")
                else:
                    row.append(_fmt(c[metric]))
            lines.append(f"| {metric} | {source_label(controller, profile)} | "
                         + " | ".join(row) + " |")
    return lines


def _table_four(cells: dict) -> list[str]:
    head = "| source | n | t_a | SR | " + " | ".join(METRICS[1:]) + " |"
    lines = [head, "|" + " --- |" * (len(METRICS) + 3)]
    p = paper_cell("II")
    lines.append("| paper | 20 | " + _fmt(p["t_a"]) + f" | {p['SR']:.0f}% | "
                 + " | ".join(_fmt(p[m]) for m in METRICS[1:]) + " |")
    for controller, profile in cell_sources(cells):
        c = cells.get(("II", controller, profile, EXP2_OBJECT, EXP2_MOTION))
        if c is None:
            continue
        lines.append(f"| {source_label(controller, profile)} | {c['n']} | "
                     f"{_fmt(c['t_a'])} | {c['SR']:.0f}% | "
                     + " | ".join(_fmt(c[m]) for m in METRICS[1:]) + " |")
    return lines


def _cell_name(key: tuple) -> str:
    experiment, _, _, obj, motion = key
    return f"Exp {experiment} {PAPER_OBJECTS.get(obj, obj)} {motion}"


def failure_table(cells: dict) -> list[str]:
    lines = ["| cell | source | n | SR | " + " | ".join(FAILURES) + " |",
             "|" + " --- |" * (4 + len(FAILURES))]
    for key, c in cells.items():
        f = c["failures"]
        lines.append(f"| {_cell_name(key)} | {source_label(key[1], key[2])} | {c['n']} | "
                     f"{c['SR']:.0f}% | " + " | ".join(str(f[k]) for k in FAILURES) + " |")
    return lines


def safety_table(cells: dict) -> list[str]:
    lines = ["| cell | source | n | reflexes | max dq / limit | max TCP speed (m/s) | "
             "max TCP speed rel. to the hand, within 20 cm (m/s) | the same, the hand "
             "still (m/s) | max TCP speed within 20 cm (m/s) | max kinetic energy near "
             "the hand (J) | min hand clearance (m) |",
             "|" + " --- |" * 11]
    for key, c in cells.items():
        s = c["safety"]
        figures = [s[k] for k in (*PEAKS, "min_hand_clearance")]
        lines.append(f"| {_cell_name(key)} | {source_label(key[1], key[2])} | {c['n']} | "
                     f"{s['reflexes']} | "
                     + " | ".join("-" if v is None else f"{v:.3f}" for v in figures) + " |")
    return lines


def errors_raised(records: list[dict]) -> list[str]:
    """One line per trial that raised: which, and the last line of its traceback."""
    out = []
    for r in records:
        if r["failure"] == "error":
            last = (r.get("traceback") or "").strip().splitlines()[-1:] or ["?"]
            out.append(f"- {trial_name(r)}: `{last[0]}` (the traceback is in trials.json)")
    return out


def run_line(meta: dict) -> str:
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
        run_line(meta),
        "",
        "Every trial is one simulated handover, the cell's own nodes in one process (MuJoCo "
        "Panda at 1 kHz, simulated person and Quest-like headset, bridge core, gripper "
        "module, controller, torque limiter), judged as HandoverSim does (success: the object held "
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
            "the code, not of the handover).", ""] + failure_table(cells)
    errors = errors_raised(list(records))
    if errors:
        out += ["", "Trials that raised:", ""] + errors
    out += ["", "## Safety near the person", "",
            "Worst over every trial of the cell: joint speed against its limit, TCP speed, "
            "TCP speed relative to the hand while within 20 cm of it (over all ticks, and "
            "over the ticks the hand was still), the TCP's own speed within 20 cm, the "
            "kinetic energy near the hand, and the closest the robot came to the hand. A "
            "dash: "
            "the trials do not have that figure.", ""] + safety_table(cells)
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
