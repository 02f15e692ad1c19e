"""The reach test the simulated person keeps its moves inside (shared.kinematics.within_reach,
on the real Panda URDF), and the seed it changed: the box turned past the Panda's reach."""

from __future__ import annotations

import numpy as np

from services.simbot.human import sample_motion
from services.simbot.person import PALM_START, GraspWithinReach
from shared.catalog import lookup
from shared.kinematics import FrankaKinematics, within_reach
from shared.params import SimbotParams
from shared.robot import PANDA_LIMITS

KIN = FrankaKinematics()
START_Q = np.array(SimbotParams().start_q)


def test_poses_the_arm_reaches_inside_its_limits_pass_and_poses_beyond_it_fail():
    rng = np.random.default_rng(7)
    lo, hi = np.array(PANDA_LIMITS.q_min) + 0.1, np.array(PANDA_LIMITS.q_max) - 0.1
    for _ in range(5):
        goal = KIN.tcp_pose(rng.uniform(lo, hi))
        assert within_reach(KIN, goal, [START_Q])
    far = KIN.tcp_pose(START_Q)
    far[:3, 3] = [1.2, 0.0, 0.4]  # beyond the Panda's 0.85 m
    assert not within_reach(KIN, far, [START_Q])
    # Reachable in position but not with the hand pointing straight back at the base.
    back = np.eye(4)
    back[:3, :3] = np.column_stack([[0, 1, 0], [0, 0, 1], [1, 0, 0]])
    back[:3, 3] = [0.80, 0.0, 0.35]
    assert not within_reach(KIN, back, [START_Q])


def test_the_box_turned_past_reach_is_refused_and_the_person_draws_another_turn():
    reachable = GraspWithinReach(lookup("cardboard_box").grasp_in_palm(), START_Q)
    assert reachable(PALM_START)
    free = sample_motion("rotation", PALM_START, seed=8).moves[0]
    assert not reachable(free.end_pose(PALM_START))  # 49 degrees: grasp 2 cm out of reach
    kept = sample_motion("rotation", PALM_START, seed=8, reachable=reachable).moves[0]
    assert kept.angle != free.angle
    assert reachable(kept.end_pose(PALM_START))
