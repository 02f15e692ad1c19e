"""`handover tune`'s pure parts: the search space, the judgement of a set, the study's
loop (on a pool that makes records up from the parameters, so that the loop's choices
are seen without a simulation), the tuned profile file."""

from __future__ import annotations

import pytest

from handover.procs import REPO_ROOT
from handover.tuning.output import better_on_held_out, tuned_profile_text
from handover.tuning.score import FAILURE_WEIGHT, evaluate, should_stop
from handover.tuning.space import Param, Space, load_space
from handover.tuning.study import (
    HELD_OUT_SEEDS,
    StudyPlan,
    best_feasible,
    open_study,
    optimise,
)
from shared.params import ConfigError, load_profile, profile_provenance


def record(success=True, t_a=2.0, obj="banana", motion="rotation", seed=2000, **extra):
    r = {"experiment": "I", "object": obj, "motion": motion, "seed": seed,
         "success": success, "failure": None if success else "timeout",
         "t_a": t_a if success else None, "peak_kinetic_energy_near_hand": 0.4,
         "peak_rel_speed_near_still_hand": 0.1, "peak_dq_ratio": 0.5,
         "min_hand_clearance": 0.05, "reflex": None}
    return r | extra


# --- the search space ----------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(p.stem for p in (REPO_ROOT / "configs" / "tuning")
                                         .glob("*.toml")))
def test_the_shipped_spaces_load_and_contain_their_profiles_values(name):
    space = load_space(name)
    assert name.startswith(space.profile) and space.params
    profile = load_profile(space.profile)
    for p in space.params:
        section, *path = p.key.split(".")
        value = getattr(profile, section)
        for part in path:
            value = getattr(value, part)
        assert p.contains(value), f"{p.key} = {value} outside the space"


@pytest.mark.parametrize("table, named", [
    ('[params."controller.spring_main.kk"]\nlow = 1.0\nhigh = 2.0', "kk: unknown key"),
    ('[params."controller.spring_main.k"]\nlow = 2.0\nhigh = 1.0', "expected low < high"),
    ('[params."controller.spring_main.k"]\nlow = 0.0\nhigh = 1.0\nlog = true', "low > 0"),
    ('[params."controller.spring_main.k"]\nlow = 1.0\nhigh = 2.0\nstepp = 1', "stepp"),
    ('[params."controller.spring_main.k"]\nhigh = 2.0', "low missing"),
    ('[params."controller.spring_main.k"]\nchoices = []', "non-empty list"),
    ('[params."gripper.close_after_s"]\nlow = -1.0\nhigh = 1.0', "close_after_s"),
    ('objective = "speed"\n[params."controller.spring_main.k"]\nchoices = [1.0]', "objective"),
])
def test_a_bad_space_is_refused_naming_what_is_wrong(tmp_path, table, named):
    path = tmp_path / "space.toml"
    path.write_text(table + "\n")
    with pytest.raises(ConfigError, match=named):
        load_space(path)


def test_an_unknown_space_names_the_known_ones():
    with pytest.raises(ConfigError, match="known: .*authoritative"):
        load_space("nope")


# --- the judgement of a set ----------------------------------------------------------------


def test_one_failure_costs_more_than_any_difference_in_t_a():
    slow = evaluate([record(t_a=30.0), record(t_a=30.0, seed=2001)], "t_a")
    failing = evaluate([record(t_a=0.5), record(success=False, seed=2001)], "t_a")
    assert slow.feasible and not failing.feasible
    assert slow.value < failing.value
    assert failing.value >= FAILURE_WEIGHT / 2


def test_trials_not_run_count_as_failures():
    ev = evaluate([record()], "t_a", planned=4)
    assert (ev.n, ev.successes, ev.sr) == (4, 1, 25.0)
    assert not ev.feasible


def test_the_objective_is_t_a_over_the_papers_or_the_energy():
    rs = [record(t_a=2.0, peak_kinetic_energy_near_hand=0.2),
          record(t_a=4.0, seed=2001, peak_kinetic_energy_near_hand=0.6)]
    t_a, energy = evaluate(rs, "t_a"), evaluate(rs, "energy")
    paper_banana_rotation = 3.14  # Table II, s
    assert t_a.value == pytest.approx(3.0 / paper_banana_rotation, rel=0.01)
    assert energy.value == pytest.approx(0.4)


@pytest.mark.parametrize("extra, broken", [
    ({"reflex": "joint velocity"}, 0),
    ({"min_hand_clearance": 0.0}, 1),
    ({"peak_rel_speed_near_still_hand": 0.26}, 2),
    ({"peak_dq_ratio": 0.81}, 3),
])
def test_each_safety_bound_is_a_constraint_and_stops_the_set(extra, broken):
    ev = evaluate([record(**extra)], "t_a")
    assert [c > 0 for c in ev.constraints] == [i == broken for i in range(4)]
    assert not ev.feasible
    assert should_stop([record(**extra)])
    assert not should_stop([record()])


def test_a_study_never_trains_on_held_out_seeds():
    space = load_space("authoritative")
    for seeds in HELD_OUT_SEEDS:
        with pytest.raises(ValueError, match="held-out"):
            StudyPlan(space, (2000, seeds[3]), (("I", "banana", "rotation"),), 4)


# --- the study's loop ----------------------------------------------------------------------


class MadeUpPool:
    """Records made up from a set's parameters: a main spring under 20 N/m times out on
    seed 2001; t_a falls with the spring, and 45 N/m is planted best (t_a is least
    there). It honours `stop` as the real pools do: no trial starts after it says so."""

    def __init__(self) -> None:
        self.jobs: list = []

    def run(self, fn, jobs, stop=None):
        for spec, overrides in jobs:
            self.jobs.append((spec, overrides))
            k = overrides["controller.spring_main.k"]
            ok = not (k < 20 and spec.seed == 2001)
            yield record(ok, t_a=1.0 + abs(k - 45.0) / 30.0, obj=spec.object,
                         motion=spec.motion, seed=spec.seed)
            if stop and stop():
                return


def _plan(sets=12, sampler="tpe"):
    space = Space("made-up", "authoritative", "t_a",
                  (Param("controller.spring_main.k", low=10.0, high=50.0),))
    return StudyPlan(space, (2000, 2001, 2002), (("I", "banana", "rotation"),), sets,
                     sampler)


def test_the_study_starts_from_the_profile_prunes_failing_sets_and_finds_the_best(tmp_path):
    from optuna.trial import TrialState

    plan, pool = _plan(), MadeUpPool()
    study = open_study(plan, tmp_path, "made-up")
    optimise(study, plan, pool)
    trials = study.trials
    assert len(trials) == 12
    own = load_profile("authoritative").controller.spring_main.k
    assert trials[0].params == {"controller.spring_main.k": own}  # the profile's own
    assert trials[0].user_attrs["profile_values"]
    for t in trials:
        k = t.params["controller.spring_main.k"]
        if k < 20:  # fails on its second seed: stopped there, its third never run
            assert t.state is TrialState.PRUNED and t.user_attrs["trials_run"] == 2
        else:
            assert t.state is TrialState.COMPLETE and t.user_attrs["trials_run"] == 3
    best = best_feasible(study)
    complete = [t for t in trials if t.state is TrialState.COMPLETE]
    assert best.value == min(t.value for t in complete)
    assert abs(best.params["controller.spring_main.k"] - 45.0) < abs(own - 45.0) / 2
    seeds = {spec.seed for spec, _ in pool.jobs}
    assert seeds <= {2000, 2001, 2002}


def test_a_study_resumes_only_with_its_own_plan(tmp_path):
    from handover.tuning.study import StudyMismatch

    plan = _plan(sets=2)
    optimise(open_study(plan, tmp_path, "s"), plan, MadeUpPool())
    more = _plan(sets=3)
    pool = MadeUpPool()
    study = open_study(more, tmp_path, "s")
    optimise(study, more, pool)
    assert len(study.trials) == 3 and len({s.seed for s, _ in pool.jobs}) <= 3
    other = StudyPlan(plan.space, (2000,), plan.cells, 3)
    with pytest.raises(StudyMismatch, match="another"):
        open_study(other, tmp_path, "s")


def test_a_study_of_a_profile_that_changed_since_is_not_resumed(tmp_path):
    from handover.tuning.study import StudyMismatch

    profile = tmp_path / "mine.toml"
    profile.write_text('extends = "authoritative"\n[controller.spring_snap]\nk = 300.0\n')
    space = Space("mine", str(profile), "t_a",
                  (Param("controller.spring_main.k", low=10.0, high=50.0),))
    plan = StudyPlan(space, (2000,), (("I", "banana", "rotation"),), 1)
    optimise(open_study(plan, tmp_path / "s", "mine"), plan, MadeUpPool())
    profile.write_text('extends = "authoritative"\n[controller.spring_snap]\nk = 350.0\n')
    with pytest.raises(StudyMismatch, match="profile"):
        open_study(plan, tmp_path / "s", "mine")


def test_a_set_drawn_again_is_told_its_first_result_without_running(tmp_path):
    space = Space("grid", "authoritative", "t_a",
                  (Param("controller.spring_main.k", choices=(30.0,)),))
    plan = StudyPlan(space, (2000,), (("I", "banana", "rotation"),), 3, "random")
    pool = MadeUpPool()
    study = open_study(plan, tmp_path, "again")
    optimise(study, plan, pool)
    assert len(pool.jobs) == 1
    assert [t.value for t in study.trials] == [study.trials[0].value] * 3
    assert study.trials[2].user_attrs["repeat_of"] == 0


# --- the tuned profile ---------------------------------------------------------------------


def test_the_tuned_profile_loads_from_anywhere_with_its_values_and_provenance(tmp_path):
    space = load_space("authoritative")
    text = tuned_profile_text(space, {"controller.spring_main.k": 33.5,
                                      "gripper.close_after_s": 0.75},
                              {"study": "s1", "training_seeds": "2000-2003",
                               "better_on_held_out": True, "sets": 40})
    path = tmp_path / "authoritative-tuned.toml"
    path.write_text(text)
    tuned, hand = load_profile(path), load_profile("authoritative")
    assert tuned.controller.spring_main.k == 33.5 and tuned.gripper.close_after_s == 0.75
    assert tuned.controller.spring_snap == hand.controller.spring_snap  # the rest extended
    assert profile_provenance(path) == {"study": "s1", "training_seeds": "2000-2003",
                                        "better_on_held_out": True, "sets": 40}


def test_better_on_held_out_needs_every_seed_set_feasible_and_lower():
    good, slow = (evaluate([record(t_a=t)], "t_a") for t in (2.0, 3.0))
    failing = evaluate([record(success=False)], "t_a")

    def judged(*pairs):
        return {f"set{i}": {"tuned": ([], t), "profile": ([], h)}
                for i, (t, h) in enumerate(pairs)}

    assert better_on_held_out(judged((good, slow), (good, slow)))
    assert not better_on_held_out(judged((good, slow), (slow, good)))
    assert not better_on_held_out(judged((failing, slow)))
    assert not better_on_held_out(judged((failing, failing)))
    reflex = evaluate([record(t_a=1.0, reflex="joint velocity")], "t_a")  # fast, unsafe
    assert reflex.value < slow.value and not better_on_held_out(judged((reflex, slow)))
    assert better_on_held_out(judged((slow, failing)))


def test_the_pareto_front_keeps_the_sets_no_other_beats_in_both():
    from handover.tuning.output import pareto_front

    points = [(0.9, 0.20), (0.7, 0.25), (0.8, 0.22), (0.85, 0.23), (0.7, 0.26), (1.0, 0.20)]
    assert pareto_front(points) == [1, 2, 0]


def test_a_study_with_nothing_to_ship_lists_the_trials_that_failed_its_sets():
    from handover.tuning.output import render_report

    summary = {"study": "s", "machine": "m", "pool": "p", "sets": 3, "pruned": 3,
               "trials": 40, "wall_s": 10.0,
               "failures": [("spoon rotation seed 2002: timeout", 3),
                            ("banana rotation seed 2000: drop", 1)]}
    text = render_report(_plan(sets=3), summary, None, None)
    assert "nothing to ship" in text
    assert text.index("- spoon rotation seed 2002: timeout: 3") < \
        text.index("- banana rotation seed 2000: drop: 1")
