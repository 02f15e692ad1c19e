"""Which way round the symmetric Franka Hand takes a grasp (shared.grasp.swap_fingers),
on the real Panda URDF: joint 7 turns the hand about its own axis."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.grasp import HALF_TURN_Z, swap_fingers, wrist_turn
from shared.robot import PANDA_LIMITS, READY_Q

Q7_MAX = PANDA_LIMITS.q_max[6]


def turned(kinematics, dq7: float) -> tuple[np.ndarray, np.ndarray]:
    q = READY_Q.copy()
    q[6] += dq7
    return kinematics.tcp_pose(READY_Q)[:3, :3], kinematics.tcp_pose(q)[:3, :3]


@pytest.mark.parametrize("dq7", [0.3, -1.2, 2.5])
def test_the_wrist_turn_to_a_grasp_is_what_joint_7_turns(kinematics, dq7):
    now, goal = turned(kinematics, dq7)
    assert wrist_turn(now, goal) == pytest.approx(dq7, abs=1e-9)
    # The half turn of the grasp is the same turn less (or more) half a revolution.
    other = wrist_turn(now, goal @ HALF_TURN_Z[:3, :3])
    assert abs(other - dq7) == pytest.approx(math.pi, abs=1e-9)


def test_the_first_choice_leaves_joint_7_the_more_room(kinematics):
    now, goal = turned(kinematics, 1.5)  # joint 7 from 0.79 to 2.29 rad, or to -0.86
    q7 = float(READY_Q[6])
    assert swap_fingers(q7, now, goal, None)  # -0.86 is 2.0 rad from a limit, 2.29 is 0.6
    now, goal = turned(kinematics, -1.0)  # to -0.21 rad, or to 2.93: past the limit
    assert not swap_fingers(q7, now, goal, None)


def test_the_order_in_use_is_kept_until_it_would_run_joint_7_into_its_limit(kinematics):
    q7 = float(READY_Q[6])
    now, goal = turned(kinematics, 1.5)  # unswapped it ends 0.6 rad from the limit: kept
    assert not swap_fingers(q7, now, goal, False)
    now, goal = turned(kinematics, Q7_MAX - q7 - 0.05)  # would end 0.05 rad from it
    assert swap_fingers(q7, now, goal, False)
    assert swap_fingers(q7, now, goal, True)  # the swapped order has room: kept
