"""The bench over a wider object set (`handover bench --objects wide`): Experiment I over
every catalog object, judged against issue 27's targets for the set as a whole: VMC SR at
least 97 %, no hand contact, and a mean t_a within 1.2x of the paper objects' mean (the
paper's own Table II). Pure but for the catalog it reads to describe each object."""

from __future__ import annotations

import numpy as np

from handover.bench.report import (
    cell_sources,
    errors_raised,
    failure_table,
    run_line,
    safety_table,
    source_label,
)
from shared.catalog import load_catalog
from shared.paper import EXP1_MOTIONS, PAPER_OBJECTS, paper_cell

MIN_SR = 97.0
MAX_TA_RATIO = 1.2


def paper_mean_ta() -> float:
    """The paper's mean t_a over its Experiment I cells (Table II), s."""
    return float(np.mean([paper_cell("I", o, m)["t_a"][0] for o in PAPER_OBJECTS
                          for m in EXP1_MOTIONS]))


def set_figures(cells: dict, controller: str, profile: str) -> dict:
    """Over the set's cells of one source: trials, successes, hand contacts, and the mean
    of the cells' mean t_a (each cell weighs the same, as in the paper's mean)."""
    mine = [c for k, c in cells.items() if k[1] == controller and k[2] == profile]
    n = sum(c["n"] for c in mine)
    ok = sum(round(c["SR"] * c["n"] / 100.0) for c in mine)
    means = [c["t_a"][0] for c in mine if c["t_a"] is not None]
    return {"n": n, "ok": ok, "SR": 100.0 * ok / n if n else float("nan"),
            "contacts": sum(c["failures"]["contact"] for c in mine),
            "t_a": float(np.mean(means)) if means else None}


def wide_shortfalls(cells: dict) -> list[str]:
    """The set's targets VMC misses, per profile, in plain words."""
    out = []
    limit = MAX_TA_RATIO * paper_mean_ta()
    for controller, profile in cell_sources(cells):
        if controller != "vmc":
            continue
        f = set_figures(cells, controller, profile)
        name = f"the wide set, VMC {profile}"
        if f["SR"] < MIN_SR:
            out.append(f"{name}: SR {f['SR']:.1f}% < {MIN_SR:.0f}% ({f['ok']} of {f['n']})")
        if f["contacts"]:
            out.append(f"{name}: {f['contacts']} trial(s) touched the hand")
        if f["t_a"] is None or f["t_a"] > limit:
            out.append(f"{name}: mean t_a {f['t_a'] or float('nan'):.2f} s > {limit:.2f} s "
                       f"({MAX_TA_RATIO}x the paper objects' {paper_mean_ta():.2f} s)")
    return out


def _object_rows(cells: dict, grasps: str) -> list[str]:
    catalog = load_catalog(grasps=grasps)
    sources = cell_sources(cells)
    head = "| object | shape | grasp | " + " | ".join(
        f"{source_label(c, p)} {'R' if m == 'rotation' else 'T'}"
        for c, p in sources for m in EXP1_MOTIONS) + " |"
    lines = [head, "|" + " --- |" * (3 + len(sources) * len(EXP1_MOTIONS))]
    for obj in dict.fromkeys(k[3] for k in cells):
        o = catalog.get(obj)
        shape = "?" if o is None else (o.mesh if o.shape == "mesh" else o.shape)
        grasp = "?" if o is None else \
            f"{o.grasp_source}, {100 * o.grasp_width:.1f} cm"
        row = []
        for c, p in sources:
            for m in EXP1_MOTIONS:
                cell = cells.get(("I", c, p, obj, m))
                row.append("-" if cell is None else
                           f"{cell['SR']:.0f}%, " + ("-" if cell["t_a"] is None
                                                     else f"{cell['t_a'][0]:.2f} s"))
        lines.append(f"| {obj} | {shape} | {grasp} | " + " | ".join(row) + " |")
    return lines


def _set_rows(cells: dict) -> list[str]:
    lines = ["| source | trials | SR | hand contacts | mean t_a (s) | against the paper "
             "objects' |", "| --- | --- | --- | --- | --- | --- |"]
    paper = paper_mean_ta()
    for controller, profile in cell_sources(cells):
        f = set_figures(cells, controller, profile)
        ta = "-" if f["t_a"] is None else f"{f['t_a']:.2f}"
        ratio = "-" if f["t_a"] is None else f"{f['t_a'] / paper:.2f}x"
        lines.append(f"| {source_label(controller, profile)} | {f['n']} | {f['SR']:.1f}% | "
                     f"{f['contacts']} | {ta} | {ratio} |")
    return lines


def render_wide_report(cells: dict, meta: dict, records: list[dict] = ()) -> str:
    missed = wide_shortfalls(cells)
    out = ["# Handover benchmark: Experiment I over a wider object set", "",
           run_line(meta), "",
           f"Objects: `{meta.get('objects')}`; grasps: `{meta.get('grasps', 'catalog')}` "
           "(generated: from each object's shape, shared/grasp_candidates.py; catalog: the "
           "written grasp where the catalog has one). Each cell: one rotation or "
           "translation right after the start, as in the paper's Experiment I; SR and mean "
           "t_a over the successful trials.", "",
           "## Targets missed", "",
           f"Targets for VMC over the whole set: SR at least {MIN_SR:.0f}%, no hand "
           f"contact, mean t_a within {MAX_TA_RATIO}x of the paper objects' mean "
           f"({paper_mean_ta():.2f} s, the paper's Table II).", ""]
    out += [f"- {m}" for m in missed] if missed else ["- none: VMC meets them."]
    out += ["", "## The set", ""] + _set_rows(cells)
    out += ["", "## Per object (SR, mean t_a)", ""] + _object_rows(
        cells, meta.get("grasps", "catalog"))
    out += ["", "## Failures by HandoverSim category", ""] + failure_table(cells)
    errors = errors_raised(list(records))
    if errors:
        out += ["", "Trials that raised:", ""] + errors
    out += ["", "## Safety near the person", ""] + safety_table(cells) + [""]
    return "\n".join(out)


def plot_wide(cells: dict, path) -> None:
    """Mean t_a per object and motion, one bar per source, the paper objects' mean as a
    line; a cell's SR under 100 % is written on its bar."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [(o, m) for o in dict.fromkeys(k[3] for k in cells) for m in EXP1_MOTIONS]
    sources = cell_sources(cells)
    x = np.arange(len(names))
    width = 0.8 / max(1, len(sources))
    fig, ax = plt.subplots(figsize=(max(8, 0.45 * len(names)), 4.5))
    for i, (controller, profile) in enumerate(sources):
        for j, (o, m) in enumerate(names):
            cell = cells.get(("I", controller, profile, o, m))
            if cell is None or cell["t_a"] is None:
                continue
            bar = ax.bar(x[j] + i * width, cell["t_a"][0], width,
                         color=f"C{i}", label=source_label(controller, profile) if j == 0
                         else None)
            if cell["SR"] < 100.0:
                ax.text(bar[0].get_x(), cell["t_a"][0], f"{cell['SR']:.0f}%", fontsize=6)
    ax.axhline(paper_mean_ta(), color="k", linestyle="--", linewidth=0.8,
               label="the paper objects' mean (paper)")
    ax.set_xticks(x + 0.4 - width / 2,
                  [f"{o} {'R' if m == 'rotation' else 'T'}" for o, m in names],
                  rotation=70, fontsize=7)
    ax.set_ylabel("mean t_a (s)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
