"""The tuner's arming check (handover.tuning.arming): the controller's inputs at its first
target, made once, say for any parameter set whether its stack would start the trial or
refuse the target (max_initial_energy), as the whole trial does; a set that would refuse
more Experiment II starts than the profile's own values runs no trial in a study."""

from __future__ import annotations

import pytest

from handover.bench.plan import EXP2_MOTION, EXP2_OBJECT, exp2_start_pose
from handover.episode import run_episode
from handover.pool import LocalPool
from handover.tuning.arming import ArmingCheck
from handover.tuning.space import Param, Space
from handover.tuning.study import StudyPlan, best_feasible, open_study, optimise
from tests.test_tuning import MadeUpPool

# A training seed whose random start the hand-tuned springs (40 N/m, 20 N) start from
# (49.1 J against the 50 J bound) and a 23 N long-range spring does not (51.0 J). (It was
# 2273 until the first finger order turned the hand the shorter way: 21 J there now.
# Seeds 2535 and 2855, 0.2 and 0.4 J over it, started in the episode all the same: the
# check judges the first frame, the stack every frame until one is taken.)
NEAR_THE_BOUND = 3459
HAND_TUNED = {"controller.spring_main.k": 40.0, "controller.spring_main.fmax": 20.0}
STRONGER = HAND_TUNED | {"controller.spring_main.fmax": 23.0}


@pytest.fixture(scope="module")
def check() -> ArmingCheck:
    return ArmingCheck.make("authoritative", (2000, NEAR_THE_BOUND), LocalPool(1))


def test_the_check_predicts_which_sets_start_the_trial_and_which_time_out(check):
    assert check.baseline == () and check.refused(HAND_TUNED) == ()
    assert check.refused(STRONGER) == (NEAR_THE_BOUND,)
    hand, stronger = check.energies(HAND_TUNED), check.energies(STRONGER)
    assert all(h < 50.0 for h in hand) and stronger[1] > 50.0 > hand[1]
    start = exp2_start_pose(NEAR_THE_BOUND)
    for overrides, starts in ((HAND_TUNED, True), (STRONGER, False)):
        r = run_episode(EXP2_OBJECT, EXP2_MOTION, NEAR_THE_BOUND, "authoritative", overrides,
                        start_q=start)
        assert r.success is starts
        if not starts:  # the refused target: the arm never moved toward the hand
            assert r.failure == "timeout" and r.transitions == []
            assert r.failure_reason == (
                "the controller refused every target: its stored virtual energy stayed "
                "above max_initial_energy (last 51.0 J > 50 J)")


def test_a_set_that_refuses_more_starts_runs_no_trial(check, tmp_path):
    from optuna.trial import TrialState

    space = Space("arming", "authoritative", "t_a",
                  (Param("controller.spring_main.k", choices=(40.0,)),
                   Param("controller.spring_main.fmax", choices=(20.0, 23.0))))
    plan = StudyPlan(space, (2000,), (("I", "banana", "rotation"),), 2, "grid",
                     arming_seeds=2)
    pool = MadeUpPool()
    study = open_study(plan, tmp_path, "arming")
    optimise(study, plan, pool, arming=check)
    by_fmax = {t.params["controller.spring_main.fmax"]: t for t in study.trials}
    refused = by_fmax[23.0]
    assert refused.state is TrialState.PRUNED and refused.user_attrs["trials_run"] == 0
    assert refused.user_attrs["arming_refused"] == [NEAR_THE_BOUND]
    assert refused.constraints["arming"] == 1.0 and by_fmax[20.0].constraints["arming"] == 0.0
    assert {o["controller.spring_main.fmax"] for _, o in pool.jobs} == {20.0}
    assert best_feasible(study).number == by_fmax[20.0].number
