"""Table I metrics on synthetic trials with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.geometry import axis_angle_to_matrix, make_pose
from shared.grasp import virtual_link_points
from shared.metrics import success_rate, table_one


def points(pose: np.ndarray) -> np.ndarray:
    return virtual_link_points(pose, 0.45, 0.45)


def trial(gripper_poses, target_poses, dt=0.001):
    g = np.array([points(p) for p in gripper_poses])
    o = np.array([points(p) for p in target_poses])
    return np.arange(len(g)) * dt, g, o


def test_a_straight_reach_to_a_still_object():
    # The gripper slides 30 cm along x onto an object that does not move, in 1000 ticks.
    goal = make_pose(np.array([0.6, 0.0, 0.3]), np.eye(3))
    path = [make_pose(np.array([0.3 + 0.3 * k / 999, 0.0, 0.3]), np.eye(3))
            for k in range(1000)]
    t, g, o = trial(path, [goal] * 1000)
    m = table_one(t, g, o, close_index=999)
    assert m.t_a == pytest.approx(0.999)
    assert m.d_i == pytest.approx(30.0)
    assert m.L_r == pytest.approx(30.0)
    assert m.L_o == pytest.approx(0.0)
    assert m.e_d == pytest.approx(0.0, abs=1e-9)
    assert m.theta_i == pytest.approx(0.0, abs=1e-6)
    assert m.theta_r == pytest.approx(0.0, abs=1e-6)
    assert m.e_theta == pytest.approx(0.0, abs=1e-6)


def test_rotations_are_measured_from_the_three_points():
    # The object turns 40 degrees about z; the gripper, 10 cm above, follows to 38.
    start = make_pose(np.array([0.5, 0.0, 0.4]), np.eye(3))
    n = 500
    obj = [make_pose(start[:3, 3],
                     axis_angle_to_matrix([0, 0, 1], math.radians(40) * k / (n - 1)))
           for k in range(n)]
    grip = [make_pose(start[:3, 3] + [0, 0, 0.1],
                      axis_angle_to_matrix([0, 0, 1], math.radians(38) * k / (n - 1)))
            for k in range(n)]
    t, g, o = trial(grip, obj)
    m = table_one(t, g, o, close_index=n - 1)
    assert m.theta_i == pytest.approx(0.0, abs=1e-6)
    assert m.theta_o == pytest.approx(40.0)
    assert m.theta_r == pytest.approx(38.0)
    assert m.e_theta == pytest.approx(2.0)
    # The outer points travel the 45 cm links' arc: 0.45 m x 40 deg.
    assert m.L_o == pytest.approx(100 * 0.45 * math.radians(40), rel=1e-3)
    # 10 cm offset plus the 2-degree lag at the links' ends.
    assert m.e_d == pytest.approx(100 * math.hypot(0.1, 2 * 0.45 * math.sin(math.radians(1))),
                                  rel=1e-3)


def test_a_trial_that_never_closed_has_no_approach_time_nor_grasp_errors():
    pose = make_pose(np.array([0.5, 0.0, 0.4]), np.eye(3))
    t, g, o = trial([pose] * 10, [pose] * 10)
    m = table_one(t, g, o, close_index=None)
    assert m.t_a is None and m.e_d is None and m.e_theta is None


def test_success_rate_in_percent():
    assert success_rate([True] * 19 + [False]) == 95.0
    assert success_rate([]) == 0.0


def test_initial_distance_and_angle_come_from_the_largest_pair():
    # Same TCP, gripper turned 90 degrees about its approach (z) axis: the TCPs coincide,
    # but each 45 cm link end is 0.45 * sqrt(2) from its partner; the base points match.
    target = make_pose(np.array([0.5, 0.0, 0.3]), np.eye(3))
    turned = make_pose(target[:3, 3], axis_angle_to_matrix([0, 0, 1], math.pi / 2))
    t, g, o = trial([turned, target], [target, target])
    m = table_one(t, g, o, close_index=1)
    assert m.d_i == pytest.approx(100 * 0.45 * math.sqrt(2))
    assert m.theta_i == pytest.approx(90.0)
    assert m.theta_r == pytest.approx(90.0)
    assert m.e_d == pytest.approx(0.0, abs=1e-9) and m.e_theta == pytest.approx(0.0, abs=1e-6)


def test_the_trial_ends_when_the_fingers_close():
    # After the close the gripper moves off 1 m (the robot carries the object away): no
    # metric sees it. t_a counts from the robot's start, before the first target.
    pose = make_pose(np.array([0.5, 0.0, 0.3]), np.eye(3))
    away = make_pose(np.array([1.5, 0.0, 0.3]), np.eye(3))
    t, g, o = trial([pose] * 5 + [away] * 5, [pose] * 10)
    m = table_one(t + 0.2, g, o, close_index=4, t_start=0.0)
    assert m.t_a == pytest.approx(0.204)
    assert m.L_r == pytest.approx(0.0, abs=1e-9) and m.e_d == pytest.approx(0.0, abs=1e-9)
