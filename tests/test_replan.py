"""The re-planning baseline's core (in the style of Yang et al. 2021): it re-plans every
0.1 s, moves within the Franka velocity limits, heads for a pre-grasp 0.2 m short of the
grasp along its approach axis, and closes the fingers at the grasp pose."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.replan.core import (
    ReplanController,
    Stage,
    cap_joint_velocity,
    cap_twist,
)
from shared.geometry import axis_angle_to_matrix, make_pose, rotation_angle
from shared.grasp import HALF_TURN_Z, offset_grasp
from shared.kinematics import FrankaKinematics
from shared.params import ReplanParams
from shared.robot import PANDA_LIMITS, READY_Q

KIN = FrankaKinematics()
# A grasp from above, 25 cm in front of the ready pose's TCP and turned 60 degrees.
GRASP = make_pose(np.array([0.55, 0.1, 0.35]),
                  axis_angle_to_matrix([0, 0, 1], math.radians(60))
                  @ np.diag([1.0, -1.0, -1.0]))


def follow(core: ReplanController, grasp: np.ndarray, seconds: float):
    """Drive the core with an arm that tracks its plan perfectly; yields every output."""
    q, dq = READY_Q.copy(), np.zeros(7)
    for k in range(int(seconds / 0.001)):
        out = core.step(k * 0.001, q, dq, 0.08, grasp, gripper_grasped=False,
                        gripper_idle=core.stage is not Stage.CLOSING)
        q, dq = out.q_des, out.dq_des
        yield out


def test_the_pregrasp_lies_back_along_the_approach_axis():
    pre = offset_grasp(GRASP, 0.2)
    assert np.allclose(GRASP[:3, 3] - pre[:3, 3], 0.2 * GRASP[:3, 2])
    assert np.allclose(pre[:3, :3], GRASP[:3, :3])


def test_it_replans_every_tenth_of_a_second():
    core = ReplanController(ReplanParams(), KIN)
    outs = list(follow(core, GRASP, 1.0))
    assert sum(o.replanned for o in outs) == 10
    assert np.allclose(np.diff(core.plan_times), 0.1)


def test_the_plan_stays_within_the_franka_velocity_limits():
    params = ReplanParams(max_speed=5.0, max_rotation_speed=10.0)  # ask for too much
    core = ReplanController(params, KIN)
    dq_max = np.array(PANDA_LIMITS.dq_max)
    peak = max(float(np.max(np.abs(o.dq_des) / dq_max)) for o in follow(core, GRASP, 1.0))
    assert 0.5 < peak <= params.velocity_fraction + 1e-9


def test_it_closes_the_fingers_at_the_grasp_pose_after_the_pregrasp():
    params = ReplanParams()
    core = ReplanController(params, KIN)
    stages, grasp_tcp = [], None
    for out in follow(core, GRASP, 8.0):
        if not stages or stages[-1] != out.stage:
            stages.append(out.stage)
        if out.gripper == "grasp":
            grasp_tcp = out.tcp
            break
    assert stages == [Stage.PREGRASP, Stage.APPROACH, Stage.CLOSING]
    assert grasp_tcp is not None
    assert np.linalg.norm(grasp_tcp[:3, 3] - GRASP[:3, 3]) < params.grasp_tolerance + 0.005
    angle = math.degrees(rotation_angle(grasp_tcp[:3, :3].T @ GRASP[:3, :3]))
    assert angle < params.grasp_angle_deg + 1.0


def test_caps_keep_the_direction():
    twist = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 3.0])
    capped = cap_twist(twist, 0.5, 1.5)
    assert np.allclose(capped, 0.5 * twist)
    dq = np.array([4.35, 0, 0, 0, 0, 0, 1.0])
    assert np.allclose(cap_joint_velocity(dq, np.full(7, 2.175)), dq / 2)


def test_a_gain_that_would_overshoot_in_one_plan_is_refused():
    with pytest.raises(ValueError, match="gain"):
        ReplanParams(gain=12.0)


def test_with_symmetric_grasp_it_heads_for_the_half_turn_that_spares_joint_7():
    """The finger order is the controller's (shared.grasp.swap_fingers)."""
    # Turned 2.2 rad about the hand's axis from the ready pose: joint 7 would need
    # 2.99 rad (past 2.90); the half turn needs -0.95 rad.
    q_goal = READY_Q.copy()
    q_goal[6] += 2.2
    grasp = KIN.tcp_pose(q_goal)
    for symmetric in (True, False):
        core = ReplanController(ReplanParams(symmetric_grasp=symmetric), KIN)
        outs = list(follow(core, grasp, 6.0))
        assert core.swapped is (True if symmetric else None)
        # At the grasp, fingers closing: half turned, or as given (the other joints
        # then make up for joint 7, which stops at its limit).
        heading = grasp @ HALF_TURN_Z if symmetric else grasp
        assert outs[-1].stage is Stage.CLOSING
        assert math.degrees(rotation_angle(heading[:3, :3] @ outs[-1].tcp[:3, :3].T)) < 5
        assert np.linalg.norm(outs[-1].tcp[:3, 3] - grasp[:3, 3]) < 0.01
        assert max(o.q_des[6] for o in outs) <= PANDA_LIMITS.q_max[6]


def test_it_tilts_the_grasp_toward_the_arm_within_the_objects_limit():
    """As the controller (controller.grasp_tilt): the grasp turns about its finger axis
    toward the TCP's approach axis, no further than the held object allows."""
    tcp = KIN.tcp_pose(READY_Q)
    goal = make_pose(tcp[:3, 3] + [0.1, 0.0, -0.1],
                     tcp[:3, :3] @ axis_angle_to_matrix([0, 1, 0], math.radians(30)))
    limit = math.radians(20.0)

    def first_plan(params, tilt_limit):
        core = ReplanController(params, KIN)
        core.step(0.0, READY_Q, np.zeros(7), 0.08, goal, tilt_limit=tilt_limit)
        return core

    tilting = first_plan(ReplanParams(grasp_tilt=True), limit)
    assert tilting.tilt == pytest.approx(-limit)  # 30 degrees away, turned back 20
    turned = tilting.oriented(goal)
    assert np.allclose(turned[:3, 3], goal[:3, 3])  # about the grasp point
    assert np.allclose(turned[:3, 1], goal[:3, 1])  # and its finger axis
    assert math.degrees(rotation_angle(turned[:3, :3].T @ tcp[:3, :3])) == pytest.approx(10.0)
    for params, tilt_limit in ((ReplanParams(grasp_tilt=True), 0.0), (ReplanParams(), limit)):
        assert first_plan(params, tilt_limit).tilt == 0.0
