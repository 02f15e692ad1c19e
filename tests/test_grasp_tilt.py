"""The grasp's tilt about its finger axis (issue 13's stalls at the Panda's reach): the
catalog says how far each object's grasp may tilt and still hold it the same way, the
bridge sends it with the hand target, and the controller tilts the grasp toward the
arm's own tilt within it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from handover.bench.plan import EXP2_OBJECT, exp2_start_pose
from handover.episode import run_episode
from services.controller.core import Target, VmcController
from services.controller.stack import AlphaInput, ControlStack, RobotState, TargetInput
from services.headset_bridge.core import BridgeCore
from shared import messages as m
from shared.catalog import CatalogObject, load_catalog, lookup
from shared.geometry import axis_angle_to_matrix, make_pose, matrix_to_pose
from shared.grasp import grasp_tilt, tilted
from shared.params import ConfigError
from shared.robot import READY_Q

LIMIT = math.radians(20.0)


def turned_about_y(rotation: np.ndarray, angle: float) -> np.ndarray:
    return rotation @ axis_angle_to_matrix([0.0, 1.0, 0.0], angle)


@pytest.mark.parametrize("angle_deg, expected_deg", [(0, 0), (12, 12), (-12, -12),
                                                     (35, 20), (-35, -20)])
def test_the_tilt_meets_the_tcps_within_the_limit(angle_deg, expected_deg):
    grasp = axis_angle_to_matrix([1.0, 0.0, 0.0], math.pi)  # from above
    tcp = turned_about_y(grasp, math.radians(angle_deg))
    assert grasp_tilt(tcp, grasp, LIMIT) == pytest.approx(math.radians(expected_deg))


def test_a_turn_about_the_approach_axis_is_no_tilt():
    grasp = axis_angle_to_matrix([1.0, 0.0, 0.0], math.pi)
    tcp = grasp @ axis_angle_to_matrix([0.0, 0.0, 1.0], 0.7)  # the wrist turned, not tilted
    assert grasp_tilt(tcp, grasp, LIMIT) == pytest.approx(0.0, abs=1e-12)


def test_a_tilted_grasp_keeps_its_point_and_its_finger_axis():
    grasp = make_pose(np.array([0.5, 0.1, 0.3]), axis_angle_to_matrix([1.0, 0.0, 0.0], 2.9))
    out = tilted(grasp, 0.3)
    assert np.allclose(out[:3, 3], grasp[:3, 3])
    assert np.allclose(out[:3, 1], grasp[:3, 1])  # the pads stay on the same faces
    assert np.allclose(out[:3, :3].T @ out[:3, :3], np.eye(3))
    assert math.acos(float(out[:3, 2] @ grasp[:3, 2])) == pytest.approx(0.3)
    assert np.allclose(out[:3, :3], turned_about_y(grasp[:3, :3], 0.3))


def test_the_controller_tilts_the_grasp_toward_the_arm_within_the_objects_limit(
        profile, kinematics):
    tcp = kinematics.tcp_pose(READY_Q)
    # A grasp at the TCP, tilted 30 degrees away from it about the finger axis.
    goal = make_pose(tcp[:3, 3], turned_about_y(tcp[:3, :3], math.radians(30.0)))
    target = Target(goal, np.zeros(6), goal[:3, 3], np.eye(3))
    params = dataclasses.replace(profile.controller, symmetric_grasp=False)
    assert profile.controller.grasp_tilt
    ctrl = VmcController(params, kinematics)
    out = ctrl.prepare(target, READY_Q, tilt_limit=LIMIT).grasp
    assert np.allclose(out[:3, :3], turned_about_y(goal[:3, :3], math.radians(-20.0)))
    assert np.allclose(out[:3, 3], goal[:3, 3])
    # An object that allows none, or a profile that turns it off: the catalog's grasp.
    assert np.allclose(ctrl.prepare(target, READY_Q, tilt_limit=0.0).grasp, goal)
    off = VmcController(dataclasses.replace(params, grasp_tilt=False), kinematics)
    assert np.allclose(off.prepare(target, READY_Q, tilt_limit=LIMIT).grasp, goal)


def test_the_catalog_gives_each_object_a_tilt_and_refuses_one_past_45_degrees():
    catalog = load_catalog().values()
    assert {o.grasp_tilt for o in catalog if o.grasp_source == "catalog"} == {20.0}
    assert all(0.0 <= o.grasp_tilt <= 20.0 for o in catalog)  # a generated one's: its own
    box = lookup("cardboard_box")
    with pytest.raises(ConfigError, match="cardboard_box.grasp_tilt = 50"):
        CatalogObject(**{**dataclasses.asdict(box), "in_palm": box.in_palm,
                         "grasp": box.grasp, "grasp_tilt": 50.0})


def test_the_hand_target_carries_the_objects_tilt_and_refuses_an_impossible_one():
    bridge = BridgeCore(lookup("spoon"))
    assert bridge.object.grasp_tilt == 20.0
    def target(tilt: float) -> bytes:
        return m.HandTarget(stamp=1.0, grasp_pose=np.array([0, 0, 0, 0, 0, 0, 1.0]),
                            twist=np.zeros(6), palm_pose=np.array([0, 0, 0, 0, 0, 0, 1.0]),
                            tracking=True, grasp_tilt=tilt).encode()

    assert m.HandTarget.decode(target(LIMIT)).grasp_tilt == pytest.approx(LIMIT)
    for bad in (1.0, -0.1, math.nan):  # 57 degrees, negative, no angle at all
        with pytest.raises(m.MessageError, match="grasp_tilt"):
            m.HandTarget.decode(target(bad))


def test_a_grasp_past_the_reach_untilted_hands_over_tilted():
    """Experiment II seed 13: after the person's move the box's grasp from straight above
    is 1.8 cm past anything the Panda reaches; the arm stalls with a finger on the box's
    top until the 13 s timeout. Tilted to meet the arm, it hands over."""
    start = exp2_start_pose(13)
    tilt = run_episode(EXP2_OBJECT, "after_activation", 13, "authoritative", start_q=start)
    assert tilt.success, (tilt.failure, tilt.failure_reason)
    assert tilt.t_a_s < 6.79  # the paper's mean for Experiment II
    upright = run_episode(EXP2_OBJECT, "after_activation", 13, "authoritative",
                          {"controller.grasp_tilt": False}, start_q=start)
    assert upright.failure == "timeout"


def test_the_stack_takes_the_untilted_grasp_when_the_gripper_module_says_so(
        profile, kinematics):
    """After an approach held back at a joint limit the module sends tilt false (Alpha
    v2): the next hand frames are prepared with the catalog's grasp, until it says true."""
    tcp = kinematics.tcp_pose(READY_Q)
    goal = make_pose(tcp[:3, 3], turned_about_y(tcp[:3, :3], math.radians(30.0)))
    params = dataclasses.replace(profile.controller, symmetric_grasp=False)
    stack = ControlStack(params, kinematics)
    target = TargetInput(0.0, matrix_to_pose(goal), np.zeros(6), matrix_to_pose(goal), True,
                         grasp_tilt=LIMIT)
    state = RobotState(0.0, 0, READY_Q, np.zeros(7), 0.08, False)

    def grasp(tilt: bool) -> np.ndarray:
        return stack.tick(state, target, AlphaInput(0.0, 0.1, 0.0, tilt=tilt)).out.grasp

    assert np.allclose(grasp(True)[:3, :3], turned_about_y(goal[:3, :3], -LIMIT))
    assert np.allclose(grasp(False), goal)  # the same hand frame, prepared again
    assert np.allclose(grasp(True)[:3, :3], turned_about_y(goal[:3, :3], -LIMIT))
    # No Alpha heard yet: the object's tilt applies.
    assert np.allclose(stack.tick(state, target, None).out.grasp[:3, :3],
                       turned_about_y(goal[:3, :3], -LIMIT))


def test_an_approach_held_at_a_joint_limit_hands_over_untilted():
    """Experiment II seed 1003: tilted to its 20-degree limit from 2 s on, the arm holds
    joints 4 and 7 within 0.3 rad of their limits and stops 5.3 cm short of the box. The
    module's back-off drops the tilt, and the next approach hands over."""
    r = run_episode(EXP2_OBJECT, "after_activation", 1003, "authoritative",
                    start_q=exp2_start_pose(1003))
    assert r.success, (r.failure, r.failure_reason)
    assert any("the grasp untilted" in reason for _, _, reason in r.transitions)
