"""`handover bench`: the quick run writes the report, the trial records and the plots, and
VMC hands every object over on its seeds; a trial that raises is a failure and the run
goes on; a stopped run resumes where it stopped; the pure pieces (cells, targets, report)
on synthetic records."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from types import SimpleNamespace

import pytest

from handover.bench import cli as bench
from handover.bench.cli import run_all
from handover.bench.plan import TrialSpec, longest_first, plan_trials
from handover.bench.report import render_report, shortfalls, summarize
from handover.procs import REPO_ROOT
from shared.catalog import load_catalog
from shared.paper import METRICS
from shared.params import ConfigError
from tests.cell import HANG_GUARD_S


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
    assert len({s.key for s in specs}) == len(specs)


def test_a_seed_base_shifts_every_cells_seeds_and_the_traced_trials():
    specs = plan_trials(runs=3, seed_base=40)
    assert {s.seed for s in specs} == {40, 41, 42}
    assert len(specs) == len(plan_trials(runs=3))
    traced = [s for s in specs if s.trace]
    assert {(s.experiment, s.seed) for s in traced} == {("I", 40), ("II", 40)}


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
    assert cell["failures"] == {"contact": 1, "drop": 0, "timeout": 0, "reflex": 0,
                                "error": 0}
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


META = {"trials": 1, "runs": 1, "profiles": ("authoritative",), "controllers": ("vmc",),
        "overrides": {}, "wall_s": 1.0, "jobs": 1, "machine": "test"}  # as an old meta.json


def test_the_report_puts_the_paper_beside_ours():
    text = render_report(summarize([record(t_a=2.5)]), META)
    assert "3.14 (0.37)" in text and "2.50 (0.00)" in text  # paper and ours, banana R
    assert "cannot measure" in text  # the AR visuals
    assert "seed 0 in every cell" in text


def test_the_safety_table_takes_the_worst_trial_and_renders_without_the_figures():
    calm = record() | {"peak_tcp_speed": 0.4, "min_hand_clearance": 0.05, "reflex": None}
    fast = record(success=False, failure="reflex", seed=1) | {
        "peak_tcp_speed": 1.2, "min_hand_clearance": 0.02, "reflex": "joint 4 velocity"}
    cell = summarize([calm, fast])[("I", "vmc", "authoritative", "banana", "rotation")]
    assert cell["failures"]["reflex"] == 1 and cell["SR"] == 50.0
    assert cell["safety"]["reflexes"] == 1
    assert cell["safety"]["peak_tcp_speed"] == 1.2
    assert cell["safety"]["min_hand_clearance"] == 0.02
    assert cell["safety"]["peak_dq_ratio"] is None  # no trial has it
    text = render_report(summarize([calm, fast]), META)
    row = next(line for line in text.splitlines()
               if line.startswith("| Exp I banana rotation") and "1.200" in line)
    assert "| 0.020 |" in row and "| - |" in row
    old = render_report(summarize([record()]), META)  # records from before the figures
    assert "## Safety near the person" in old


def fake_episode(raise_for=(), stop_after=None, calls=None):
    """A stand-in for run_episode: a success in no time, with safety figures; raises
    ValueError for the seeds in `raise_for`, KeyboardInterrupt after `stop_after` calls."""
    calls = [] if calls is None else calls

    def run(obj, motion, seed, profile, overrides, **kw):
        if stop_after is not None and len(calls) >= stop_after:
            raise KeyboardInterrupt
        calls.append((obj, motion, seed, kw.get("start_q")))
        if seed in raise_for:
            raise ValueError(f"boom on seed {seed}")
        return SimpleNamespace(
            success=True, failure=None, failure_reason=None,
            metrics={m: 1.0 for m in METRICS}, duration_s=3.0,
            start_q=(0.0,) * 7, brought_at=None, transitions=[], trace=None,
            safety={"peak_dq_ratio": 0.5, "peak_tcp_speed": 0.3,
                    "peak_rel_speed_near_hand": 0.1, "peak_kinetic_energy_near_hand": 0.2,
                    "min_hand_clearance": 0.04, "reflex": None})

    return run


@pytest.fixture
def quick_trials(monkeypatch):
    """Trials that take no time: a fake episode, Experiment II's start pose its seed."""
    monkeypatch.setattr(bench, "exp2_start_pose", lambda seed: (float(seed),) * 7)

    def use(**kw):
        calls = []
        monkeypatch.setattr(bench, "run_episode", fake_episode(calls=calls, **kw))
        return calls
    return use


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_trial_that_raises_is_a_failure_with_its_traceback_and_the_run_goes_on(
        quick_trials, jobs):
    quick_trials(raise_for={1})
    specs = [TrialSpec("I", "vmc", "authoritative", "banana", "rotation", seed)
             for seed in range(3)]
    seen = []
    records = run_all(specs, {}, jobs, on_record=seen.append)
    assert [r["seed"] for r in records] == [0, 1, 2] and len(seen) == 3
    bad = records[1]
    assert (bad["experiment"], bad["controller"], bad["profile"], bad["object"],
            bad["motion"]) == ("I", "vmc", "authoritative", "banana", "rotation")
    assert not bad["success"] and bad["failure"] == "error"
    assert "ValueError: boom on seed 1" in bad["traceback"]
    assert records[0]["success"] and records[2]["success"]
    assert records[0]["peak_tcp_speed"] == 0.3  # the episode's safety figures, recorded
    cell = summarize(records)[("I", "vmc", "authoritative", "banana", "rotation")]
    assert round(cell["SR"], 1) == 66.7 and cell["failures"]["error"] == 1
    assert "boom on seed 1" in render_report(summarize(records), META, records)


def bench_main(tmp_path, *args):
    return bench.main(["--runs", "1", "--profile", "authoritative", "--controller", "vmc",
                       "--jobs", "1", "--out", str(tmp_path), *args])


def test_a_stopped_run_resumes_with_only_the_trials_it_lacks(quick_trials, tmp_path):
    quick_trials(stop_after=3)
    with pytest.raises(KeyboardInterrupt):
        bench_main(tmp_path)
    lines = (tmp_path / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 3  # every finished trial is on disk at once
    calls = quick_trials()
    assert bench_main(tmp_path, "--resume") == 0
    assert len(calls) == 9 - 3
    done = {(json.loads(line)["object"], json.loads(line)["motion"]) for line in lines}
    assert not done & {(obj, motion) for obj, motion, _, _ in calls}
    trials = json.loads((tmp_path / "trials.json").read_text())
    assert len(trials) == 9 and all(t["success"] for t in trials)
    assert "3 of them recorded by an earlier run" in (tmp_path / "report.md").read_text()
    # All done: a resume runs nothing.
    calls = quick_trials()
    assert bench_main(tmp_path, "--resume") == 0 and calls == []


def test_a_resume_with_other_settings_is_refused(quick_trials, tmp_path, capsys):
    quick_trials()
    assert bench_main(tmp_path) == 0
    calls = quick_trials()
    assert bench_main(tmp_path, "--resume", "--set", "controller.damper.c1=12") == 2
    assert "--set (none)" in capsys.readouterr().err
    assert bench_main(tmp_path, "--resume", "--seed-base", "4") == 2
    assert "--seed-base 0" in capsys.readouterr().err
    assert bench_main(tmp_path / "elsewhere", "--resume") == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert calls == []


def test_a_resume_runs_again_the_trials_that_raised(quick_trials, tmp_path):
    quick_trials(raise_for={1})
    assert bench_main(tmp_path, "--runs", "2") == 0  # 18 trials, seed 1's 9 raise
    calls = quick_trials()
    assert bench_main(tmp_path, "--runs", "2", "--resume") == 0
    assert len(calls) == 9 and {seed for _, _, seed, _ in calls} == {1}
    trials = json.loads((tmp_path / "trials.json").read_text())
    assert len(trials) == 18 and all(t["success"] for t in trials)
    # The journal holds each trial once, the rerun's record in place of the error.
    lines = (tmp_path / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 18 and not [r for r in map(json.loads, lines)
                                     if r["failure"] == "error"]


def test_a_resume_after_a_line_cut_short_leaves_a_journal_that_resumes_again(
        quick_trials, tmp_path):
    quick_trials(stop_after=3)
    with pytest.raises(KeyboardInterrupt):
        bench_main(tmp_path)
    journal = tmp_path / "trials.jsonl"
    with journal.open("a") as f:
        f.write('{"experiment": "I", "contr')  # killed while writing the fourth
    calls = quick_trials()
    assert bench_main(tmp_path, "--resume") == 0 and len(calls) == 6
    assert len([json.loads(line) for line in journal.read_text().splitlines()]) == 9
    calls = quick_trials()
    assert bench_main(tmp_path, "--resume") == 0 and calls == []


def test_a_resume_after_the_profile_changed_is_refused(quick_trials, tmp_path, capsys):
    quick_trials(stop_after=3)
    with pytest.raises(KeyboardInterrupt):
        bench_main(tmp_path)
    journal = tmp_path / "trials.jsonl"
    records = [json.loads(line) for line in journal.read_text().splitlines()]
    records[0]["parameters"]["controller"]["alpha"] = 0.2  # run with an edited profile
    journal.write_text("".join(json.dumps(r) + "\n" for r in records))
    calls = quick_trials()
    assert bench_main(tmp_path, "--resume") == 2 and calls == []
    assert "the profile authoritative has changed" in capsys.readouterr().err


def test_the_seed_base_reaches_the_trials_and_the_report(quick_trials, tmp_path):
    calls = quick_trials()
    assert bench_main(tmp_path, "--seed-base", "7") == 0
    assert {seed for _, _, seed, _ in calls} == {7}
    exp2 = [start_q for obj, _, _, start_q in calls if start_q is not None]
    assert exp2 == [(7.0,) * 7]  # Experiment II's start pose, drawn from seed 7
    trials = json.loads((tmp_path / "trials.json").read_text())
    assert {t["seed"] for t in trials} == {7} and {t["seed_base"] for t in trials} == {7}
    assert "seed 7 in every cell" in (tmp_path / "report.md").read_text()


@pytest.mark.xdist_group("quick_bench")  # conftest.quick_bench
def test_quick_bench_writes_everything_and_vmc_hands_every_object_over_on_seeds_0_1(
        quick_bench, tmp_path):
    ran, out = quick_bench
    assert out.returncode == 0, out.stderr
    shutil.copytree(ran, tmp_path, dirs_exist_ok=True)  # the Ray test reads the original
    for name in ("report.md", "trials.json", "trials.jsonl", "fig5_trajectories.png",
                 "ta_sr.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    trials = json.loads((tmp_path / "trials.json").read_text())
    assert len((tmp_path / "trials.jsonl").read_text().splitlines()) == len(trials)
    assert {t["seed"] for t in trials} == {0, 1}  # what "every object over" covers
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
                           timeout=HANG_GUARD_S)
    assert again.returncode == 0, again.stderr
    assert "Table II" in (tmp_path / "report.md").read_text()


def test_profile_controller_and_set_choose_what_runs_and_are_recorded(tmp_path):
    out = subprocess.run([sys.executable, "-m", "handover", "bench", "--runs", "1",
                          "--profile", "cooperative", "--controller", "vmc", "--jobs", "2",
                          "--set", "controller.damper.c1=12", "--out", str(tmp_path)],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=HANG_GUARD_S)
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
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert out.returncode == 2
    assert "c9" in out.stderr
    assert not (tmp_path / "trials.json").exists()


def test_an_object_set_plans_experiment_one_over_its_objects_only():
    specs = plan_trials(runs=1, profiles=("authoritative",), controllers=("vmc",),
                        objects="mug,pen")
    assert {(s.experiment, s.object, s.motion) for s in specs} == {
        ("I", o, m) for o in ("mug", "pen") for m in ("rotation", "translation")}
    wide = plan_trials(runs=1, profiles=("authoritative",), controllers=("vmc",),
                       objects="wide")
    assert len({s.object for s in wide}) >= 16 and {s.experiment for s in wide} == {"I"}
    with pytest.raises(ConfigError, match=r"\['teapot'\] not in the catalog"):
        plan_trials(runs=1, objects="mug,teapot")


@pytest.mark.full
@pytest.mark.batch
def test_the_wide_sets_quick_bench_reports_the_set_against_its_targets(tmp_path):
    """Every catalog object, both motions, seeds 0 and 1, VMC: every trial runs (none
    raises), and the report judges the set as issue 27 asks (SR, contacts, t_a against
    the paper objects' mean) beside each object's cells."""
    out = subprocess.run([sys.executable, "-m", "handover", "bench", "--objects", "wide",
                          "--quick", "--controller", "vmc", "--jobs", "2", "--out",
                          str(tmp_path)], cwd=REPO_ROOT, capture_output=True, text=True,
                         timeout=HANG_GUARD_S)
    assert out.returncode == 0, out.stderr
    trials = json.loads((tmp_path / "trials.json").read_text())
    catalog = load_catalog()
    assert {t["object"] for t in trials} == set(catalog)
    assert len(trials) == len(catalog) * 2 * 2
    assert not [t for t in trials if t["failure"] == "error"]
    report = (tmp_path / "report.md").read_text()
    assert "Experiment I over a wider object set" in report
    assert "against the paper objects'" in report and "| mug | mug.stl |" in report
    ok = sum(t["success"] for t in trials)
    assert f"| VMC, authoritative | {len(trials)} | {100 * ok / len(trials):.1f}% |" in report
    assert (tmp_path / "ta_sr.png").read_bytes()[:4] == b"\x89PNG"
