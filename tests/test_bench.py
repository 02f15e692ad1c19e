"""`handover bench`: the quick run writes the report, the trial records and the plots, and
VMC hands every object over; the pure pieces (cells, targets, report) on synthetic
records."""

from __future__ import annotations

import json
import subprocess
import sys

from handover.bench import longest_first, plan_trials, render_report, shortfalls, summarize
from handover.procs import REPO_ROOT
from shared.paper import METRICS


def record(controller="vmc", success=True, t_a=2.0, failure=None, seed=0, obj="banana",
           motion="rotation", profile="authoritative"):
    r = {"experiment": "I", "controller": controller, "profile": profile, "object": obj,
         "motion": motion, "seed": seed, "success": success, "failure": failure}
    r |= {m: (1.0 if success else None) for m in METRICS}
    r["t_a"] = t_a if success else None
    return r


def test_the_plan_covers_both_experiments_profiles_and_controllers():
    specs = plan_trials(runs=20)
    assert len(specs) == 2 * 2 * (4 * 2 * 20 + 20)
    assert {s.seed for s in specs} == set(range(20))
    assert sum(s.experiment == "II" for s in specs) == 2 * 2 * 20


def test_the_pool_starts_the_longest_trials_first():
    order = sorted(plan_trials(runs=2), key=longest_first)
    first, last = order[0], order[-1]
    assert (first.controller, first.profile, first.experiment) == ("vmc", "cooperative", "II")
    assert (last.controller, last.profile, last.experiment) == ("replan", "authoritative", "I")


def test_cells_count_failures_and_average_successes_only():
    rs = [record(t_a=2.0), record(t_a=4.0, seed=1),
          record(success=False, failure="contact", seed=2)]
    cell = summarize(rs)[("I", "vmc", "authoritative", "banana", "rotation")]
    assert cell["n"] == 3 and round(cell["SR"], 1) == 66.7
    assert cell["failures"] == {"contact": 1, "drop": 0, "timeout": 0}
    assert cell["t_a"][0] == 3.0


def test_every_missed_target_is_stated():
    rs = [record(t_a=3.5), record(success=False, failure="contact", seed=1),
          record(controller="replan", t_a=3.0), record(controller="replan", t_a=3.0, seed=1)]
    missed = "\n".join(shortfalls(summarize(rs)))
    assert "SR 50% < 100%" in missed and "touched the hand" in missed
    assert "3.50 s > paper 3.14 s" in missed  # banana rotation: 3.14 s in Table II
    assert "below the baseline's 100%" in missed and "not ahead of the baseline" in missed
    good = [record(t_a=2.0), record(controller="replan", t_a=3.0)]
    assert shortfalls(summarize(good)) == []


def test_the_report_puts_the_paper_beside_ours():
    meta = {"trials": 1, "runs": 1, "profiles": ("authoritative",), "controllers": ("vmc",),
            "overrides": {}, "wall_s": 1.0, "jobs": 1, "machine": "test"}
    text = render_report(summarize([record(t_a=2.5)]), meta)
    assert "3.14 (0.37)" in text and "2.50 (0.00)" in text  # paper and ours, banana R
    assert "cannot measure" in text  # the AR visuals


def test_quick_bench_writes_everything_and_vmc_always_succeeds(tmp_path):
    out = subprocess.run([sys.executable, "-m", "handover", "bench", "--quick", "--out",
                          str(tmp_path)], cwd=REPO_ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    for name in ("report.md", "trials.json", "fig5_trajectories.png", "ta_sr.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    trials = json.loads((tmp_path / "trials.json").read_text())
    keys = {"experiment", "controller", "profile", "object", "motion", "seed", "success",
            "failure", "parameters", *METRICS}
    assert all(keys <= set(t) for t in trials)
    assert {t["controller"] for t in trials} == {"vmc", "replan"}
    assert {t["experiment"] for t in trials} == {"I", "II"}
    vmc = [t for t in trials if t["controller"] == "vmc"]
    failed = [(t["object"], t["motion"], t["profile"], t["failure"]) for t in vmc
              if not t["success"]]
    assert not failed
    assert (tmp_path / "fig5_trajectories.png").read_bytes()[:4] == b"\x89PNG"
    # The report can be rewritten from the records alone (no trials run).
    (tmp_path / "report.md").unlink()
    again = subprocess.run([sys.executable, "-m", "handover", "bench", "--rerender", "--out",
                            str(tmp_path)], cwd=REPO_ROOT, capture_output=True, text=True,
                           timeout=60)
    assert again.returncode == 0, again.stderr
    assert "Table II" in (tmp_path / "report.md").read_text()


def test_profile_controller_and_set_choose_what_runs_and_are_recorded(tmp_path):
    out = subprocess.run([sys.executable, "-m", "handover", "bench", "--runs", "1",
                          "--profile", "cooperative", "--controller", "vmc", "--jobs", "2",
                          "--set", "controller.damper.c1=12", "--out", str(tmp_path)],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr
    trials = json.loads((tmp_path / "trials.json").read_text())
    assert len(trials) == 4 * 2 + 1  # Experiment I's eight cells and Experiment II, seed 0
    assert {(t["controller"], t["profile"], t["seed"]) for t in trials} == {
        ("vmc", "cooperative", 0)}
    for t in trials:
        assert t["overrides"] == {"controller.damper.c1": 12.0}
        assert t["parameters"]["controller"]["damper"]["c1"] == 12.0
        assert t["parameters"]["controller"]["spring_snap"]["fmax"] == 0.0  # cooperative


def test_a_bad_set_key_is_refused_by_name_before_any_trial(tmp_path):
    out = subprocess.run([sys.executable, "-m", "handover", "bench", "--set",
                          "controller.damper.c9=1", "--out", str(tmp_path)],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "c9" in out.stderr
    assert not (tmp_path / "trials.json").exists()
