"""Which way round the symmetric Franka Hand takes a grasp (shared.grasp.swap_fingers),
on the real Panda URDF: joint 7 turns the hand about its own axis."""

from __future__ import annotations

import math

import numpy as np
import pytest

from handover.episode import run_episode
from shared.geometry import axis_angle_to_matrix
from shared.grasp import HALF_TURN_Z, hand_turns, swap_fingers, wrist_turn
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


def geodesic(a: np.ndarray, b: np.ndarray) -> float:
    return math.acos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0))


def across(kinematics) -> tuple[np.ndarray, np.ndarray]:
    """The TCP at the ready pose, and a grasp turned 150 degrees about the TCP's z axis
    and pitched 90 about its x: from the side, as a flat wrench offered to the robot's
    right is taken along its bar."""
    now = kinematics.tcp_pose(READY_Q)[:3, :3]
    goal = now @ axis_angle_to_matrix([0, 0, 1], math.radians(-150)) \
        @ axis_angle_to_matrix([1, 0, 0], math.radians(90))
    return now, goal


def test_the_hand_turns_are_the_whole_rotations_to_the_grasp_and_its_half_turn(kinematics):
    now, goal = across(kinematics)
    as_is, half_turned = hand_turns(now, goal)
    assert as_is == pytest.approx(geodesic(now, goal), abs=1e-9)
    assert half_turned == pytest.approx(geodesic(now, goal @ HALF_TURN_Z[:3, :3]), abs=1e-9)
    assert math.degrees(as_is) == pytest.approx(159, abs=1)
    assert math.degrees(half_turned) == pytest.approx(94, abs=1)


def test_a_first_choice_with_room_both_ways_turns_the_hand_the_shorter_way(kinematics):
    """Joint 7 keeps room either way (2.1 rad as it is, 0.54 swapped), but as it is the
    hand turns 159 degrees and swapped 94: the swapped order (the long turn stalled the
    arm with joint 5 at its limit, 0 of 10 wrench translations)."""
    now, goal = across(kinematics)
    q7 = float(READY_Q[6])
    assert swap_fingers(q7, now, goal, None)
    assert swap_fingers(q7, now, goal, True)  # then kept by joint 7's room alone
    assert not swap_fingers(q7, now, goal, False)


def test_a_flat_wrench_offered_to_the_robots_right_is_handed_over():
    """The wide set's wrench, the hand moved to the robot's right (translation, seed 0):
    its generated grasp along the bar, the hand turned the short way round to it, is
    handed over (the long way stalled 13-22 cm short, joint 5 at its limit)."""
    result = run_episode("wrench", "translation", 0)
    assert result.success, result.failure
