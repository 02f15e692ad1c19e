"""The stalled approach's posture push (ControllerParams.posture): torques in the null
space of the TCP's Jacobian that move the arm's joints toward the middle of their ranges
without pushing the TCP. Measured on the pure function and in MuJoCo."""

from __future__ import annotations

import numpy as np

from services.controller.core import posture_push
from services.controller.stack import AlphaInput, ControlStack, RobotState
from services.simbot.core import SimRobot
from shared import messages as m
from shared.geometry import matrix_to_pose
from shared.kinematics import FrankaKinematics
from shared.params import PostureParams, SimbotParams, load_profile
from shared.robot import PANDA_LIMITS

Q_MIN, Q_MAX = np.array(PANDA_LIMITS.q_min), np.array(PANDA_LIMITS.q_max)
Q_MID = 0.5 * (Q_MIN + Q_MAX)
# A posture near joint 1's and joint 7's limits, the TCP well inside the workspace.
Q_BENT = np.array([2.2, -0.3, 0.4, -2.0, 0.2, 1.9, 2.4])


def test_the_push_makes_no_wrench_at_the_tcp_and_pulls_toward_the_middle():
    kin = FrankaKinematics()
    jac = kin.compute(Q_BENT, 0.08)[1][:, :7].copy()
    params = PostureParams()
    tau = posture_push(jac, Q_BENT, np.zeros(7), Q_MID, params)
    tau0 = np.clip(params.stiffness * (Q_MID - Q_BENT), -params.max_torque, params.max_torque)
    # The wrench it makes at the TCP, (J J^T)^-1 J tau, against the unprojected push's.
    wrench = np.linalg.solve(jac @ jac.T, jac @ tau)
    wrench0 = np.linalg.solve(jac @ jac.T, jac @ tau0)
    assert np.linalg.norm(wrench) < 0.05 * np.linalg.norm(wrench0)
    # A 7-joint arm has a 1-dimensional null space: what is left of the pull still
    # points toward the middle (here 21 % of the unprojected pull's).
    assert tau @ (Q_MID - Q_BENT) > 0.1 * tau0 @ (Q_MID - Q_BENT) > 0
    assert np.all(np.abs(tau) <= 2 * params.max_torque)


def test_pushing_the_posture_moves_the_joints_toward_the_middle_and_keeps_the_tcp():
    """The arm held at its TCP by the controller's springs (a target where the TCP is),
    for 2 s with the push and without: the joints go toward the middle of their ranges,
    the TCP stays within 1 cm."""
    params = load_profile("authoritative").controller
    kin = FrankaKinematics()
    results = {}
    for posture in (False, True):
        sim = SimRobot(SimbotParams(start_q=tuple(Q_BENT)))
        stack = ControlStack(params, robot=sim.robot)
        grasp = kin.tcp_pose(Q_BENT)
        palm = grasp.copy()
        palm[:3, 3] += [0.0, 0.0, 0.3]  # the hand out of the way
        grasp_pose, palm_pose = matrix_to_pose(grasp), matrix_to_pose(palm)
        for k in range(2000):
            state = RobotState(sim.time, k, sim.q, sim.dq, 0.08, False)
            target = m.HandTarget(stamp=sim.time, grasp_pose=grasp_pose, twist=np.zeros(6),
                                  palm_pose=palm_pose, tracking=True, object="banana")
            alpha = AlphaInput(sim.time, 0.0, 0.0, 0.0, posture)
            tick = stack.tick(state, target, alpha)
            assert tick.posture == posture
            sim.step(tick.tau)
            assert sim.reflex is None, sim.reflex.reason
        tcp_moved = np.linalg.norm(kin.tcp_pose(sim.q)[:3, 3] - grasp[:3, 3])
        results[posture] = (np.linalg.norm(sim.q - Q_MID), tcp_moved)
    (held_mid, held_tcp), (pushed_mid, pushed_tcp) = results[False], results[True]
    assert held_tcp < 0.01 and pushed_tcp < 0.01
    assert pushed_mid < held_mid - 0.2  # rad nearer the middle of the ranges
