"""Experiment II's random start poses: reproducible from the seed, inside the joint
limits (outside the joint-limit springs), touching nothing, and below the hand for even
seeds."""

from __future__ import annotations

import numpy as np
import pytest

from handover.bench.plan import exp2_start_pose
from handover.startpose import LIMIT_MARGIN, is_below_seed, sample_start_pose
from services.simbot.person import PALM_START, SimulatedPerson
from shared.catalog import lookup
from shared.kinematics import FrankaKinematics
from shared.params import SimbotParams
from shared.robot import PANDA_LIMITS

KIN = FrankaKinematics()
GRASP = PALM_START @ lookup("cardboard_box").grasp_in_palm()


def test_the_same_seed_gives_the_same_pose_and_seeds_differ():
    a = sample_start_pose(3, PALM_START, GRASP, lambda q: False, KIN)
    b = sample_start_pose(3, PALM_START, GRASP, lambda q: False, KIN)
    c = sample_start_pose(5, PALM_START, GRASP, lambda q: False, KIN)
    assert np.array_equal(a, b) and not np.allclose(a, c)


@pytest.mark.parametrize("seed", range(6))
def test_poses_are_within_the_limits_and_clear_of_the_scene(seed):
    q = np.array(exp2_start_pose(seed))
    q_min, q_max, _, _ = PANDA_LIMITS.arrays()
    assert np.all(q >= q_min + LIMIT_MARGIN - 1e-9) and np.all(q <= q_max - LIMIT_MARGIN + 1e-9)
    tcp = KIN.tcp_pose(q)
    if is_below_seed(seed):
        assert tcp[2, 3] < PALM_START[2, 3] - 0.1  # below the hand
    # Nothing touches at the start: the robot's scene at q reports no robot contact.
    person = SimulatedPerson.build(SimbotParams(start_q=tuple(q)), "cardboard_box", "still", 0)
    c = person.scene.contacts()
    assert not (c.robot_touches_hand or c.left_on_object or c.right_on_object)


def test_a_scene_with_no_free_pose_is_reported():
    with pytest.raises(RuntimeError, match="seed 1"):
        sample_start_pose(1, PALM_START, GRASP, lambda q: True, KIN, tries=50)
