"""The bench's figures: fig5_trajectories.png (a gripper finger and its target point over
time in the traced trials, as in the paper's Fig. 5) and ta_sr.png (t_a and SR per cell,
ours against the paper and the baseline). matplotlib is imported when a plot is drawn."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from handover.bench.plan import EXP2_MOTION, EXP2_OBJECT
from handover.bench.report import cell_sources, source_label
from shared.paper import EXP1_MOTIONS, PAPER_OBJECTS, paper_cell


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
    sources = cell_sources(cells)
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
                 label=source_label(controller, profile))
        ax_s.bar(x + j * width, sr, width, label=source_label(controller, profile))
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
