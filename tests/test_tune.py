"""`handover tune` as a user runs it: a tiny real study (two parameters, four sets, one
cell, real simulated handovers) finds the planted better value, writes a tuned profile
that loads and hands over, judges it on held-out seeds it never trained on, and leaves
the report and Optuna's plots."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from handover.procs import REPO_ROOT
from handover.tuning.study import HELD_OUT_SEEDS
from shared.params import load_profile
from tests.cell import HANG_GUARD_S

# One study for the module: its tests on one xdist worker (scripts/test: loadgroup); in
# --full only, beside the end-to-end tests as a `batch` (the pure parts of the tuner are
# tests/test_tuning.py's, in every run).
pytestmark = [pytest.mark.xdist_group("tune_study"), pytest.mark.full, pytest.mark.batch]

# Both values of each parameter are worse than the profile's (close_after_s 0.65 s, main
# spring 29.6 N/m): closing 2 s after activation beats 3 s, a 40 N/m spring beats 10 N/m.
# The study must find (2.0, 40.0), which the profile does not hold.
SPACE = """
profile = "authoritative"
objective = "t_a"
[params."gripper.close_after_s"]
choices = [3.0, 2.0]
[params."controller.spring_main.k"]
choices = [10.0, 40.0]
"""


def tune(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "handover", "tune", *args], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=HANG_GUARD_S)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    space = out / "tiny.toml"
    space.write_text(SPACE)
    args = ("--space", str(space), "--sets", "4", "--seeds", "1", "--cell",
            "I:banana:rotation", "--sampler", "grid", "--held-out-runs", "1", "--jobs", "2",
            "--arming-seeds", "4", "--out", str(out))
    done = tune(*args)
    assert done.returncode == 0, done.stderr
    return out, args, done


def _trials(out):
    import optuna
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    storage = JournalStorage(JournalFileBackend(str(out / "study.journal")))
    return optuna.load_study(study_name="tiny", storage=storage).trials


def test_the_study_finds_the_planted_better_value(study):
    out, _, done = study
    trials = _trials(out)
    assert sorted((t.params["gripper.close_after_s"], t.params["controller.spring_main.k"])
                  for t in trials) == [(2.0, 10.0), (2.0, 40.0), (3.0, 10.0), (3.0, 40.0)]
    assert all(t.user_attrs["sr"] == 100.0 for t in trials)
    best = min(trials, key=lambda t: t.value)
    assert best.params == {"gripper.close_after_s": 2.0, "controller.spring_main.k": 40.0}
    tuned = (out / "authoritative-tuned.toml").read_text()
    assert "close_after_s = 2.0" in tuned and "k = 40.0" in tuned


def test_the_study_never_ran_a_held_out_seed(study):
    out, _, _ = study
    held_out = set().union(*HELD_OUT_SEEDS)
    for t in _trials(out):
        assert t.user_attrs["seeds"] == [2000]
        assert not set(t.user_attrs["seeds"]) & held_out


def test_the_tuned_profile_loads_and_hands_over(study):
    out, _, _ = study
    profile = out / "authoritative-tuned.toml"
    done = subprocess.run([sys.executable, "-m", "handover", "episode", "--object", "banana",
                           "--motion", "rotation", "--seed", "0", "--profile", str(profile),
                           "--json"], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert done.returncode == 0, done.stderr
    episode = json.loads(done.stdout)
    assert episode["success"] and episode["profile"] == "authoritative-tuned"
    from shared.params import profile_provenance

    provenance = profile_provenance(profile)
    assert provenance["training_seeds"] == "2000-2000"
    assert provenance["held_out_seeds"] == "0-0, 1000-1000"
    # Worse than the profile's own values by construction, and the study says so.
    assert provenance["better_on_held_out"] is False


def test_the_report_and_plots_are_written(study):
    out, _, _ = study
    report = (out / "report.md").read_text()
    hand = load_profile("authoritative").gripper.close_after_s
    assert f"| `gripper.close_after_s` | {hand:.4g} | 2 |" in report
    assert "0-0, profile" in report and "1000-1000, tuned" in report
    assert "Better on the held-out seeds: no." in report
    assert "first target of 4 Experiment II starts (seeds 2000-2003)" in report
    assert "It refuses 0 of the 4 Experiment II starts" in report
    held_out = [json.loads(line) for line in (out / "held-out.jsonl").read_text().splitlines()]
    assert sorted((r["seed_set"], r["tuned"], r["seed"]) for r in held_out) == [
        ("0-0", False, 0), ("0-0", True, 0), ("1000-1000", False, 1000),
        ("1000-1000", True, 1000)]
    from PIL import Image

    for name in ("history.png", "importances.png", "pareto.png"):
        with Image.open(out / name) as image:
            assert image.size == (800, 500)


def test_running_the_study_again_resumes_it_without_new_trials(study):
    out, args, _ = study
    judged_at = (out / "held-out.jsonl").stat().st_mtime_ns
    again = tune(*args)
    assert again.returncode == 0, again.stderr
    assert "4 of 4 sets done" in again.stdout
    assert len(_trials(out)) == 4
    # The held-out judgement of the same best set is read back, not run again.
    assert (out / "held-out.jsonl").stat().st_mtime_ns == judged_at
    assert "Better on the held-out seeds: no." in (out / "report.md").read_text()
    other = tune(*[a if a != "1" else "2" for a in args])  # two seeds, one held-out run
    assert other.returncode == 2
    assert "another space, seeds, cells, sampler or profile" in other.stderr
